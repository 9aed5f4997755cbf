"""Offline temporal smoothing of a :class:`~multiview.result.Result`: no lag, gaps filled.

Each person's motion is smoothed on its runs of valid frames by a Savitzky-Golay filter
(:func:`scipy.signal.savgol_filter`, quadratic, centred window: zero phase, so no lag;
``mode="interp"`` fits the ends instead of padding them):

* rotations (global orientation and the 21 body joints) as unit quaternions made
  sign-continuous over time (``q`` and ``-q`` are one rotation; flipping to the hemisphere
  of the previous frame makes the sequence continuous), renormalised after filtering;
* translations in metres, world frame;
* shape: with ``constant_shape`` (default) each person's betas become the mean over its
  valid frames (one person has one body shape), otherwise they are filtered like the rest.

Gaps (runs of invalid frames between two valid ones) of at most ``max_gap`` frames are
filled first: rotations by normalised linear quaternion interpolation (the gaps are short,
where it equals slerp to within a fraction of a degree), translations and betas linearly.
Filled frames are marked in ``Result.filled`` and count as valid; longer gaps stay empty
(zeros, ``valid`` False) and are reported. The joints are recomputed from the smoothed
parameters by the body model, so they stay consistent with them.

``window_s`` is the strength: the filter window in seconds (0 keeps the values and only
fills gaps). The default 0.25 s suppresses per-frame jitter of a monocular estimator
while keeping a quick arm swing (a 0.25 s quadratic window passes motion below about
4 Hz almost unchanged).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from scipy.signal import savgol_filter

from fusion_model.rotations import axis_angle_to_quat_wxyz, quat_wxyz_to_axis_angle
from multiview.result import Result

JointsFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``(global_orient [N,3], body_pose [N,21,3], betas [N,S], transl [N,3]) -> joints [N,24,3]``:
axis-angle, world frame, metres (the body model's forward kinematics)."""


def body_joints_fn(body) -> JointsFn:
    """The :data:`JointsFn` of a :class:`fusion_model.body.BodyModel` (float32 out, no autograd)."""
    def joints(go: np.ndarray, bp: np.ndarray, betas: np.ndarray, transl: np.ndarray) -> np.ndarray:
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=body.dtype)  # noqa: E731
        with torch.no_grad():
            return body.joints(t(go), t(bp), t(betas), t(transl), rotation="axis_angle").float().numpy()

    return joints


DEFAULT_WINDOW_S = 0.25
DEFAULT_MAX_GAP = 5
POLYORDER = 2


@dataclass(frozen=True)
class Gap:
    """A run of frames in which a person was not estimated."""

    person_id: int
    start: int  # first missing frame
    length: int  # frames
    filled: bool


@dataclass(frozen=True)
class SmoothingReport:
    """What smoothing did: gaps filled and gaps left empty."""

    gaps: tuple[Gap, ...] = field(default_factory=tuple)

    @property
    def filled_frames(self) -> int:
        return sum(g.length for g in self.gaps if g.filled)

    @property
    def long_gaps(self) -> tuple[Gap, ...]:
        return tuple(g for g in self.gaps if not g.filled)

    def problems(self, fps: float) -> list[str]:
        """One line per person with long gaps (counts, total seconds, the first gaps' timeline frames)."""
        out = []
        for pid in sorted({g.person_id for g in self.long_gaps}):
            gs = [g for g in self.long_gaps if g.person_id == pid]
            frames = sum(g.length for g in gs)
            secs = f" ({frames / fps:.2f} s)" if fps > 0 else ""
            where = ", ".join(f"{g.start}-{g.start + g.length - 1}" for g in gs[:3]) + (", ..." if len(gs) > 3 else "")
            out.append(f"person {pid}: seen by no camera in {len(gs)} gap(s) of more than the fillable "
                       f"length, {frames} frame(s){secs} left empty (timeline frames {where})")
        return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of the runs of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _continuous_quats(rotvec: np.ndarray) -> np.ndarray:
    """``[T, J, 3]`` axis-angle -> ``[T, J, 4]`` wxyz quaternions with ``q_t . q_{t-1} >= 0``."""
    q = axis_angle_to_quat_wxyz(torch.from_numpy(np.ascontiguousarray(rotvec, dtype=np.float64))).numpy()
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return q


