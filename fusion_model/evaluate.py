"""Held-out benchmarks: the learned fusion against the monocular views and the classical baselines.

Two sets, side by side: the **procedural** set (the motion library, the same generator as
training, with its own seed stream: rigs, motions and shapes are not those of training) and the
**real-motion** set (motion-capture clips imported with ``mvfuse motion import``, every frame in
order, seen by one fixed random rig per clip). A model judged only on the generator that made
its training data has not been judged: the real clips are for evaluation only.

Every method gets the same inputs -- each view's predicted subsampled surface in the world frame,
its 2D keypoints and the calibrated cameras -- and is scored against the true body:

* ``single_view_raw``: the monocular predictions as they come (their own joints), mean over views;
* ``raw_naive_mean``: the per-frame mean of the views' own joints (and surfaces) in the world
  frame: what averaging the cameras gives without any model;
* ``dlt``: the views' 2D keypoints triangulated (linear DLT; the classical multi-view answer;
  joints only, so no PVE or orientation);
* ``single_view``: each view alone through the single-view path (the network with one view;
  root = that view's own pelvis); mean over views, plus the oracle best view per frame;
* ``naive``: the views' world-frame surfaces averaged, then decoded as one view;
* ``iterative``: multi-view fitting -- body parameters optimised with Adam (a few hundred steps)
  to all views' root-relative surfaces and their 2D keypoints, with a small pose/shape prior;
* ``fusion``: the learned fusion (root from the calibrated pelvis rays);
* ``fusion_smoothed`` (real clips, when the caller gives a smoother): the fusion's per-frame
  output smoothed over time as ``mvfuse reconstruct`` writes it. With the error model's default
  independent errors from frame to frame this flatters smoothing; ``correlation_s`` of the error
  model (``mvfuse eval --error-correlation``) makes the errors persist as a real estimator's do.

Metrics: MPJPE (root-aligned, 24 joints), PA-MPJPE, PVE (root-aligned; all vertices, or the
subsample for the raw rows), world error (unaligned joints), root error, global orientation
error, jitter (acceleration error, real clips only: their frames are consecutive) and wall time
per frame (batched over the set).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from fusion_model.canonical import hip_yaw, yaw_rotation
from fusion_model.frames import world_from_smpl
from fusion_model.fused_body import FusedBody
from fusion_model.fusion import FusionModel
from fusion_model.metrics import (acceleration_error, mpjpe, orientation_error_deg, pa_mpjpe, pve, root_error,
                                  world_joint_error)
from fusion_model.root import camera_centres, intersect_rays
from fusion_model.rotations import matrix_to_rot6d, rot6d_to_matrix
from fusion_model.synth.errors import DEFAULT_ERRORS, ErrorModel
from fusion_model.synth.generator import SynthBatch, SynthConfig, SynthGenerator
from fusion_model.synth.posing import SubsetBody
from fusion_model.synth.rigs import random_rig

EVAL_SEED_OFFSET = 2_000_003
"""Held-out seeds live far from training's (``seed * 1000 + rank``) and validation's streams."""

METHODS = ("single_view_raw", "raw_naive_mean", "dlt", "single_view", "naive", "iterative", "fusion")

Smooth = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, float],
                  tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]
"""``(global_orient [T, 3, 3], body_pose [T, 21, 3, 3], betas [T, S], transl [T, 3], fps) -> the
same, smoothed``: one person's track over consecutive frames (``multiview.smoothing.smooth_track``
with the body bound, injected by the caller: ``fusion_model`` does not import ``multiview``)."""

Triangulate = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``(cam_from_world [V, 3, 4], xy [V, N, 2] normalised image coordinates, weights [V, N]) ->
points [N, 3]`` world (NaN where it cannot): ``calib.triangulate.dlt``, injected by the caller
(``fusion_model`` does not import ``calib``)."""


