"""Held-out synthetic benchmark: the learned fusion against single views, naive fusion and fitting.

Every method gets the same inputs -- each view's predicted subsampled surface in the world frame,
its 2D keypoints and the calibrated cameras -- and is scored against the true body:

* ``single_view_raw``: the monocular predictions as they come (their own joints), for reference;
* ``single_view``: each view alone through the single-view path (the network with one view;
  root = that view's own pelvis); mean over views, plus the oracle best view per frame;
* ``naive``: the views' world-frame surfaces averaged, then decoded as one view;
* ``iterative``: multi-view fitting -- body parameters optimised with Adam (a few hundred steps)
  to all views' root-relative surfaces and their 2D keypoints, with a small pose/shape prior;
* ``fusion``: the learned fusion (root from the calibrated pelvis rays).

Metrics: MPJPE (root-aligned, 24 joints), PA-MPJPE, PVE (all vertices, root-aligned), world
root error, global orientation error, and wall time per frame (batched over the benchmark).
The held-out set uses its own seed stream: rigs, motions and shapes are not those of training.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from fusion_model.canonical import hip_yaw, yaw_rotation
from fusion_model.frames import world_from_smpl
from fusion_model.fusion import FusionModel
from fusion_model.metrics import mpjpe, orientation_error_deg, pa_mpjpe, pve, root_error
from fusion_model.root import camera_centres, intersect_rays
from fusion_model.rotations import matrix_to_rot6d, rot6d_to_matrix
from fusion_model.synth.errors import DEFAULT_ERRORS, ErrorModel
from fusion_model.synth.generator import SynthBatch, SynthConfig, SynthGenerator
from fusion_model.synth.posing import SubsetBody

EVAL_SEED_OFFSET = 2_000_003
"""Held-out seeds live far from training's (``seed * 1000 + rank``) and validation's streams."""

METHODS = ("single_view", "naive", "iterative", "fusion")


@dataclass(frozen=True)
class Prediction:
    """One method's world-frame bodies for the benchmark frames."""

    joints: torch.Tensor          # [F, 24, 3]
    vertices: torch.Tensor        # [F, Vb, 3]
    global_orient: torch.Tensor   # [F, 3, 3]
    seconds: float


def benchmark_batch(model: FusionModel, views: int = 2, frames: int = 256, seed: int = 0,
                    errors: ErrorModel = DEFAULT_ERRORS) -> SynthBatch:
    """The seeded held-out batch: ``frames`` samples with exactly ``views`` cameras each (none missed)."""
    gen = SynthGenerator(model.body_arrays, model.indices.numpy(), SynthConfig(errors=replace(errors, miss_prob=0.0)),
                         seed=EVAL_SEED_OFFSET + seed)
    return gen.batch(frames, num_views=views)


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _from_fused(model: FusionModel, fused, seconds: float) -> Prediction:
    verts = model.body(fused.global_orient, fused.body_pose, fused.betas, fused.transl).vertices
    return Prediction(fused.joints, verts, fused.global_orient, seconds)


@torch.no_grad()
def run_fusion(model: FusionModel, batch: SynthBatch, refine: bool = False) -> tuple[Prediction, torch.Tensor]:
    """The learned fusion on all views; returns the prediction and the view weights ``[F, V]``."""
    fused, s = _timed(lambda: model.fuse_world(batch.points, batch.R, batch.t, batch.mask, refine=refine))
    return _from_fused(model, fused, s), fused.view_weights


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


def score(pred: Prediction, batch: SynthBatch, model: FusionModel) -> dict[str, float]:
    """Mean metrics of one method (millimetres, degrees, ms per frame)."""
    with torch.no_grad():
        true = model.body(batch.global_orient, batch.body_pose, batch.betas, batch.transl)
        j, tj = pred.joints.float(), true.joints.float()
        F = j.shape[0]
        return {
            "mpjpe_mm": 1000 * float(mpjpe(j, tj).mean()),
            "pa_mpjpe_mm": 1000 * float(pa_mpjpe(j, tj).mean()),
            "pve_mm": 1000 * float(pve(pred.vertices.float(), true.vertices.float(), j[:, 0], tj[:, 0]).mean()),
            "root_err_mm": 1000 * float(root_error(j[:, 0], tj[:, 0]).mean()),
            "orient_err_deg": float(orientation_error_deg(pred.global_orient.float(), batch.global_orient.float()).mean()),
            "ms_per_frame": 1000 * pred.seconds / F,
        }


