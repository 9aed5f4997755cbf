"""Closed-form fusion of the views' fitted bodies, each weighted by how it can be wrong.

A monocular estimate is wrong mostly in depth: a bone turns about the axis perpendicular to
itself and to the camera ray (its far end moves along the ray, hardly in the image), and the
whole body tilts toward or away from the camera more than it rolls about the ray. Another camera
sees those errors across its own ray. So the views' joint rotations are combined by their
information, not averaged: per joint (rotation relative to its parent, where such errors are
independent from joint to joint) the linearised weighted least squares

    eps = (sum_v I_v)^-1 sum_v I_v log(R_v R_ref^T),   I_v = Cov_v^-1,
    Cov_v = s_v^2 (sigma_iso^2 I + sigma_depth^2 a_v a_v^T) + C_fit      (parent frame)

with ``a_v`` the view's depth-ambiguous axis, ``s_v`` its difficulty (distal, self-occluded
joints and back views are worse) and ``C_fit`` the closed-form fit's own error on the error
model's surface noise (the same for every view; from the fit's pseudo-inverse,
:attr:`~fusion_model.surface_fit.SurfaceFit.rotation_cov`: 5-9 deg for the feet, neck, collars,
head and wrists, which few points determine, so there the views weigh nearly alike), and for
the global orientation ``Cov_v = b_v^2 R_v^T diag(sigma_x^2, sigma_y^2, sigma_z^2) R_v`` in the
camera's axes. The covariance is the package's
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
import torch

from fusion_model.linalg import constant_on, inv_3x3, solve_3x3
from fusion_model.rotations import nearest_rotation, rotation_exp, rotation_log
from fusion_model.skeleton import NUM_BODY_JOINTS, PARENTS
from fusion_model.surface_fit import local_from_part_rotations, part_rotations_from_local
from fusion_model.synth.errors import (_LEG_MASK, DEFAULT_ERRORS, ErrorModel, depth_ambiguous_axes, mirror_pose,
                                       view_difficulty)

_LEG_BODY = torch.nonzero(_LEG_MASK)[:, 0]      # the leg joints' places in a 21-joint body pose
_PARENT_PART = torch.as_tensor(PARENTS[1:1 + NUM_BODY_JOINTS])

JointsFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
"""``(global_orient [B, 3, 3], body_pose [B, 21, 3, 3], betas [B, S]) -> joints [B, 24, 3]``
(no translation): the body model's joints, e.g. ``BodyModel.joints``."""