@dataclass(frozen=True)
class Prediction:
    """One method's world-frame bodies for the benchmark frames (``None``: the method has none)."""

    joints: torch.Tensor                  # [F, 24, 3]
    vertices: torch.Tensor | None         # [F, Vb, 3] all vertices, or [F, N, 3] the subsample (raw rows)
    global_orient: torch.Tensor | None    # [F, 3, 3]
    seconds: float


def benchmark_batch(model: FusionModel, views: int = 2, frames: int = 256, seed: int = 0,
                    errors: ErrorModel = DEFAULT_ERRORS) -> SynthBatch:
    """The seeded held-out batch: ``frames`` samples with exactly ``views`` cameras each (none missed)."""
    gen = SynthGenerator(model.body_arrays, model.indices.numpy(), SynthConfig(errors=replace(errors, miss_prob=0.0)),
                         seed=EVAL_SEED_OFFSET + seed)
    return gen.batch(frames, num_views=views)


def motion_batch(model: FusionModel, clip, views: int = 2, seed: int = 0, errors: ErrorModel = DEFAULT_ERRORS,
                 max_frames: int | None = None) -> SynthBatch:
    """A real-motion clip seen by one fixed random rig of ``views`` cameras, every frame in order.

    ``clip``: a :class:`fusion_model.motion.MotionClip` (``global_orient [T, 3, 3]`` world,
    ``body_pose [T, 21, 3, 3]``, ``betas``, ``transl [T, 3]``, ``fps``) fitted to this body model.
    The rig looks at the clip's mean pelvis; errors are drawn per frame (none missed), over time
    as ``errors.correlation_s`` says (0: independent from frame to frame).
    ``extras["fps"]`` holds the clip's rate.
    """
    gen = SynthGenerator(model.body_arrays, model.indices.numpy(), SynthConfig(errors=replace(errors, miss_prob=0.0)),
                         seed=EVAL_SEED_OFFSET + seed)
    T = clip.global_orient.shape[0] if max_frames is None else min(max_frames, clip.global_orient.shape[0])
    t = lambda a: torch.as_tensor(np.asarray(a[:T]), dtype=torch.float32)  # noqa: E731
    go, bp, transl = t(clip.global_orient), t(clip.body_pose), t(clip.transl)
    S = gen.body.num_betas
    betas = torch.zeros(T, S)
    k = min(S, len(clip.betas))
    betas[:, :k] = torch.as_tensor(np.asarray(clip.betas[:k]), dtype=torch.float32)
    pelvis = gen.body.joints(gen._rot_mats(go, bp), betas)[:, 0] + transl
    rig = random_rig(gen.rng, views, subject=pelvis.double().mean(0).numpy(), distance=gen.config.distance,
                     height=gen.config.height)
    batch = gen.observe(go, bp, betas, transl, rig=rig, frame_rate=float(clip.fps))
    batch.extras["fps"] = float(clip.fps)
    return batch


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _from_fused(model: FusionModel, fused, seconds: float) -> Prediction:
    verts = model.body(fused.global_orient, fused.body_pose, fused.betas, fused.transl).vertices
    return Prediction(fused.joints, verts, fused.global_orient, seconds)


@torch.no_grad()
def run_fusion(model: FusionModel, batch: SynthBatch, refine: bool = False) -> tuple[Prediction, FusedBody]:
    """The learned fusion on all views; returns the prediction and the fused body itself (its
    parameters, ``view_weights [F, V]``)."""
    fused, s = _timed(lambda: model.fuse_world(batch.points, batch.R, batch.t, batch.mask, refine=refine))
    return _from_fused(model, fused, s), fused


@torch.no_grad()
def run_fusion_smoothed(model: FusionModel, fusion: Prediction, fused: FusedBody, fps: float,
                        smooth: Smooth) -> Prediction:
    """A clip's fusion (:func:`run_fusion`: its prediction and fused body, consecutive frames at
    ``fps``) smoothed over time by ``smooth``; its time is the fusion's plus the smoothing's."""
    def go():
        go_, bp, betas, transl = smooth(fused.global_orient, fused.body_pose, fused.betas, fused.transl, fps)
        return model.body(go_, bp, betas, transl), go_
    (posed, go_), s = _timed(go)
    return Prediction(posed.joints, posed.vertices, go_, fusion.seconds + s)