def score_raw_views(batch: SynthBatch, model: FusionModel) -> dict[str, float]:
    """The monocular predictions themselves (their own joints and surfaces), mean over views.

    What a user has without any conversion or fusion: each view's predicted joints (SAM 3D
    Body's ``pred_keypoints_3d``), its surface (here the subsample, for PVE) and orientation.
    """
    with torch.no_grad():
        V = batch.points.shape[1]
        tj = batch.joints[:, None].expand(-1, V, -1, -1)
        vj = batch.view_joints
        tp = batch.gt_points[:, None].expand_as(batch.points)
        go = batch.global_orient[:, None].expand_as(batch.view_global_orient)
        return {
            "mpjpe_mm": 1000 * float(mpjpe(vj, tj).mean()),
            "pa_mpjpe_mm": 1000 * float(pa_mpjpe(vj, tj).mean()),
            "pve_mm": 1000 * float(pve(batch.points, tp, vj[..., 0, :], tj[..., 0, :]).mean()),
            "root_err_mm": 1000 * float(root_error(vj[..., 0, :], tj[..., 0, :]).mean()),
            "orient_err_deg": float(orientation_error_deg(batch.view_global_orient, go).mean()),
            "ms_per_frame": 0.0,
        }


def _per_frame_mpjpe(pred: Prediction, batch: SynthBatch, model: FusionModel) -> torch.Tensor:
    with torch.no_grad():
        tj = model.body.joints(batch.global_orient, batch.body_pose, batch.betas, batch.transl)
        return mpjpe(pred.joints.float(), tj.float())


def evaluate(model: FusionModel, views: int = 2, frames: int = 256, seed: int = 0, iterative_steps: int = 300,
             refine: bool = False, errors: ErrorModel = DEFAULT_ERRORS, threads: int | None = None) -> dict:
    """Run the benchmark; returns ``{"views", "frames", "seed", "methods": {name: metrics}}``.

    ``single_view`` adds ``best_view_mpjpe_mm`` (oracle best view per frame); ``fusion`` adds
    ``weight_error_corr`` (Pearson correlation, over frames, of each view's weight and its
    single-view MPJPE, views centred per frame: negative = more weight on the less wrong view) and
    ``better_view_weight_share`` (fraction of frames whose larger weight is on the lower-error view).
    """
    if threads:
        torch.set_num_threads(threads)
    model = model.eval()
    batch = benchmark_batch(model, views, frames, seed, errors)
    singles = run_single_views(model, batch)
    s_scores = [score(p, batch, model) for p in singles]
    per_view = torch.stack([_per_frame_mpjpe(p, batch, model) for p in singles], 1)       # [F, V]
    single = {k: float(np.mean([s[k] for s in s_scores])) for k in s_scores[0]}
    single["ms_per_frame"] = float(np.mean([s["ms_per_frame"] for s in s_scores]))
    single["best_view_mpjpe_mm"] = 1000 * float(per_view.min(1).values.mean())
    fusion_pred, weights = run_fusion(model, batch)
    fusion = score(fusion_pred, batch, model)
    if views > 1:
        w = weights - weights.mean(1, keepdim=True)
        e = per_view - per_view.mean(1, keepdim=True)
        fusion["weight_error_corr"] = float((w * e).sum() / (w.norm() * e.norm()).clamp_min(1e-12))
        fusion["better_view_weight_share"] = float((weights.argmax(1) == per_view.argmin(1)).float().mean())
    methods = {
        "single_view_raw": score_raw_views(batch, model),
        "single_view": single,
        "naive": score(run_naive(model, batch), batch, model),
        "iterative": score(run_iterative(model, batch, steps=iterative_steps), batch, model),
        "fusion": fusion,
    }
    if refine and model.prior is not None:
        methods["fusion_refined"] = score(run_fusion(model, batch, refine=True)[0], batch, model)
    return {"views": views, "frames": frames, "seed": seed, "methods": methods}


__all__ = ["evaluate", "benchmark_batch", "run_fusion", "run_single_views", "run_naive", "run_iterative", "score",
           "METHODS"]