def _masked_mean_rotation(R: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Chordal mean over dim 1 of ``[B, V, *, 3, 3]`` rotations of the available views."""
    m = mask.view(*mask.shape, *([1] * (R.dim() - 2)))
    return nearest_rotation(R.masked_fill(~m, 0.0).sum(1))


def _info_weighted_step(R_views: torch.Tensor, R_ref: torch.Tensor, info: torch.Tensor,
                        mask: torch.Tensor) -> torch.Tensor:
    """One weighted least-squares step on the left residuals ``log(R_v R_ref^T)``: the updated
    reference. ``R_views [B, V, P, 3, 3]``, ``R_ref [B, P, 3, 3]``, ``info [B, V, P, 3, 3]`` (zero
    for masked views), ``mask [B, V]``."""
    eps = rotation_log(R_views @ R_ref[:, None].transpose(-1, -2))
    eps = eps.masked_fill(~mask[:, :, None, None], 0.0)                         # masked views: anything
    step = solve_3x3(info.sum(1), (info @ eps[..., None]).sum(1)[..., 0])
    return rotation_exp(step) @ R_ref


def resolve_swaps(part_rotations: torch.Tensor, mask: torch.Tensor, ratio: float = 0.5) -> torch.Tensor:
    """Undo the one view per frame whose legs are confused left/right against two or more others.

    A left/right leg confusion (the classic monocular swap, ``synth.errors.mirror_pose``) is no
    small error a weighting can average away: the views' legs then disagree by the mirror of the
    pose, and weighting hips and knees separately can pick one view's thigh and the other's shin.
    The view whose mirrored legs agree with the other available views (sum of squared chordal
    distances of the eight leg rotations relative to their parents) at least ``1 / ratio`` times
    better than its legs as predicted is mirrored back, the most improved one if several qualify.
    It takes three available views: of two that disagree that way, each mirrored agrees with the
    other, and nothing in the views says which one is confused (mirroring either was measured
    worse than leaving the pair to the weighting, ``docs/fusion_model.md``). Views that agree, and
    so clean input and a single view, are left exactly as they are.

    Args:
        part_rotations: ``[B, V, 22, 3, 3]`` each view's part rotations (world).
        mask: ``[B, V]`` bool, available views.
        ratio: how much better the mirrored legs must agree.

    Returns:
        ``[B, V, 22, 3, 3]`` with the chosen view's legs mirrored.
    """
    local = local_from_part_rotations(part_rotations)
    body = local[:, :, 1:]
    mirrored = mirror_pose(body)
    legs = constant_on(_LEG_BODY, body.device)
    views = torch.arange(mask.shape[1], device=mask.device)
    pair = mask[:, :, None] & mask[:, None, :] & (views[:, None] != views[None, :])

    def disagreement(a: torch.Tensor) -> torch.Tensor:
        # Over the leg joints and the other views: ||R_v - R_u||_F^2 = 6 - 2 tr(R_v^T R_u).
        tr = torch.einsum("bvjik,bujik->bvu", a.index_select(2, legs), body.index_select(2, legs))
        return ((6.0 * len(legs) - 2.0 * tr) * pair).sum(-1)                        # [B, V]

    as_is, flipped = disagreement(body), disagreement(mirrored)
    candidate = (flipped < ratio * as_is) & mask & (mask.sum(1, keepdim=True) >= 3)
    gain = torch.where(candidate, as_is - flipped, torch.full_like(as_is, -1.0))
    flip = (torch.nn.functional.one_hot(gain.argmax(1), mask.shape[1]).bool() & candidate)[..., None, None, None]
    return torch.where(flip, part_rotations_from_local(local[:, :, 0], mirrored), part_rotations)


def fuse_fits(fits, mask: torch.Tensor, joints: JointsFn, errors: ErrorModel = DEFAULT_ERRORS,
              rounds: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """Fuse the views' fits (a :class:`fusion_model.fit_network.ViewFits`) as the module doc says.

    Args:
        fits: per view ``part_rotations [B, V, 22, 3, 3]`` and ``betas [B, V, S]`` (world axes),
            ``offsets [B, V, 3]`` (camera centre -> body, metres), ``cam_R [B, V, 3, 3]`` and
            optionally the fit's ``rotation_cov [22, 3, 3]`` (without it, the fits are taken as
            exact).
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
    m = mask[..., None].to(fits.betas.dtype)
    betas = (fits.betas.masked_fill(~mask[..., None], 0.0)).sum(1) / m.sum(1)
    single = mask.sum(1) == 1
    fused = _masked_mean_rotation(local, mask)                                 # all 22 in one call
    dt, dev = fused.dtype, fused.device
    eye = torch.eye(3, dtype=dt, device=dev)
    iso = (np.deg2rad(errors.pose_deg) / np.sqrt(3)) ** 2
    depth = np.deg2rad(errors.depth_pose_deg) ** 2
    rot_var = torch.tensor(np.deg2rad(errors.rot_deg), dtype=dt, device=dev) ** 2
    # Cameras relative to the body (the error model needs only differences).
    cam_rel = -fits.offsets
    fit_cov = fits.rotation_cov
    if fit_cov is not None and errors.surface_m > 0:
        # A parent's right perturbation is its joint's left one, in the parent's frame.
        fit_cov = fit_cov.to(dt) * errors.surface_m ** 2
        fit_parent, fit_child = fit_cov.index_select(0, constant_on(_PARENT_PART, dev)), fit_cov[1:]
    else:
        fit_cov = None
    available = mask[:, :, None, None, None]
    for _ in range(rounds):
        go, bp = fused[:, 0], fused[:, 1:]
        J = joints(go, bp, betas)
        J = J - J[:, :1]
        boost, scale, _ = view_difficulty(errors, go, J, cam_rel)
        axes = depth_ambiguous_axes(go, bp, J, cam_rel)                        # [B, V, 21, 3] parent frames
        aa = axes[..., :, None] * axes[..., None, :]
        if fit_cov is None:
            # Sherman-Morrison for ``iso I + depth a a^T`` (|a| = 1, or 0 for the leaves).
            info = (eye - depth / (iso + depth) * aa) / (iso * scale[..., None, None].pow(2))
        else:
            # Plus the fit's own error, the same for every view (so where it dominates, the views
            # weigh alike): parent's and joint's, the joint's carried into the parent's frame.
            local_j = bp[:, None]                                                       # [B, 1, 21, 3, 3]
            fit_j = fit_parent + local_j @ fit_child @ local_j.transpose(-1, -2)
            info = inv_3x3(scale[..., None, None].pow(2) * (iso * eye + depth * aa) + fit_j)
        # The orientation's inverse in closed form, ``R^T diag(1 / var) R``; all 22 parts (their
        # errors independent) in one step.
        info_g = (fits.cam_R.transpose(-1, -2) / (rot_var * boost[..., None].pow(2))[..., None, :]) @ fits.cam_R
        info = torch.cat([info_g[:, :, None], info], dim=2) * available
        fused = _info_weighted_step(local, fused, info, mask)
    # One view: its own fit exactly (the steps above leave it within float rounding).
    first = mask.int().argmax(1)
    rows = torch.arange(mask.shape[0], device=dev)
    fused = torch.where(single[:, None, None, None], local[rows, first], fused)
    return part_rotations_from_local(fused[:, 0], fused[:, 1:]), betas


__all__ = ["fuse_fits", "resolve_swaps", "JointsFn"]