@torch.no_grad()
def run_single_views(model: FusionModel, batch: SynthBatch) -> list[Prediction]:
    """Each view alone (the single-view path), one prediction per view."""
    out = []
    for v in range(batch.points.shape[1]):
        sb = batch.select_views([v])
        fused, s = _timed(lambda: model.fuse_world(sb.points, sb.R, sb.t, sb.mask))
        out.append(_from_fused(model, fused, s))
    return out


@torch.no_grad()
def run_naive(model: FusionModel, batch: SynthBatch) -> Prediction:
    """Average the views' world-frame surfaces vertex by vertex, then decode as one view."""
    def go():
        m = batch.mask.float()[..., None, None]
        mean = (batch.points * m).sum(1, keepdim=True) / m.sum(1, keepdim=True)
        return model.fuse_world(mean, batch.R[:, :1], batch.t[:, :1])
    fused, s = _timed(go)
    return _from_fused(model, fused, s)


def _fit_loss(subset, p_go, p_bp, p_be, p_tr, rel, m, R, t, K, focal, kp2d, eye2, eye6, w_2d, w_pose, w_betas):
    """Summed fitting loss over frames (see :func:`run_iterative`)."""
    go, bp = rot6d_to_matrix(p_go), rot6d_to_matrix(p_bp)
    rot = torch.cat([go[:, None], bp, eye2], 1)
    sp, sj = subset(rot, p_be)
    sp_rel, sj_w = sp - sj[:, :1], sj - sj[:, :1] + p_tr[:, None]
    surf = ((sp_rel[:, None] - rel).pow(2).sum(-1).mean(-1) * m).sum(1) / m.sum(1)
    cam = torch.einsum("fvij,fkj->fvki", R, sj_w) + t[:, :, None]
    uv = torch.einsum("fvij,fvkj->fvki", K, cam)
    uv = uv[..., :2] / uv[..., 2:].clamp_min(1e-3)
    r2d = ((uv - kp2d).pow(2).sum(-1).mean(-1) / focal.pow(2) * m).sum(1) / m.sum(1)
    prior = w_pose * (p_bp - eye6).pow(2).sum((-1, -2)) + w_betas * p_be.pow(2).sum(-1)
    return (surf + w_2d * r2d + prior).sum()


