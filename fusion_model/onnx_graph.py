"""The per-frame fusion as one ONNX graph, and ONNX Runtime running it in the model's place.

:func:`export_onnx` writes the whole fit-network path of :class:`~fusion_model.FusionModel`
(camera -> world, the views' closed-form fits, their fusion, the network's correction, the root
from the pelvis rays, forward kinematics to the joints) as one graph
with dynamic batch and view counts and a view mask, plus a JSON sidecar (body fingerprint, sizes,
opset, inputs and outputs). :class:`OnnxFusion` runs such a graph with ONNX Runtime behind the
same ``fuse`` / ``fuse_world`` calls, so the reconstruction, teleop, evaluation and benchmark
code take either runtime.

Graph inputs (float32 unless said): ``points_cam [B, V, N, 3]`` metres, each view's subsampled
surface in its OpenCV camera frame; ``cam_R [B, V, 3, 3]`` ``R_cam_from_world``; ``cam_t [B, V, 3]``
metres; ``mask [B, V]`` bool, every row with at least one view (checked by :class:`OnnxFusion`,
not by the graph). Outputs: ``joints [B, 24, 3]``, ``global_orient [B, 3, 3]``, ``body_pose
[B, 21, 3, 3]``, ``betas [B, S]``, ``transl [B, 3]``, ``view_weights [B, V]`` (world frame,
metres). Vertices, when asked for, are posed from those outputs by the torch body model
(its sparse pose correctives have no ONNX form).

Operators: the graph uses only standard ONNX operators of opset 17 (the list:
``docs/fusion_model.md``, "One graph"; no linear-algebra operators:
the 3 x 3 inverses are closed form, the shape solve is Gauss-Jordan unrolled, see
:mod:`fusion_model.linalg`), so TensorRT and other runtimes that cover opset 17 can load it
(untested here: no GPU). The TorchScript exporter writes it in seconds; the dynamo exporter gives
the same graph in minutes on this path's ~3,400 traced ops, so it is not used.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fusion_model._checks import check_shape
from fusion_model.fusion import finite_views
from fusion_model.fused_body import FusedBody

OPSET = 17
INPUTS = ("points_cam", "cam_R", "cam_t", "mask")
OUTPUTS = ("joints", "global_orient", "body_pose", "betas", "transl", "view_weights")
FORMAT = "mvfuse-fusion-onnx/1"


class FusionGraph(nn.Module):
    """:meth:`FusionModel.fuse` on subsampled camera-frame surfaces, as a traceable module
    returning plain tensors (the graph's outputs, module doc)."""

    def __init__(self, model) -> None:
        super().__init__()
        if model.surface_fit is None:
            raise ValueError("export_onnx: only the fit network (--network fit, the default) exports as one graph")
        self.model = model

    def forward(self, points_cam: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
                mask: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.model._fuse_fit(points_cam, cam_R, cam_t, mask, in_camera=True, refine=False,
                                   return_vertices=False)
        return out.joints, out.global_orient, out.body_pose, out.betas, out.transl, out.view_weights


def model_digest(model) -> str:
    """SHA-256 of the network's weights and the body fingerprint: names an export of this model."""
    h = hashlib.sha256(model.body.fingerprint.encode())
    for k, v in sorted(model.net.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    h.update(model.indices.numpy().tobytes())
    return h.hexdigest()[:16]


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
    (B, V), N = ((1, int(frame_views)) if frame_views else (2, int(example_views))), model.num_points
    from fusion_model.evaluate import benchmark_batch

    ex = benchmark_batch(model, views=V, frames=B, seed=0)
    R, t = ex.R.float(), ex.t.float()
    points = torch.matmul(model.subsample(ex.points).float(), R.transpose(-1, -2)) + t[:, :, None]
    mask = torch.ones(B, V, dtype=torch.bool)
    outputs = OUTPUTS
    if frame_views:
        axes = None
    else:
        axes = {name: {0: "batch", 1: "views"} for name in INPUTS}
        axes.update({name: {0: "batch"} for name in outputs})
        axes["view_weights"] = {0: "batch", 1: "views"}
    with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
        # Tracing warns about every shape check it folds into the graph: they hold for any batch
        # and view count (the parity test runs other counts).
        warnings.simplefilter("ignore")
        torch.onnx.export(graph, (points, R, t, mask), str(path), dynamo=False, opset_version=OPSET,
                          input_names=list(INPUTS), output_names=list(outputs), dynamic_axes=axes,
                          do_constant_folding=True)
    sidecar = {
        "format": FORMAT, "opset": OPSET, "model_digest": model_digest(model),
        "body": {"kind": model.body.kind, "fingerprint": model.body.fingerprint,
                 "num_vertices": model.body.num_vertices, "num_betas": model.net.config.num_betas},
        "num_points": N, "inputs": list(INPUTS), "outputs": list(outputs),
        "fixed_shape": [B, V] if frame_views else None,
        "network": asdict(model.net.config), "torch": torch.__version__,
    }
    path.with_name(path.name + ".json").write_text(json.dumps(sidecar, indent=2))
    return path


def _onnxruntime():
    try:
        import onnxruntime
    except ImportError as exc:
        raise ImportError("runtime 'onnxruntime' needs the onnx extra: pip install 'mvfuse[onnx]'") from exc
    return onnxruntime


class OnnxFusion:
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

    def __init__(self, model, path: str | Path, threads: int | None = None, *, frame_graphs: bool = False) -> None:
        self.model, self.path = model, Path(path)
        self._threads = int(threads or torch.get_num_threads())
        self._session, self._meta = self._open(self.path)
        self._frame_graphs = frame_graphs
        self._frames: dict[int, object] = {}
        self.runtime = "onnxruntime"

    def _open(self, path: Path):
        """An ONNX Runtime session on ``path`` and its sidecar, checked against the model."""
        ort = _onnxruntime()
        side = path.with_name(path.name + ".json")
        if not side.exists():
            raise FileNotFoundError(f"{side}: no sidecar next to the ONNX graph (export it with 'mvfuse model export --onnx')")
        meta = json.loads(side.read_text())
        if meta.get("format") != FORMAT:
            raise ValueError(f"{side}: format {meta.get('format')!r}, expected {FORMAT!r}")
        if meta["body"]["fingerprint"] != self.model.body.fingerprint:
            raise ValueError(f"{side}: body.fingerprint {meta['body']['fingerprint'][:12]}... differs from the "
                             f"loaded body's {self.model.body.fingerprint[:12]}...: the graph was exported for another body")
        if meta.get("model_digest") != model_digest(self.model):
            raise ValueError(f"{side}: model_digest {meta.get('model_digest')!r} is not this checkpoint's "
                             f"({model_digest(self.model)!r}): re-export it")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self._threads
        opts.inter_op_num_threads = 1
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"]), meta

    def prepare(self, views: int) -> None:
        """Load (exporting on first use, a few seconds) the single-frame graph for ``views``
        cameras now, so that the first live frame does not wait for it."""
        if self._frame_graphs and views not in self._frames:
            self._frames[views] = self._open(cached_export(self.model, frame_views=views))[0]

    def __getattr__(self, name: str):
        # Only reached for attributes this wrapper lacks: the torch model's. Not before the model
        # is set (copying or unpickling looks attributes up first), which would recurse.
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    def eval(self) -> OnnxFusion:
        """Already inference-only (the torch model's ``eval`` would return the torch model)."""
        return self

    @property
    def meta_graph(self) -> dict:
        """The sidecar (opset, sizes, digest)."""
        return self._meta

    def fuse(self, points_cam: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
             mask: torch.Tensor | None = None, *, refine: bool = False, return_vertices: bool = False) -> FusedBody:
        """As :meth:`FusionModel.fuse` (``[B, V, P, 3]`` or ``[V, P, 3]`` camera-frame surfaces)."""
        if refine:
            raise ValueError("refine=True: the pose prior is not part of the exported graph; use runtime 'torch'")
        if points_cam.dim() == 3:
            points_cam = points_cam[None]
            mask = None if mask is None else mask.reshape(1, -1)
        check_shape(points_cam, ["B", "V", "P", 3], "points_cam")
        points_cam = finite_views(points_cam, mask)
        B, V = points_cam.shape[:2]
        pts = self.model.subsample(points_cam.to(torch.float32))
        R = torch.as_tensor(cam_R, dtype=torch.float32).expand(B, V, 3, 3)
        t = torch.as_tensor(cam_t, dtype=torch.float32).expand(B, V, 3)
        mask = torch.ones(B, V, dtype=torch.bool) if mask is None else mask.bool()   # shape checked above
        if not bool(mask.any(1).all()):
            raise ValueError("view mask: every row needs at least one available view")
        fixed = self._meta.get("fixed_shape")
        if fixed is not None and [B, V] != fixed:
            raise ValueError(f"{self.path}: a graph for exactly {fixed[0]} frame of {fixed[1]} views "
                             f"(fixed_shape in its sidecar), got {B} frames of {V} views")
        session = self._session
        if B == 1 and self._frame_graphs:
            self.prepare(V)
            session = self._frames[V]
        # Masked views may hold anything; the graph masks them, but NaN must not reach it.
        pts = pts.masked_fill(~mask[..., None, None], 0.0)
        feed = {"points_cam": pts.contiguous().numpy(), "cam_R": R.contiguous().numpy(),
                "cam_t": t.contiguous().numpy(), "mask": mask.numpy()}
        out = [torch.from_numpy(np.asarray(a)) for a in session.run(None, feed)]
        joints, go, bp, betas, transl, weights = out
        verts = self.model.body(go, bp, betas, transl).vertices if return_vertices else None
        return FusedBody(go, bp, betas, transl, weights, joints, verts)

    def fuse_world(self, points_world: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
                   mask: torch.Tensor | None = None, *, refine: bool = False, return_vertices: bool = False) -> FusedBody:
        """As :meth:`FusionModel.fuse_world`: world-frame surfaces, moved to each camera's frame first."""
        check_shape(points_world, ["B", "V", "P", 3], "points_world")
        B, V = points_world.shape[:2]
        R = torch.as_tensor(cam_R, dtype=points_world.dtype).expand(B, V, 3, 3)
        t = torch.as_tensor(cam_t, dtype=points_world.dtype).expand(B, V, 3)
        cam = torch.matmul(points_world, R.transpose(-1, -2)) + t[:, :, None]
        return self.fuse(cam, R, t, mask, refine=refine, return_vertices=return_vertices)

    def __call__(self, points_cam, cam_R, cam_t, mask=None) -> FusedBody:
        return self.fuse(points_cam, cam_R, cam_t, mask)


@functools.cache
def graph_code_digest() -> str:
    """SHA-256 of the code a graph is traced from (every ``.py`` of :mod:`fusion_model`) and of
    the torch version that traces it: the same weights traced by other code are another graph."""
    h = hashlib.sha256(torch.__version__.encode())
    root = Path(__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def cached_export(model, cache_dir: str | Path | None = None, *, frame_views: int | None = None) -> Path:
    """The ONNX export of ``model`` in the cache (``~/.cache/mvfuse/onnx`` or
    ``$MVFUSE_CACHE/onnx``), written on first use (a few seconds); named by the weights
    (:func:`model_digest`) and the code (:func:`graph_code_digest`), so that an upgrade of this
    package re-exports instead of running the graph the previous code traced. ``frame_views``:
    the single-frame graph for that many views (:func:`export_onnx`)."""
    root = Path(cache_dir) if cache_dir else Path(os.environ.get("MVFUSE_CACHE", Path.home() / ".cache" / "mvfuse")) / "onnx"
    shape = f"-frame{int(frame_views)}" if frame_views else ""
    path = root / f"fusion-{model_digest(model)}-{graph_code_digest()}{shape}.onnx"
    if not (path.exists() and path.with_name(path.name + ".json").exists()):
        export_onnx(model, path, frame_views=frame_views)
    return path


def with_runtime(model, runtime: str = "torch", *, onnx: str | Path | None = None, threads: int | None = None):
    """``model`` itself (``"torch"``) or wrapped to run on ONNX Runtime (``"onnxruntime"``: the
    graph ``onnx`` if given, else the cached exports, :func:`cached_export`: the batched graph
    and, for single frames, the fixed-shape one for their view count)."""
    if runtime == "torch":
        return model
    if runtime != "onnxruntime":
        raise ValueError(f"runtime: expected 'torch' or 'onnxruntime', got {runtime!r}")
    _onnxruntime()
    if onnx is not None:
        return OnnxFusion(model, onnx, threads=threads)
    return OnnxFusion(model, cached_export(model), threads=threads, frame_graphs=True)


__all__ = ["FusionGraph", "OnnxFusion", "export_onnx", "cached_export", "with_runtime", "model_digest",
           "graph_code_digest", "OPSET"]
