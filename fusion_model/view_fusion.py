"""Closed-form fusion of the views' fitted bodies, each weighted by how it can be wrong.

A monocular estimate is wrong mostly in depth: a bone turns about the axis perpendicular to
itself and to the camera ray (its far end moves along the ray, hardly in the image), and the
whole body tilts toward or away from the camera more than it rolls about the ray. Another camera
sees those errors across its own ray. So the views' joint rotations are combined by their
information, not averaged: per joint (rotation relative to its parent, where such errors are
independent from joint to joint) the linearised weighted least squares

    eps = (sum_v I_v)^-1 sum_v I_v log(R_v R_ref^T),   I_v = Cov_v^-1,
    Cov_v = s_v^2 (sigma_iso^2 I + sigma_depth^2 a_v a_v^T)      (parent frame)

with ``a_v`` the view's depth-ambiguous axis and ``s_v`` its difficulty (distal, self-occluded
joints and back views are worse), and for the global orientation ``Cov_v = b_v^2 R_v^T diag(
sigma_x^2, sigma_y^2, sigma_z^2) R_v`` in the camera's axes. The covariance is the package's
monocular error model (:mod:`fusion_model.synth.errors`, tuned to SAM 3D Body's published error
levels) evaluated on the current estimate, through the same functions that model uses
(:func:`~fusion_model.synth.errors.depth_ambiguous_axes`,
:func:`~fusion_model.synth.errors.view_difficulty`); two rounds relinearise about the result.

Measured against the oracle (the same weights from the *true* body and noise scales): on
2-view procedural and real motion without swaps, the oracle reaches 0.70-0.77x the plain mean
of the views' joints, and most of what remains is the fused global orientation (about 4 deg):
see ``docs/fusion_model.md``. The fusion network (:mod:`fusion_model.fit_network`) corrects
this estimate; with one view it returns that view's own fit.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import roma
import torch

from fusion_model.linalg import solve_3x3
from fusion_model.rotations import nearest_rotation
from fusion_model.surface_fit import local_from_part_rotations, part_rotations_from_local
from fusion_model.synth.errors import DEFAULT_ERRORS, ErrorModel, depth_ambiguous_axes, view_difficulty

JointsFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
"""``(global_orient [B, 3, 3], body_pose [B, 21, 3, 3], betas [B, S]) -> joints [B, 24, 3]``
(no translation): the body model's joints, e.g. ``BodyModel.joints``."""


def _masked_mean_rotation(R: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Chordal mean over dim 1 of ``[B, V, *, 3, 3]`` rotations of the available views."""
    m = mask.view(*mask.shape, *([1] * (R.dim() - 2)))
    return nearest_rotation(R.masked_fill(~m, 0.0).sum(1))


def _info_weighted_step(R_views: torch.Tensor, R_ref: torch.Tensor, info: torch.Tensor) -> torch.Tensor:
    """One weighted least-squares step on the left residuals ``log(R_v R_ref^T)``: the updated
    reference. ``R_views [B, V, *, 3, 3]``, ``R_ref [B, *, 3, 3]``, ``info [B, V, *, 3, 3]`` (zero
    for masked views)."""
    eps = roma.rotmat_to_rotvec(R_views @ R_ref[:, None].transpose(-1, -2))
    eps = torch.nan_to_num(eps) * (info.abs().sum((-1, -2)) > 0)[..., None]     # masked views: anything
    num = (info @ eps[..., None]).sum(1)[..., 0]
    step = solve_3x3(info.sum(1), num)
    return roma.rotvec_to_rotmat(step) @ R_ref


def fuse_fits(fits, mask: torch.Tensor, joints: JointsFn, errors: ErrorModel = DEFAULT_ERRORS,
              rounds: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """Fuse the views' fits (a :class:`fusion_model.fit_network.ViewFits`) as the module doc says.

    Args:
        fits: per view ``part_rotations [B, V, 22, 3, 3]`` and ``betas [B, V, S]`` (world axes),
            ``offsets [B, V, 3]`` (camera centre -> body, metres), ``cam_R [B, V, 3, 3]``.
        mask: ``[B, V]`` bool, available views (at least one per row; others may hold anything).
        joints: the body model's joints (:data:`JointsFn`).
        errors: the error model whose covariance weights the views.
        rounds: relinearisations (0: the plain chordal mean of the views' rotations).

    Returns:
        ``(part rotations [B, 22, 3, 3] world, betas [B, S])``; with one available view, that
        view's own rotations and shape.
    """
    mask = mask.bool()
    local = local_from_part_rotations(fits.part_rotations)                   # [B, V, 22, 3, 3]
    go_v, bp_v = local[:, :, 0], local[:, :, 1:]
    m = mask[..., None].to(fits.betas.dtype)
    betas = (fits.betas.masked_fill(~mask[..., None], 0.0)).sum(1) / m.sum(1)
    single = mask.sum(1) == 1
    go, bp = _masked_mean_rotation(go_v, mask), _masked_mean_rotation(bp_v, mask)
    dt, dev = go.dtype, go.device
    eye = torch.eye(3, dtype=dt, device=dev)
    iso = (np.deg2rad(errors.pose_deg) / np.sqrt(3)) ** 2
    depth = np.deg2rad(errors.depth_pose_deg) ** 2
    rot_var = torch.tensor(np.deg2rad(errors.rot_deg), dtype=dt, device=dev) ** 2
    # Cameras relative to the body (the error model needs only differences).
    cam_rel = -fits.offsets
    for _ in range(rounds):
        J = joints(go, bp, betas)
        J = J - J[:, :1]
        boost, scale, _ = view_difficulty(errors, go, J, cam_rel)
        axes = depth_ambiguous_axes(go, bp, J, cam_rel)                        # [B, V, 21, 3] parent frames
        # The inverses in closed form: Sherman-Morrison for ``iso I + depth a a^T`` (|a| = 1, or
        # 0 for the leaves), and ``R^T diag(1 / var) R`` for the orientation.
        aa = axes[..., :, None] * axes[..., None, :]
        info = (eye - depth / (iso + depth) * aa) / (iso * scale[..., None, None].pow(2))
        bp = _info_weighted_step(bp_v, bp, info * mask[:, :, None, None, None])
        info_g = (fits.cam_R.transpose(-1, -2) / (rot_var * boost[..., None].pow(2))[..., None, :]) @ fits.cam_R
        go = _info_weighted_step(go_v, go, info_g * mask[:, :, None, None])
    # One view: its own fit exactly (the steps above leave it within float rounding).
    first = mask.int().argmax(1)
    rows = torch.arange(mask.shape[0], device=dev)
    go = torch.where(single[:, None, None], go_v[rows, first], go)
    bp = torch.where(single[:, None, None, None], bp_v[rows, first], bp)
    return part_rotations_from_local(go, bp), betas


__all__ = ["fuse_fits", "JointsFn"]