def run_iterative(model: FusionModel, batch: SynthBatch, steps: int = 300, lr: float = 0.03,
                  w_2d: float = 3.0, w_pose: float = 1e-4, w_betas: float = 0.0) -> Prediction:
    """Multi-view fitting of body parameters to all views (batched over frames; see module doc).

    Loss per frame: mean squared distance between the model's subsampled surface and each view's
    surface (both pelvis-relative: monocular depth is unreliable), plus the 2D keypoint
    reprojection error in each camera (normalised by focal length; this fixes the translation),
    plus a small L2 prior on the pose (6D distance from rest) and optionally on the betas.

    The default weights are the best of a grid (``w_pose`` 0 / 1e-4 / 1e-3, ``w_betas`` 0 / 1e-3,
    ``w_2d`` 0.3 / 1 / 3 / 10) on a benchmark seed that no reported number uses (99, 96 frames):
    41.3 mm there, against 47.9 mm with the earlier 1e-3 / 1e-3 / 1, whose shape prior pulled the
    betas toward the mean more than the surfaces pulled them back. On noisy views 300 steps are
    enough (1,000 steps: 40.9 mm); on exact views it stops short of the truth (9.4 mm MPJPE at 300
    steps, 7.2 at 1,000: first-order steps through the kinematic chain are slow to settle).
    """
    t0 = time.perf_counter()
    b = model.body
    dt = b.dtype
    subset = SubsetBody(model.body_arrays, model.indices.numpy(), dtype=dt)
    F, V = batch.mask.shape
    mask = batch.mask
    m = mask.to(dt)
    pts = batch.points.to(dt)
    pel = model.pelvis(pts)
    rel = pts - pel[:, :, None]
    R, t, K = batch.R.to(dt), batch.t.to(dt), batch.K.to(dt)
    # Initialisation: upright, facing as the mean hip axis says, rest pose, root at the ray intersection.
    yaw = hip_yaw(pts, mask, model.regressor[1:3])
    go0 = yaw_rotation(yaw) @ world_from_smpl(dt)
    root0 = intersect_rays(camera_centres(R, t), pel, mask, depth_prior=model.root_depth_prior)
    eye6 = matrix_to_rot6d(torch.eye(3, dtype=dt)).expand(F, 21, 6)
    p_go = matrix_to_rot6d(go0).clone().requires_grad_(True)
    p_bp = eye6.clone().requires_grad_(True)
    p_be = torch.zeros(F, min(10, b.num_betas), dtype=dt, requires_grad=True)
    p_tr = root0.clone().requires_grad_(True)     # the pelvis position; transl follows
    opt = torch.optim.Adam([p_go, p_bp, p_be, p_tr], lr=lr)
    focal = K[:, :, 0, 0]
    eye2 = torch.eye(3, dtype=dt).expand(F, 2, 3, 3)
    for _ in range(steps):
        with torch.enable_grad():           # also when called under no_grad (benchmarks)
            loss = _fit_loss(subset, p_go, p_bp, p_be, p_tr, rel, m, R, t, K, focal, batch.keypoints_2d.to(dt),
                             eye2, eye6, w_2d, w_pose, w_betas)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        go, bp, be = rot6d_to_matrix(p_go), rot6d_to_matrix(p_bp), p_be
        eye = torch.eye(3, dtype=dt).expand(F, 3, 3)
        transl = p_tr - b.joints(eye, bp, be)[:, 0]
        out = b(go, bp, be, transl)
    return Prediction(out.joints, out.vertices, go, time.perf_counter() - t0)


def run_raw_naive_mean(batch: SynthBatch) -> Prediction:
    """The per-frame mean of the available views' own joints and surfaces, world frame (no model)."""
    t0 = time.perf_counter()
    m = batch.mask.to(batch.points.dtype)
    mean = lambda x: (x * m.view(*m.shape, 1, 1)).sum(1) / m.sum(1).view(-1, 1, 1)  # noqa: E731
    return Prediction(mean(batch.view_joints), mean(batch.points), None, time.perf_counter() - t0)


def run_dlt(batch: SynthBatch, triangulate: Triangulate) -> Prediction:
    """The views' 2D keypoints triangulated frame by frame (``triangulate``, e.g. ``calib.triangulate.dlt``)."""
    t0 = time.perf_counter()
    F, V = batch.mask.shape
    K = batch.K.double()
    uv1 = torch.cat([batch.keypoints_2d.double(), torch.ones_like(batch.keypoints_2d[..., :1]).double()], -1)
    xy = torch.einsum("fvij,fvkj->fvki", torch.linalg.inv(K), uv1)[..., :2]          # normalised coordinates
    P = torch.cat([batch.R.double(), batch.t.double()[..., None]], -1)                  # [F, V, 3, 4]
    w = batch.mask.double()[..., None].expand(F, V, xy.shape[2])
    out = np.stack([triangulate(P[f].numpy(), xy[f].numpy(), w[f].numpy()) for f in range(F)])
    return Prediction(torch.as_tensor(out, dtype=batch.points.dtype), None, None, time.perf_counter() - t0)


def _truth(batch: SynthBatch, model: FusionModel):
    return model.body(batch.global_orient, batch.body_pose, batch.betas, batch.transl)


