"""The person's standing height in the rig's units from posture-invariant bone lengths.

``--height`` sets the rig's scale from the person's true standing height, so the calibration must
measure that height, in its own units, to well under 1 %: camera centres 3-4.5 m away land within
3 cm only for a height within about 0.7 %. The head top's height above the floor does not give it:
it varies with the posture (a walking person is about 1.4 % shorter than standing) and picks up
the per-frame noise of the triangulated head and feet (a high percentile over frames measured 3 %
high on the synthetic captures of ``benchmarks/person_calib.py``).

Bone lengths do not change with the posture. The chain from the ankles to the head (ankle-knee-
hip-pelvis-spine-neck-head, both legs averaged) is measured on the triangulated keypoints (per
bone a median over frames, :func:`median_chain_length`) and converted into a standing height by the ratio the monocular
predictions themselves give: each prediction's own standing height (from its body shape) over its
own chain length, both in its metric units, so the ratio does not depend on the monocular scale
or depth, only on the body's proportions; its median over every prediction of every camera averages
the shape noise.

This module knows no body model: keypoints are plain arrays, the chain is index pairs whose
defaults are SMPL's 24-joint order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# SMPL joints: 0 pelvis, 1/2 hips, 3/6/9 spine1-3, 4/5 knees, 7/8 ankles, 12 neck, 15 head.
SMPL_LEGS = (((7, 4), (4, 1), (1, 0)), ((8, 5), (5, 2), (2, 0)))
"""Per leg, its bones ``(joint, joint)`` from the ankle up to the pelvis."""
SMPL_SPINE = ((0, 3), (3, 6), (6, 9), (9, 12), (12, 15))
"""The trunk's bones from the pelvis to the head joint."""
CHAIN_KEYPOINTS = tuple(sorted({j for bones in (*SMPL_LEGS, SMPL_SPINE) for bone in bones for j in bone}))
"""The keypoints the default chain reads."""


def chain_length(points: np.ndarray, valid: np.ndarray, legs: Sequence[Sequence[tuple[int, int]]] = SMPL_LEGS,
                 spine: Sequence[tuple[int, int]] = SMPL_SPINE) -> np.ndarray:
    """Ankle-to-head chain length per body: the legs' mean plus the trunk's, bone by bone.

    Args:
        points: ``(*, K, 3)`` keypoints, any unit. valid: ``(*, K)`` bool.

    Returns:
        ``(*,)`` the chain length in ``points``' unit, NaN where a bone's end is missing.
    """
    def bone(a: int, b: int) -> np.ndarray:
        d = np.linalg.norm(points[..., a, :] - points[..., b, :], axis=-1)
        return np.where(valid[..., a] & valid[..., b], d, np.nan)

    leg = np.mean([sum(bone(a, b) for a, b in chain) for chain in legs], axis=0)
    return leg + sum(bone(a, b) for a, b in spine)


def median_chain_length(points: np.ndarray, valid: np.ndarray, views: np.ndarray,
                        legs: Sequence[Sequence[tuple[int, int]]] = SMPL_LEGS,
                        spine: Sequence[tuple[int, int]] = SMPL_SPINE) -> float:
    """Chain length of one person seen in many frames: per bone a median over frames, summed.

    Per frame a bone's length is the triangulated bone ``x`` projected on the mean ``m`` of the
    views' unit bone directions, ``<x, m> / |m|^2``, not ``|x|``. The triangulation combines views
    whose bones point a few degrees apart, so the combined bone is shorter than each view's by
    their spread (a chord: ``|m| < 1``, about 1 % at 4 cameras on the synthetic captures), while its
    noise lengthens ``|x|`` on average (by about variance / length); the projection divided by
    ``|m|^2`` undoes the first and is linear in the noise, so it adds nothing on average. Per bone
    rather than per frame: a frame need not have every keypoint, and a median per bone rejects the
    frames where that bone went wrong (a left/right swap, a bad view).

    Args:
        points: ``(F, K, 3)`` triangulated keypoints over frames. valid: ``(F, K)`` bool.
        views: ``(F, C, K, 3)`` each view's monocular keypoints of that frame, rotated into
            ``points``' orientation (their translation and scale do not matter), NaN where a view
            has none.

    Returns:
        The chain length (``points``' unit); NaN when a bone is never seen.
    """
    def bone(a: int, b: int) -> float:
        d = views[:, :, b] - views[:, :, a]
        with np.errstate(invalid="ignore", divide="ignore"):
            u = d / np.linalg.norm(d, axis=-1, keepdims=True)
        seen = np.isfinite(u).all(-1)
        m = np.where(seen[..., None], u, 0).sum(1) / np.maximum(seen.sum(1), 1)[:, None]
        ok = valid[:, a] & valid[:, b] & seen.any(1)
        if not ok.any():
            return float("nan")
        x, m = points[ok, b] - points[ok, a], m[ok]
        return float(np.median(np.sum(x * m, -1) / np.sum(m * m, -1)))

    return float(np.mean([sum(bone(a, b) for a, b in chain) for chain in legs]) + sum(bone(a, b) for a, b in spine))


def standing_height_from_bones(points: np.ndarray, valid: np.ndarray, views: np.ndarray, ratios: np.ndarray) -> float:
    """The standing height of the person behind ``points``, in ``points``' unit (module doc).

    Args:
        points: ``(F, K, 3)`` triangulated keypoints of one person over frames (any unit).
        valid: ``(F, K)`` bool.
        views: ``(F, C, K, 3)`` the views' monocular keypoints (see :func:`median_chain_length`).
        ratios: ``(M,)`` per monocular prediction of that person, its standing height over its
            :func:`chain_length` (unitless; NaN entries ignored).

    Returns:
        The height; NaN when no ratio or no chain is known.
    """
    r = np.asarray(ratios, np.float64)
    r = r[np.isfinite(r)]
    if not r.size:
        return float("nan")
    return float(np.median(r)) * median_chain_length(points, valid, views)
