"""World root position from calibrated views: least-squares intersection of pelvis rays.

A monocular body prediction places the pelvis along the right image ray but at an uncertain
depth. With calibrated cameras the rays from each camera centre through its view's pelvis meet
near the true pelvis; the point closest (in summed squared distance) to all rays has a closed
form. With one view the ray has no partner, and that view's own pelvis (its depth) is kept.
"""

from __future__ import annotations

import torch

from fusion_model._checks import check_shape
from fusion_model.body.lbs import _constants
from fusion_model.linalg import inv_3x3, solve_3x3


def camera_centres(cam_R: torch.Tensor, cam_t: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` ``R_cam_from_world`` and ``(*, 3)`` ``t`` -> ``(*, 3)`` centres ``-R^T t``, world."""
    return -(cam_t.unsqueeze(-2) @ cam_R).squeeze(-2)


def intersect_rays(
    origins: torch.Tensor,
    points: torch.Tensor,
    mask: torch.Tensor,
    weights: torch.Tensor | None = None,
    depth_prior: float = 0.0,
) -> torch.Tensor:
    """Point nearest to the rays ``origins[v] -> points[v]``, ``[B, 3]`` world metres.

    Solves, with unit directions ``d_v`` and ``P_v = I - d_v d_v^T``,

        sum_v w_v (P_v + l_v d_v d_v^T) X = sum_v w_v (P_v o_v + l_v d_v d_v^T p_v)

    i.e. least squares on the distances to the rays, plus (``depth_prior > 0``) a weak pull of
    each view's depth toward its own point: ``l_v = depth_prior / |p_v - o_v|^2``, the ratio
    of the squared lateral to depth uncertainty (e.g. 1.5 cm across the ray and 6 % of the
    distance along it: ``depth_prior = (0.015 / 0.06)^2``). The prior only matters where the
    rays are nearly parallel. With one view both terms agree on ``p_v``, which is returned
    exactly; rows whose rays are degenerate (parallel, no prior) return the views' mean point.

    Args:
        origins: ``[B, V, 3]`` camera centres, world frame.
        points: ``[B, V, 3]`` each view's pelvis, world frame (it fixes the ray direction).
        mask: ``[B, V]`` bool, available views.
        weights: optional ``[B, V]`` non-negative weights (default 1).
    """
    check_shape(origins, ["B", "V", 3], "origins")
    check_shape(points, list(origins.shape), "points")
    check_shape(mask, list(origins.shape[:2]), "mask")
    # Written in few ops (it runs once per live frame): with P_v + l_v d d^T = I - (1 - l_v) d d^T,
    #   A = (sum_v w_v) I - sum_v w_v (1 - l_v) d_v d_v^T,   b = sum_v w_v (o_v + d_v (l_v d_v.p_v - d_v.o_v)).
    w = mask.to(points.dtype) if weights is None else weights.to(points.dtype) * mask
    # Masked views may hold anything (NaN included): zero them; a zero ray has a zero direction.
    gone = ~mask[..., None]
    origins = origins.masked_fill(gone, 0.0)
    points = points.masked_fill(gone, 0.0)
    ray = points - origins
    n2 = ray.pow(2).sum(-1, keepdim=True).clamp_min(1e-12)              # [B, V, 1]
    d = ray * n2.rsqrt()
    lam = depth_prior / n2
    wv = w[..., None]
    w_sum = w.sum(1)
    eye = _constants(points.dtype, points.device)[0]
    A = torch.baddbmm(w_sum[:, None, None] * eye, (d * (wv * (lam - 1))).transpose(1, 2), d)
    b = (wv * torch.addcmul(origins, d, lam * (d * points).sum(-1, keepdim=True) - (d * origins).sum(-1, keepdim=True))).sum(1)
    fallback = (wv * points).sum(1) / w_sum.clamp_min(1e-12)[:, None]
    # Two rays 1 degree apart give a smallest eigenvalue of about 1e-4 * w: well posed.
    ok = mask.sum(1) >= 2
    if depth_prior <= 0:
        # Without the prior, (near-)parallel rays leave A singular: fall back to the mean point.
        # (With it, A is positive definite whenever a view is available.)
        ok = ok & (torch.linalg.eigvalsh(A)[:, 0] > 1e-6 * w_sum)
    A_safe = torch.where(ok[:, None, None], A, eye)
    X = solve_3x3(A_safe, b)
    return torch.where(ok[:, None], X, fallback)


def ray_fusion_maps(dirs: torch.Tensor, mask: torch.Tensor, shrink: float | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-view ``3 x 3`` maps that fuse the views' points trusting each less along its own ray.

    With ``W_v = I - shrink d_v d_v^T`` (0 for a missing view) and ``A = sum_v W_v``, the point
    nearest to all the views' points in that metric is ``A^-1 sum_v W_v x_v``, i.e.
    ``sum_v x_v M_v`` for row-vector points with ``M_v = W_v A^-1`` (both symmetric): one map per
    view, the same for all its points. ``shrink = 1 - k`` trusts a view ``1 / k`` times less along its ray than across it.

    Args:
        dirs: ``[B, V, 3]`` unit viewing directions (any frame shared by the points).
        mask: ``[B, V]`` bool, available views.
        shrink: scalar (float or 0-d tensor, e.g. learned) in ``[0, 1]``; at 1 (``k = 0``) a
            view is not trusted along its ray at all, which needs two non-parallel rays.

    Returns:
        ``M [B, V, 3, 3]`` and ``ok [B]`` bool: two or more views (elsewhere ``M`` is ``W_v``, not a fusion).
    """
    eye = _constants(dirs.dtype, dirs.device)[0]
    W = mask[..., None, None].to(dirs.dtype) * (eye - shrink * dirs[..., :, None] * dirs[..., None, :])
    ok = mask.sum(1) >= 2
    return torch.matmul(W, inv_3x3(torch.where(ok[:, None, None], W.sum(1), eye))[:, None]), ok