def score(pred: Prediction, batch: SynthBatch, model: FusionModel, truth=None) -> dict[str, float]:
    """Mean metrics of one method (millimetres, degrees, ms per frame; NaN where it has no such output),
    and ``mpjpe_p95_mm``, the 95th percentile of the per-frame MPJPE (the worst frames).

    ``jitter_mm`` (mm/frame^2) is scored when ``batch.extras`` has ``"fps"`` (consecutive frames).
    """
    with torch.no_grad():
        true = _truth(batch, model) if truth is None else truth
        j, tj = pred.joints.float(), true.joints.float()
        F = j.shape[0]
        nan = float("nan")
        if pred.vertices is None:
            pve_mm = nan
        else:
            tv = batch.gt_points if pred.vertices.shape[1] == batch.gt_points.shape[1] else true.vertices
            pve_mm = 1000 * float(pve(pred.vertices.float(), tv.float(), j[:, 0], tj[:, 0]).mean())
        per_frame = mpjpe(j, tj)
        out = {
            "mpjpe_mm": 1000 * float(per_frame.mean()),
            "mpjpe_p95_mm": 1000 * float(per_frame.quantile(0.95)),
            "pa_mpjpe_mm": 1000 * float(pa_mpjpe(j, tj).mean()),
            "pve_mm": pve_mm,
            "world_mm": 1000 * float(world_joint_error(j, tj).mean()),
            "root_err_mm": 1000 * float(root_error(j[:, 0], tj[:, 0]).mean()),
            "orient_err_deg": nan if pred.global_orient is None else
            float(orientation_error_deg(pred.global_orient.float(), batch.global_orient.float()).mean()),
            "ms_per_frame": 1000 * pred.seconds / F,
        }
        if "fps" in batch.extras and F >= 3:
            out["jitter_mm"] = 1000 * float(acceleration_error(j, tj).mean())
        return out


def score_raw_views(batch: SynthBatch, model: FusionModel, truth=None) -> dict[str, float]:
    """The monocular predictions themselves (their own joints and surfaces), mean over views.

    What a user has without any conversion or fusion: each view's predicted joints (SAM 3D
    Body's ``pred_keypoints_3d``), its surface (here the subsample, for PVE) and orientation.
    """
    V = batch.points.shape[1]
    scores = [score(Prediction(batch.view_joints[:, v], batch.points[:, v], batch.view_global_orient[:, v], 0.0),
                    batch, model, truth) for v in range(V)]
    return {k: float(np.mean([sc[k] for sc in scores])) for k in scores[0]}


def _per_frame_mpjpe(pred: Prediction, truth) -> torch.Tensor:
    return mpjpe(pred.joints.float(), truth.joints.float())


