"""The per-frame fusion as one ONNX graph, and ONNX Runtime running it in the model's place.

:func:`export_onnx` writes the whole fit-network path of :class:`~fusion_model.FusionModel`
(camera -> world, the views' closed-form fits, their fusion, the network's correction, the root
from the pelvis rays, forward kinematics to the joints) as one graph
with dynamic batch and view counts and a view mask, plus a JSON sidecar (body fingerprint, sizes,
opset, inputs and outputs). :class:`OnnxFusion` runs such a graph with ONNX Runtime behind the
same ``fuse`` / ``fuse_world`` calls, so the reconstruction, teleop, evaluation and benchmark
code take any runtime (:mod:`fusion_model.graph_runtime`).

Inputs and outputs: :mod:`fusion_model.graph_runtime` (vertices, when asked for, are posed by
the torch body model: its sparse pose correctives have no ONNX form).

Operators: the graph uses only standard ONNX operators of opset 17 (the list:
``docs/fusion_model.md``, "One graph"; no linear-algebra operators:
the 3 x 3 inverses are closed form, the shape solve is Gauss-Jordan unrolled, see
:mod:`fusion_model.linalg`), so TensorRT and other runtimes that cover opset 17 can load it
(untested here: no GPU). The TorchScript exporter writes it in seconds; the dynamo exporter gives
the same graph in minutes on this path's ~3,400 traced ops, so it is not used.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from fusion_model.graph_runtime import (INPUTS, OUTPUTS, FusionGraph, GraphFusion, cache_file, example_inputs,
                                        read_sidecar, sidecar_path, write_sidecar)

OPSET = 17
FORMAT = "mvfuse-fusion-onnx/1"


def export_onnx(model, path: str | Path, *, example_views: int = 2, frame_views: int | None = None) -> Path:
    """Write ``model``'s per-frame fusion as ``path`` (``.onnx``) and ``path.json`` (sidecar).

    Args:
        model: a :class:`~fusion_model.FusionModel` with the fit network, float32.
        path: output file; ``.onnx`` is added when missing.
        example_views: views of the example input used to trace (any count runs afterwards).
        frame_views: instead, a graph for exactly one frame of this many views (fixed shapes,
            the sidecar's ``fixed_shape``): the exporter folds all its shape arithmetic, about a
            fifth of the nodes (5,224 -> 4,134), and ONNX Runtime then runs a frame about 1.7x
            faster (the live path; also what a TensorRT engine wants).

    Returns:
        The ``.onnx`` path written.
    """
    path = Path(path)
    if path.suffix != ".onnx":
        path = path.with_name(path.name + ".onnx")
    path.parent.mkdir(parents=True, exist_ok=True)
    graph = FusionGraph(model.eval()).eval()
    B, V = (1, int(frame_views)) if frame_views else (2, int(example_views))
    if frame_views:
        axes = None
    else:
        axes = {name: {0: "batch", 1: "views"} for name in INPUTS}
        axes.update({name: {0: "batch"} for name in OUTPUTS})
        axes["view_weights"] = {0: "batch", 1: "views"}
    with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
        # Tracing warns about every shape check it folds into the graph: they hold for any batch
        # and view count (the parity test runs other counts).
        warnings.simplefilter("ignore")
        torch.onnx.export(graph, example_inputs(model, B, V), str(path), dynamo=False, opset_version=OPSET,
                          input_names=list(INPUTS), output_names=list(OUTPUTS), dynamic_axes=axes,
                          do_constant_folding=True)
    write_sidecar(path, model, FORMAT, [B, V] if frame_views else None, opset=OPSET)
    return path


def onnxruntime_module():
    """``onnxruntime``, imported only when asked for (an optional extra)."""
    try:
        import onnxruntime
    except ImportError as exc:
        raise ImportError("runtime 'onnxruntime' needs the onnx extra: pip install 'mvfuse[onnx]'") from exc
    return onnxruntime


class OnnxFusion(GraphFusion):
    """A :class:`~fusion_model.FusionModel` whose ``fuse`` / ``fuse_world`` run an exported
    graph (:func:`export_onnx`) on ONNX Runtime; everything else (body, subsample, metadata)
    is the torch model's.

    Args:
        model: the torch model the graph was exported from (checked by digest).
        path: the ``.onnx`` file (its ``.json`` sidecar beside it).
        threads: ONNX Runtime intra-op threads (``None``: torch's current thread count).
        frame_graphs: run single frames on a fixed-shape graph for their view count
            (:func:`cached_export` with ``frame_views``, exported on first use or by
            :meth:`prepare`), the rest on ``path``.
    """

    runtime = "onnxruntime"

    def __init__(self, model, path: str | Path, threads: int | None = None, *, frame_graphs: bool = False) -> None:
        super().__init__(model)
        self.path = Path(path)
        self._threads = int(threads or torch.get_num_threads())
        self._session, self._meta = self._open(self.path)
        self._frame_graphs = frame_graphs
        self._frames: dict[int, object] = {}

    def _open(self, path: Path):
        """An ONNX Runtime session on ``path`` and its sidecar, checked against the model."""
        ort = onnxruntime_module()
        meta = read_sidecar(path, self.model, FORMAT, "'mvfuse model export --onnx'")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self._threads
        opts.inter_op_num_threads = 1
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"]), meta

    def prepare(self, views: int) -> None:
        """Load (exporting on first use, a few seconds) the single-frame graph for ``views``
        cameras now, so that the first live frame does not wait for it."""
        if self._frame_graphs and views not in self._frames:
            self._frames[views] = self._open(cached_export(self.model, frame_views=views))[0]

    @property
    def meta_graph(self) -> dict:
        """The sidecar (opset, sizes, digest)."""
        return self._meta

    def _run(self, points: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
             mask: torch.Tensor) -> list[torch.Tensor]:
        B, V = points.shape[:2]
        fixed = self._meta.get("fixed_shape")
        if fixed is not None and [B, V] != fixed:
            raise ValueError(f"{self.path}: a graph for exactly {fixed[0]} frame of {fixed[1]} views "
                             f"(fixed_shape in its sidecar), got {B} frames of {V} views")
        session = self._session
        if B == 1 and self._frame_graphs:
            self.prepare(V)
            session = self._frames[V]
        feed = {"points_cam": points.numpy(), "cam_R": cam_R.numpy(), "cam_t": cam_t.numpy(), "mask": mask.numpy()}
        return [torch.from_numpy(np.asarray(a)) for a in session.run(None, feed)]


def cached_export(model, cache_dir: str | Path | None = None, *, frame_views: int | None = None) -> Path:
    """The ONNX export of ``model`` in the cache (:func:`fusion_model.graph_runtime.cache_file`,
    ``~/.cache/mvfuse/onnx``), written on first use (a few seconds). ``frame_views``: the
    single-frame graph for that many views (:func:`export_onnx`)."""
    path = cache_file(model, "onnx", ".onnx", cache_dir, frame_views=frame_views)
    if not (path.exists() and sidecar_path(path).exists()):
        export_onnx(model, path, frame_views=frame_views)
    return path


__all__ = ["OnnxFusion", "export_onnx", "cached_export", "onnxruntime_module", "OPSET", "FORMAT"]
