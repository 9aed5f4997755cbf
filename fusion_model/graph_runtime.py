"""What the compiled-graph runtimes of the per-frame fusion share.

Two runtimes run :meth:`FusionModel.fuse` as one compiled graph: ONNX Runtime on an exported
ONNX graph (:mod:`fusion_model.onnx_graph`) and AOTInductor on a compiled C++ package
(:mod:`fusion_model.aoti_graph`). Both trace :class:`FusionGraph`, name their files by the
weights and the code (:func:`model_digest`, :func:`graph_code_digest`) in one cache
(:func:`cache_file`), guard them with a JSON sidecar (:func:`write_sidecar`,
:func:`read_sidecar`), and run behind the model's own ``fuse`` / ``fuse_world`` calls
(:class:`GraphFusion`), so that the reconstruction, teleop, evaluation and benchmark code take
any runtime (:func:`with_runtime`).

Graph inputs (float32 unless said): ``points_cam [B, V, N, 3]`` metres, each view's subsampled
surface in its OpenCV camera frame; ``cam_R [B, V, 3, 3]`` ``R_cam_from_world``; ``cam_t [B, V, 3]``
metres; ``mask [B, V]`` bool, every row with at least one view (checked by :class:`GraphFusion`,
not by the graph). Outputs: ``joints [B, 24, 3]``, ``global_orient [B, 3, 3]``, ``body_pose
[B, 21, 3, 3]``, ``betas [B, S]``, ``transl [B, 3]``, ``view_weights [B, V]`` (world frame,
metres). Vertices, when asked for, are posed from those outputs by the torch body model.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import torch
from torch import nn

from fusion_model._checks import check_shape
from fusion_model.fusion import finite_views
from fusion_model.fused_body import FusedBody
from fusion_model.runtimes import check_runtime

INPUTS = ("points_cam", "cam_R", "cam_t", "mask")
OUTPUTS = ("joints", "global_orient", "body_pose", "betas", "transl", "view_weights")


class FusionGraph(nn.Module):
    """:meth:`FusionModel.fuse` on subsampled camera-frame surfaces, as a traceable module
    returning plain tensors (the graph's outputs, module doc)."""

    def __init__(self, model) -> None:
        super().__init__()
        if model.surface_fit is None:
            raise ValueError("a compiled graph needs the fit network (--network fit, the default)")
        self.model = model

    def forward(self, points_cam: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
                mask: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.model._fuse_fit(points_cam, cam_R, cam_t, mask, in_camera=True, refine=False,
                                   return_vertices=False)
        return out.joints, out.global_orient, out.body_pose, out.betas, out.transl, out.view_weights


def example_inputs(model, frames: int, views: int) -> tuple[torch.Tensor, ...]:
    """The graph's inputs (module doc) for ``frames`` procedural frames of ``views`` cameras: what
    an exporter traces."""
    from fusion_model.evaluate import benchmark_batch

    ex = benchmark_batch(model, views=views, frames=frames, seed=0)
    R, t = ex.R.float(), ex.t.float()
    points = torch.matmul(model.subsample(ex.points).float(), R.transpose(-1, -2)) + t[:, :, None]
    return points.contiguous(), R.contiguous(), t.contiguous(), torch.ones(frames, views, dtype=torch.bool)


def model_digest(model) -> str:
    """SHA-256 of the network's weights and the body fingerprint: names an export of this model."""
    h = hashlib.sha256(model.body.fingerprint.encode())
    for k, v in sorted(model.net.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    h.update(model.indices.numpy().tobytes())
    return h.hexdigest()[:16]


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


def cache_file(model, kind: str, suffix: str, cache_dir: str | Path | None = None, *,
               frame_views: int | None = None) -> Path:
    """Where the cache keeps ``model``'s ``kind`` export (``~/.cache/mvfuse/KIND`` or
    ``$MVFUSE_CACHE/KIND``, or ``cache_dir`` itself): named by the weights (:func:`model_digest`)
    and the code (:func:`graph_code_digest`), so that an upgrade of this package re-exports
    instead of running the graph the previous code traced; ``-frameV`` for a single-frame graph of
    ``V`` views."""
    root = Path(cache_dir) if cache_dir else Path(os.environ.get("MVFUSE_CACHE", Path.home() / ".cache" / "mvfuse")) / kind
    shape = f"-frame{int(frame_views)}" if frame_views else ""
    return root / f"fusion-{model_digest(model)}-{graph_code_digest()}{shape}{suffix}"


def sidecar_path(path: Path) -> Path:
    """``fusion.onnx`` -> ``fusion.onnx.json``."""
    return path.with_name(path.name + ".json")


def write_sidecar(path: Path, model, fmt: str, fixed_shape: list[int] | None, **extra) -> None:
    """The JSON beside a graph file: its format, the weights' digest, the body, sizes and the
    fixed ``[frames, views]`` shape (``None``: dynamic)."""
    sidecar = {
        "format": fmt, "model_digest": model_digest(model),
        "body": {"kind": model.body.kind, "fingerprint": model.body.fingerprint,
                 "num_vertices": model.body.num_vertices, "num_betas": model.net.config.num_betas},
        "num_points": model.num_points, "inputs": list(INPUTS), "outputs": list(OUTPUTS),
        "fixed_shape": fixed_shape, "network": asdict(model.net.config), "torch": torch.__version__, **extra,
    }
    sidecar_path(path).write_text(json.dumps(sidecar, indent=2))


def read_sidecar(path: Path, model, fmt: str, export_hint: str) -> dict:
    """``path``'s sidecar, checked against ``model``: ``FileNotFoundError`` without one,
    ``ValueError`` naming the key for another format, body or set of weights."""
    side = sidecar_path(path)
    if not side.exists():
        raise FileNotFoundError(f"{side}: no sidecar next to the graph file (export it with {export_hint})")
    meta = json.loads(side.read_text())
    if meta.get("format") != fmt:
        raise ValueError(f"{side}: format {meta.get('format')!r}, expected {fmt!r}")
    if meta["body"]["fingerprint"] != model.body.fingerprint:
        raise ValueError(f"{side}: body.fingerprint {meta['body']['fingerprint'][:12]}... differs from the "
                         f"loaded body's {model.body.fingerprint[:12]}...: the graph was exported for another body")
    if meta.get("model_digest") != model_digest(model):
        raise ValueError(f"{side}: model_digest {meta.get('model_digest')!r} is not this checkpoint's "
                         f"({model_digest(model)!r}): re-export it")
    return meta


class GraphFusion:
    """A :class:`~fusion_model.FusionModel` whose ``fuse`` / ``fuse_world`` run a compiled graph;
    everything else (body, subsample, metadata) is the torch model's. Subclasses run the graph
    (:meth:`_run`); this class checks and prepares its inputs and poses vertices when asked."""

    runtime: str
    batches_in_torch: bool = False
    """Run batches of several frames on the torch model itself (a runtime compiled for single
    frames only), as they are: world-frame ones not moved through the camera frames first."""

    def __init__(self, model) -> None:
        self.model = model

    def __getattr__(self, name: str):
        # Only reached for attributes this wrapper lacks: the torch model's. Not before the model
        # is set (copying or unpickling looks attributes up first), which would recurse.
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    def eval(self) -> GraphFusion:
        """Already inference-only (the torch model's ``eval`` would return the torch model)."""
        return self

    def _run(self, points: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
             mask: torch.Tensor) -> list[torch.Tensor]:
        """The graph on checked inputs (module doc; every value finite): its outputs in order."""
        raise NotImplementedError

    def _torch_batch(self, points: torch.Tensor) -> bool:
        return self.batches_in_torch and points.dim() == 4 and points.shape[0] != 1

    def fuse(self, points_cam: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
             mask: torch.Tensor | None = None, *, refine: bool = False, return_vertices: bool = False) -> FusedBody:
        """As :meth:`FusionModel.fuse` (``[B, V, P, 3]`` or ``[V, P, 3]`` camera-frame surfaces)."""
        if self._torch_batch(points_cam):
            with torch.inference_mode():
                return self.model.fuse(points_cam, cam_R, cam_t, mask, refine=refine, return_vertices=return_vertices)
        if refine:
            raise ValueError(f"refine=True: the pose prior is not part of the compiled graph; use runtime 'torch', not {self.runtime!r}")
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
        # Masked views holding NaN were zeroed by finite_views; the graph masks the rest.
        joints, go, bp, betas, transl, weights = self._run(pts.contiguous(), R.contiguous(), t.contiguous(), mask)
        verts = self.model.body(go, bp, betas, transl).vertices if return_vertices else None
        return FusedBody(go, bp, betas, transl, weights, joints, verts)

    def fuse_world(self, points_world: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
                   mask: torch.Tensor | None = None, *, refine: bool = False, return_vertices: bool = False) -> FusedBody:
        """As :meth:`FusionModel.fuse_world`: world-frame surfaces, moved to each camera's frame first."""
        check_shape(points_world, ["B", "V", "P", 3], "points_world")
        if self._torch_batch(points_world):
            with torch.inference_mode():
                return self.model.fuse_world(points_world, cam_R, cam_t, mask, refine=refine,
                                             return_vertices=return_vertices)
        B, V = points_world.shape[:2]
        R = torch.as_tensor(cam_R, dtype=points_world.dtype).expand(B, V, 3, 3)
        t = torch.as_tensor(cam_t, dtype=points_world.dtype).expand(B, V, 3)
        cam = torch.matmul(points_world, R.transpose(-1, -2)) + t[:, :, None]
        return self.fuse(cam, R, t, mask, refine=refine, return_vertices=return_vertices)

    def __call__(self, points_cam, cam_R, cam_t, mask=None) -> FusedBody:
        return self.fuse(points_cam, cam_R, cam_t, mask)


def with_runtime(model, runtime: str = "torch", *, onnx: str | Path | None = None, threads: int | None = None):
    """``model`` itself (``"torch"``), or wrapped to run on ONNX Runtime (``"onnxruntime"``: the
    graph ``onnx`` if given, else the cached exports: the batched graph and, for single frames,
    the fixed-shape one for their view count; :mod:`fusion_model.onnx_graph`) or to run single
    frames on AOTInductor packages (``"aoti"``, batches in torch; :mod:`fusion_model.aoti_graph`)."""
    if check_runtime(runtime) == "torch":
        return model
    if runtime == "onnxruntime":
        from fusion_model.onnx_graph import OnnxFusion, cached_export, onnxruntime_module

        onnxruntime_module()
        if onnx is not None:
            return OnnxFusion(model, onnx, threads=threads)
        return OnnxFusion(model, cached_export(model), threads=threads, frame_graphs=True)
    from fusion_model.aoti_graph import AotiFusion

    return AotiFusion(model)          # its kernels take torch's thread count


__all__ = ["FusionGraph", "GraphFusion", "INPUTS", "OUTPUTS", "cache_file", "example_inputs",
           "graph_code_digest", "model_digest", "read_sidecar", "sidecar_path", "with_runtime", "write_sidecar"]
