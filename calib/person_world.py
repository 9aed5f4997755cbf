"""The world's up direction from people's triangulated keypoints (``calib.person``'s world frame).

Up is the normal of the floor the feet touch over time: per frame the lower sole keypoint stands
on it, and a plane through those over time (refit on both feet where both are near it) gives the
floor. For a walk along a line the plane keeps only its tilt along the walk; across it, up tilts so
the mean pelvis stands over the mean of the feet (see :func:`world_up`). With no spread of the
feet at all, the torso's mean axis (posture-dependent: a few degrees).

Input: one row of triangulated keypoints per person and frame, in any Euclidean frame (the
reference camera's, metres); output: a unit up vector in that frame and where it came from.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calib.camera import CalibrationError
from calib.extrinsics import rotation_angle_deg


def _rot_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else -np.eye(3) + 2 * np.outer(_perp(a), _perp(a))
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def _perp(a: np.ndarray) -> np.ndarray:
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    p = np.cross(a, e)
    return p / np.linalg.norm(p)


def _across_from_pelvis(P3: np.ndarray, ok3: np.ndarray, n: np.ndarray, along: np.ndarray, pelvis: int,
                        feet: Sequence[int]) -> np.ndarray:
    """``n`` re-tilted about the walking direction ``along`` so the mean pelvis stands over the mean
    of the feet (every foot keypoint of every frame with the pelvis and all of them triangulated)."""
    feet = list(feet)
    rows = ok3[:, pelvis] & ok3[:, feet].all(1)
    if not rows.any():
        return n
    v = P3[rows, pelvis].mean(0) - P3[rows][:, feet].mean((0, 1))
    v = v - (v @ along) * along  # keep the floor's tilt along the walk: up stays perpendicular to it
    return v / np.linalg.norm(v) if v @ n > 0 else n


def world_up(P3: np.ndarray, ok3: np.ndarray, *, floor_keypoints: Sequence[int], foot_keypoints: Sequence[int],
             pelvis_keypoint: int,
             neck_keypoint: int, min_floor_spread_m: float = 0.1, use_both_feet: bool = True,
             across_walk: str = "auto", min_walk_width_m: float = 0.1) -> tuple[np.ndarray, str]:
    """Up from the floor the feet touch over time, or from the torso.

    Args:
        P3: ``(N, K, 3)`` triangulated keypoints, one row per person and frame, metres, any frame.
        ok3: ``(N, K)`` bool, the keypoints triangulated.
        (the rest: see ``calib.person.calibrate_from_people``)

    Returns:
        ``(up (3,), source)``: unit vector in ``P3``'s frame; source ``"floor plane"``, ``"floor
        along the walk, torso across it"`` or ``"body axis"``.
    """
    n_rows = len(P3)
    torso = [P3[pi, neck_keypoint] - P3[pi, pelvis_keypoint] for pi in range(n_rows)
             if ok3[pi, neck_keypoint] and ok3[pi, pelvis_keypoint]]
    if not torso:
        raise CalibrationError("no frame with both pelvis and neck keypoints triangulated: cannot find up")
    body_up = np.median(np.array(torso), axis=0)
    body_up /= np.linalg.norm(body_up)
    up, up_source = body_up, "body axis"
    # The floor: per person-frame the lower of the sole keypoints (the foot on the floor), over time.
    soles = list(floor_keypoints)
    low = np.array([P3[pi, min((k for k in soles if ok3[pi, k]), key=lambda k: P3[pi, k] @ body_up)]
                    for pi in range(n_rows) if any(ok3[pi, k] for k in soles)]).reshape(-1, 3)
    allsole = np.array([P3[pi, k] for pi in range(n_rows) for k in soles if ok3[pi, k]]).reshape(-1, 3)
    if len(low) >= 10:
        c = low.mean(0)
        _, S, Vt = np.linalg.svd(low - c, full_matrices=False)
        n = Vt[2] * np.sign(Vt[2] @ body_up)
        if S[0] / np.sqrt(len(low)) >= min_floor_spread_m and rotation_angle_deg(_rot_between(n, body_up)) < 20:
            # Least squares plane, refit on the sole keypoints near it: both feet when both stand on
            # the floor (the stance width is what pins the roll about the walking direction), none in
            # a hop.
            pts_f = low
            for _ in range(4):
                dist = (pts_f - c) @ n
                near = np.abs(dist) <= max(2.5 * np.median(np.abs(dist)), 0.005)
                c = pts_f[near].mean(0)
                _, _, Vt = np.linalg.svd(pts_f[near] - c, full_matrices=False)
                n = Vt[2] * np.sign(Vt[2] @ body_up)
                if use_both_feet:
                    ref = np.abs((low - c) @ n)
                    tol = max(2.5 * float(np.median(ref)), 0.01)
                    pts_f = allsole[np.abs((allsole - c) @ n) <= tol]
            up, up_source = n, "floor plane"
            # A walk along a line pins the floor's tilt along it only: across it the feet's lateral
            # spread (the stance width, 10-20 cm) is all there is, and the foot keypoints' height
            # errors (5-7 cm per frame) tilt the plane by degrees about the walking direction. Across
            # the walk a walking person keeps the centre of mass over the feet on average (a gait
            # sways between the left and the right foot's track, a symmetric one equally far), so
            # the mean pelvis stands over the mean of the feet: on the true joints of the
            # benchmark's walks that direction is 0.2 and 0.1 deg from vertical across the walk,
            # where the torso's mean axis (it leans with the posture) is 0.7 and 5.0 deg off.
            # Averaged over every frame and foot keypoint, the per-frame noise is a few mm at a
            # pelvis 0.9 m up (a few tenths of a degree). Not along the walk: there the body leans
            # forward (2 deg on the same joints), and the floor's tilt is the measure; nor the
            # pelvis path's slope there: triangulated from two cameras its height drifts with the
            # distance (3.3 deg on the seed-5 capture, the floor 0.6).
            pel = P3[ok3[:, pelvis_keypoint], pelvis_keypoint]
            flat = pel - np.outer(pel @ n, n)
            _, Sp, Vp = np.linalg.svd(flat - flat.mean(0), full_matrices=False)
            width = Sp[1] / np.sqrt(max(len(pel), 1))
            if across_walk == "pelvis" or (across_walk == "auto" and width < min_walk_width_m):
                along = Vp[0] - (Vp[0] @ n) * n  # the walk's direction in the floor plane
                up = _across_from_pelvis(P3, ok3, n, along / np.linalg.norm(along), pelvis_keypoint, foot_keypoints)
                up_source = "floor along the walk, pelvis over the feet across it"
    return up, up_source