def evaluate_batch(model: FusionModel, batch: SynthBatch, iterative_steps: int = 300, refine: bool = False,
                   triangulate: Triangulate | None = None, smooth: Smooth | None = None) -> dict[str, dict[str, float]]:
    """Every method on one benchmark batch: ``{method: metrics}`` (module doc).

    ``single_view`` adds ``best_view_mpjpe_mm`` (oracle best view per frame); ``fusion`` adds
    ``weight_error_corr`` (Pearson correlation, over frames, of each view's weight and its
    single-view MPJPE, views centred per frame: negative = more weight on the less wrong view) and
    ``better_view_weight_share`` (fraction of frames whose larger weight is on the lower-error view).
    ``dlt`` needs ``triangulate`` and two views; ``iterative`` is skipped with 0 steps;
    ``fusion_smoothed`` needs ``smooth`` and consecutive frames (``batch.extras["fps"]``).
    """
    model = model.eval()
    with torch.no_grad():
        truth = _truth(batch, model)
    views = batch.mask.shape[1]
    singles = run_single_views(model, batch)
    s_scores = [score(p, batch, model, truth) for p in singles]
    per_view = torch.stack([_per_frame_mpjpe(p, truth) for p in singles], 1)       # [F, V]
    single = {k: float(np.mean([s[k] for s in s_scores])) for k in s_scores[0]}
    single["best_view_mpjpe_mm"] = 1000 * float(per_view.min(1).values.mean())
    fusion_pred, fused = run_fusion(model, batch)
    weights = fused.view_weights
    fusion = score(fusion_pred, batch, model, truth)
    if views > 1:
        w = weights - weights.mean(1, keepdim=True)
        e = per_view - per_view.mean(1, keepdim=True)
        fusion["weight_error_corr"] = float((w * e).sum() / (w.norm() * e.norm()).clamp_min(1e-12))
        fusion["better_view_weight_share"] = float((weights.argmax(1) == per_view.argmin(1)).float().mean())
    methods = {"single_view_raw": score_raw_views(batch, model, truth),
               "raw_naive_mean": score(run_raw_naive_mean(batch), batch, model, truth)}
    if triangulate is not None and views > 1:
        methods["dlt"] = score(run_dlt(batch, triangulate), batch, model, truth)
    methods["single_view"] = single
    methods["naive"] = score(run_naive(model, batch), batch, model, truth)
    if iterative_steps > 0:
        methods["iterative"] = score(run_iterative(model, batch, steps=iterative_steps), batch, model, truth)
    methods["fusion"] = fusion
    if smooth is not None and "fps" in batch.extras:
        methods["fusion_smoothed"] = score(run_fusion_smoothed(model, fusion_pred, fused, batch.extras["fps"], smooth),
                                           batch, model, truth)
    if refine and model.prior is not None:
        methods["fusion_refined"] = score(run_fusion(model, batch, refine=True)[0], batch, model, truth)
    return methods


def evaluate(model: FusionModel, views: int = 2, frames: int = 256, seed: int = 0, iterative_steps: int = 300,
             refine: bool = False, errors: ErrorModel = DEFAULT_ERRORS, threads: int | None = None,
             motion: Sequence = (), triangulate: Triangulate | None = None,
             motion_frames: int | None = None, smooth: Smooth | None = None) -> dict:
    """Run the benchmarks; returns ``{"views", "frames", "seed", "methods": {name: metrics}}`` for the
    procedural set and, with ``motion`` (:class:`fusion_model.motion.MotionClip` s), ``"real":
    {clip name: {"frames", "fps", "methods"}}`` and ``"real_mean"`` (metrics averaged over the
    clips, each clip weighted equally). ``motion_frames`` caps each clip's frames (quick runs).
    ``errors.correlation_s`` applies to the clips (consecutive frames); the procedural set's
    frames are independent samples. See :func:`evaluate_batch` for the methods.
    """
    if threads:
        torch.set_num_threads(threads)
    batch = benchmark_batch(model, views, frames, seed, errors)
    result = {"views": views, "frames": frames, "seed": seed,
              "methods": evaluate_batch(model, batch, iterative_steps, refine, triangulate)}
    if errors.correlation_s > 0:
        result["error_correlation_s"] = errors.correlation_s
    if motion:
        real = {}
        for i, clip in enumerate(motion):
            b = motion_batch(model, clip, views, seed + i, errors, motion_frames)
            real[clip.name] = {"frames": int(b.mask.shape[0]), "fps": b.extras["fps"],
                               "methods": evaluate_batch(model, b, iterative_steps, refine, triangulate, smooth)}
        result["real"] = real
        names = list(next(iter(real.values()))["methods"])
        result["real_mean"] = {m: {k: float(np.mean([r["methods"][m][k] for r in real.values()]))
                                   for k in next(iter(real.values()))["methods"][m]} for m in names}
    return result


__all__ = ["evaluate", "evaluate_batch", "benchmark_batch", "motion_batch", "run_fusion", "run_fusion_smoothed",
           "run_single_views", "run_naive", "run_raw_naive_mean", "run_dlt", "run_iterative", "score", "METHODS",
           "Smooth", "Triangulate"]