def _to_rotvec(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return quat_wxyz_to_axis_angle(torch.from_numpy(np.ascontiguousarray(q))).numpy()


def _interp_gaps(x: np.ndarray, gaps: list[tuple[int, int]]) -> None:
    """Linear interpolation in place over ``[T, ...]`` for each ``(start, stop)`` gap."""
    for a, b in gaps:
        lo, hi = a - 1, b
        w = (np.arange(a, b) - lo) / (hi - lo)
        w = w.reshape(-1, *([1] * (x.ndim - 1)))
        x[a:b] = (1 - w) * x[lo] + w * x[hi]


def _filter(x: np.ndarray, window: int) -> np.ndarray:
    """Savitzky-Golay along axis 0 of one run, the window shrunk to the run (odd, > polyorder)."""
    n = x.shape[0]
    w = min(window, n if n % 2 else n - 1)
    if w <= POLYORDER:
        return x
    return savgol_filter(x, w, POLYORDER, axis=0, mode="interp")


def smooth_result(
    result: Result,
    joints_fn: JointsFn,
    *,
    window_s: float = DEFAULT_WINDOW_S,
    max_gap: int = DEFAULT_MAX_GAP,
    constant_shape: bool = True,
) -> tuple[Result, SmoothingReport]:
    """Smooth every person's motion and fill short gaps (see module doc).

    Args:
        result: the per-frame estimates.
        joints_fn: the body model's joints (see :data:`JointsFn`), used to recompute ``joints``.
        window_s: filter window in seconds (strength); 0 only fills gaps.
        max_gap: longest gap, in frames, that is filled.
        constant_shape: one shape per person (mean of its betas over valid frames).

    Returns:
        the smoothed :class:`Result` (``filled`` marks the filled frames) and a report.
    """
    if window_s < 0 or max_gap < 0:
        raise ValueError(f"window_s and max_gap must be >= 0, got {window_s} and {max_gap}")
    fps = result.fps
    if fps <= 0 and result.num_frames > 1:
        fps = 1.0 / max(float(np.median(np.diff(result.timestamps))), 1e-9)
    window = (int(round(window_s * fps)) | 1) if window_s > 0 and fps > 0 else 1
    valid = result.valid.copy()
    filled = result.filled.copy()
    go, bp = result.global_orient.copy(), result.body_pose.copy()
    betas, transl, joints = result.betas.copy(), result.transl.copy(), result.joints.copy()
    weights = result.view_weights.copy()
    gaps: list[Gap] = []
    for p in range(result.num_people):
        pid = int(result.person_ids[p])
        runs = _runs(valid[p])
        holes = [(runs[i][1], runs[i + 1][0]) for i in range(len(runs) - 1)]
        short = [(a, b) for a, b in holes if b - a <= max_gap]
        gaps.extend(Gap(pid, int(a), int(b - a), (b - a) <= max_gap) for a, b in holes)
        if not runs:
            continue
        q = _continuous_quats(np.concatenate([go[p][:, None], bp[p]], axis=1))  # [T, 22, 4]
        # Align each run to the previous one so that interpolating across a gap stays short.
        for (a0, b0), (a1, b1) in zip(runs[:-1], runs[1:]):
            sign = np.where(np.sum(q[b0 - 1] * q[a1], axis=-1) < 0, -1.0, 1.0)
            q[a1:] *= sign[None, :, None]
        for x in (q, transl[p], betas[p]):
            _interp_gaps(x, short)
        for a, b in short:
            valid[p, a:b] = True
            filled[p, a:b] = True
            weights[p, a:b] = 0.0
        for a, b in _runs(valid[p]):
            if window > 1:
                q[a:b] = _filter(q[a:b], window)
                transl[p, a:b] = _filter(transl[p, a:b], window)
                if not constant_shape:
                    betas[p, a:b] = _filter(betas[p, a:b], window)
        m = valid[p]
        if constant_shape:
            betas[p, m] = betas[p, m].mean(axis=0)
        rv = _to_rotvec(q[m]).astype(np.float32)
        go[p, m], bp[p, m] = rv[:, 0], rv[:, 1:]
        joints[p, m] = joints_fn(go[p, m], bp[p, m], betas[p, m], transl[p, m])
    out = replace(result, valid=valid, filled=filled, global_orient=go, body_pose=bp, betas=betas,
                  transl=transl, joints=joints.astype(np.float32), view_weights=weights)
    return out, SmoothingReport(tuple(gaps))


def smooth_track(body, global_orient: torch.Tensor, body_pose: torch.Tensor, betas: torch.Tensor,
                 transl: torch.Tensor, fps: float, window_s: float = DEFAULT_WINDOW_S
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One person's track, every frame valid, smoothed as :func:`smooth_result` smooths a result
    (what ``mvfuse reconstruct`` writes): ``global_orient [T, 3, 3]`` world, ``body_pose [T, 21,
    3, 3]``, ``betas [T, S]``, ``transl [T, 3]`` metres, at ``fps`` -> the same, smoothed (the
    shape constant). ``body``: the body model (:func:`body_joints_fn`)."""
    from fusion_model.rotations import axis_angle_to_matrix, matrix_to_axis_angle

    T = global_orient.shape[0]
    aa = matrix_to_axis_angle(torch.cat([global_orient[:, None], body_pose], dim=1)).detach().float().numpy()
    track = lambda a: np.asarray(a, dtype=np.float32)[None]  # noqa: E731
    raw = Result(timestamps=np.arange(T) / fps, camera_names=(), person_ids=np.zeros(1, np.int64),
                 valid=np.ones((1, T), bool), single_view=np.zeros((1, T), bool), global_orient=track(aa[:, 0]),
                 body_pose=track(aa[:, 1:]), betas=track(betas.detach()), transl=track(transl.detach()),
                 joints=np.zeros((1, T, 24, 3), np.float32), view_weights=np.zeros((1, T, 0), np.float32), fps=fps)
    out, _ = smooth_result(raw, body_joints_fn(body), window_s=window_s)
    rot = axis_angle_to_matrix(torch.as_tensor(np.concatenate([out.global_orient[0][:, None], out.body_pose[0]], 1)))
    dt = global_orient.dtype
    return (rot[:, 0].to(dt), rot[:, 1:].to(dt), torch.as_tensor(out.betas[0], dtype=dt),
            torch.as_tensor(out.transl[0], dtype=dt))
