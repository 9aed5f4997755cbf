"""The world's up direction from people's triangulated keypoints (``calib.person``'s world frame).

Up is the normal of the floor the feet touch over time: per frame the lower sole (its contact
point, the lowest surface point of the foot when the monocular surfaces are given, else its
keypoint; judged over the neighbouring frames and along the floor, :func:`_lower_sole`) stands on
it, and a plane through those over time (refit on both feet where both are near it) gives the
floor. For a walk along a line the
plane, through the lower sole only, keeps only its tilt along the walk; across it, up tilts so the
mean pelvis stands over the mean of the feet (see :func:`world_up`). With no spread of the feet at
all, the torso's mean axis (posture-dependent: a few degrees).

Input: one row of triangulated keypoints per person and frame, in any Euclidean frame (the
reference camera's, metres), and optionally each sole's offset to its contact point; output: a
unit up vector in that frame and where it came from.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from calib.camera import CalibrationError


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between unit vectors ``a`` and ``b``, degrees."""
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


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


def _lower_sole(soles: np.ndarray, body_up: np.ndarray, frames: np.ndarray | None, window: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Per row, which sole is the foot on the floor: ``(rows, soles)`` index arrays into ``soles``.

    ``soles``: ``(N, S, 3)`` per row the candidate contact points (NaN where unknown). The lower
    one, judged by each sole's median height over the frames within ``window`` of the row's (one
    person per frame, ``frames`` given), else by the row's own heights. Why not the row's own: the
    lower of two noisy heights is biased down by the noise, which varies along a walk with the
    distance to the cameras (the triangulated soles scatter 5 cm per frame on two cameras); decided
    on the neighbouring frames, the choice hardly depends on the frame's own noise (gravity 0.5 ->
    0.3, 0.6 -> 0.3 and 0.6 -> 0.2 deg on three of the benchmark's walks; docs/calibration.md).
    """
    h = soles @ body_up  # (N, S), NaN where unknown
    judge = h
    if frames is not None and window > 0 and np.unique(frames).size == len(frames):
        order = np.argsort(frames)
        f, hs = np.asarray(frames)[order], h[order]
        lo, hi = np.searchsorted(f, f - window), np.searchsorted(f, f + window, side="right")
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN window: judged on the row's own
            med = np.stack([np.nanmedian(hs[a:b], axis=0) for a, b in zip(lo, hi)])
        judge = np.empty_like(h)
        judge[order] = med
        judge = np.where(np.isfinite(judge) & np.isfinite(h), judge, h)
    rows = np.flatnonzero(np.isfinite(h).any(1))
    pick = np.argmin(np.where(np.isfinite(judge[rows]), judge[rows], np.inf), axis=1)
    return rows, pick


def _floor_plane(low: np.ndarray, allsole: np.ndarray | None, body_up: np.ndarray) -> np.ndarray:
    """Normal (toward ``body_up``) of the least-squares plane through ``low`` (the lower sole
    keypoint per frame), refit four times on the points near it. With ``allsole`` (every sole
    keypoint) the refits take every sole point near the plane: both feet when both stand on the
    floor (the stance width pins the roll about a walking direction), none in a hop."""
    c = low.mean(0)
    _, _, Vt = np.linalg.svd(low - c, full_matrices=False)
    n = Vt[2] * np.sign(Vt[2] @ body_up)
    pts = low
    for _ in range(4):
        dist = (pts - c) @ n
        near = np.abs(dist) <= max(2.5 * np.median(np.abs(dist)), 0.005)
        c = pts[near].mean(0)
        _, _, Vt = np.linalg.svd(pts[near] - c, full_matrices=False)
        n = Vt[2] * np.sign(Vt[2] @ body_up)
        if allsole is not None:
            tol = max(2.5 * float(np.median(np.abs((low - c) @ n))), 0.01)
            pts = allsole[np.abs((allsole - c) @ n) <= tol]
    return n


def world_up(P3: np.ndarray, ok3: np.ndarray, *, floor_keypoints: Sequence[int], foot_keypoints: Sequence[int],
             pelvis_keypoint: int,
             neck_keypoint: int, min_floor_spread_m: float = 0.1, use_both_feet: bool = True,
             across_walk: str = "auto", min_walk_width_m: float = 0.1, frames: np.ndarray | None = None,
             foot_window: int = 4, sole_offsets: np.ndarray | None = None, rejudge: int = 2) -> tuple[np.ndarray, str]:
    """Up from the floor the feet touch over time, or from the torso.

    Args:
        P3: ``(N, K, 3)`` triangulated keypoints, one row per person and frame, metres, any frame.
        ok3: ``(N, K)`` bool, the keypoints triangulated.
        sole_offsets: ``(N, S, 3)`` per row and floor keypoint, the vector from that keypoint to the
            lowest surface point of its foot (``P3``'s orientation, metres; NaN where unknown): the
            floor is then fit to those contact points, not to the keypoints. ``None``: the keypoints.
        rejudge: times the lower foot is judged again along the fitted floor's normal, and the
            floor refit (0: judged along the torso's axis only).
        frames: ``(N,)`` int, each row's frame (one person per frame: the rows are then one track);
            ``None``: rows unrelated in time.
        foot_window: frames either side over which the lower foot is judged (see
            :func:`_lower_sole`); 4 frames is 0.13-0.27 s at 30-60 fps, within one stance.
        (the rest: see ``calib.person.calibrate_from_people``)

    Returns:
        ``(up (3,), source)``: unit vector in ``P3``'s frame; source ``"floor plane"``, ``"floor
        along the walk, pelvis over the feet across it"`` or ``"body axis"``.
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
    sk = list(floor_keypoints)
    soles = np.where(ok3[:, sk, None], P3[:, sk], np.nan)
    if sole_offsets is not None:
        soles = soles + sole_offsets
    low = soles[_lower_sole(soles, body_up, frames, foot_window)]
    allsole = soles[np.isfinite(soles).all(-1)]
    if len(low) >= 10:
        c = low.mean(0)
        _, S, Vt = np.linalg.svd(low - c, full_matrices=False)
        n = Vt[2] * np.sign(Vt[2] @ body_up)
        if S[0] / np.sqrt(len(low)) >= min_floor_spread_m and _angle_deg(n, body_up) < 20:
            n = _floor_plane(low, allsole if use_both_feet else None, body_up)
            # Which foot is lower is a question about gravity: judged again along the floor's
            # normal, not the torso's axis, which leans with the posture (7 deg on the CMU dance,
            # whose error-free floor then tilted 0.8 deg; 0.6 judged along the floor).
            for _ in range(rejudge):
                low = soles[_lower_sole(soles, n, frames, foot_window)]
                n = _floor_plane(low, allsole if use_both_feet else None, body_up)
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
                # The tilt along the walk from the lower foot alone: the second foot is there for
                # the stance width (the roll), which the pelvis gives here, and the places where it
                # stands near the floor too (double support, the turns at the walk's ends) are not
                # spread evenly along the walk (2.2 deg on the 2-camera seed-2 capture with it, 1.0
                # without).
                n = _floor_plane(low, None, body_up)
                along = Vp[0] - (Vp[0] @ n) * n  # the walk's direction in the floor plane
                up = _across_from_pelvis(P3, ok3, n, along / np.linalg.norm(along), pelvis_keypoint, foot_keypoints)
                up_source = "floor along the walk, pelvis over the feet across it"
    return up, up_source
