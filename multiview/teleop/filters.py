"""Causal, low-lag One Euro filters for live bodies (Casiez et al., CHI 2012).

The One Euro filter is an exponential smoother whose cutoff rises with the signal's
speed: ``cutoff = min_cutoff + beta * |dx/dt|``. Slow motion is smoothed hard (no
jitter when standing still), fast motion passes with little lag.

Rotations are filtered as unit quaternions in a continuous representation: each new
quaternion is flipped onto the hemisphere of the previous output (``q`` and ``-q`` are
the same rotation), filtered component-wise and renormalised. For quaternions the
speed is ``|dq/dt|``, about half the angular speed in rad/s.

Joint positions are filtered as positions (per joint, speed in m/s), not recomputed
from the filtered pose: both stay within the filter's lag of each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from multiview.teleop.schema import PersonState


@dataclass(frozen=True)
class OneEuroParams:
    """Cutoffs in Hz; ``beta`` in 1/(signal unit) (for positions: per m/s)."""

    min_cutoff_hz: float = 2.0
    beta: float = 4.0
    d_cutoff_hz: float = 1.0

    def __post_init__(self) -> None:
        if self.min_cutoff_hz <= 0 or self.d_cutoff_hz <= 0 or self.beta < 0:
            raise ValueError(f"One Euro parameters must be positive (beta >= 0), got {self}")


def _alpha(cutoff_hz: np.ndarray | float, dt: float) -> np.ndarray:
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff_hz, dtype=np.float64))
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter:
    """One Euro filter for an array signal ``(*, D)``; the speed is the norm over the last
    axis, so each row (a joint, a quaternion) adapts its own cutoff."""

    def __init__(self, params: OneEuroParams = OneEuroParams()) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        """Filter sample ``x`` taken at time ``t`` (s); returns the filtered sample."""
        x = np.asarray(x, dtype=np.float64)
        if self._x is None or self._t is None or self._x.shape != x.shape:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), float(t)
            return x.copy()
        # A repeated or backwards timestamp carries no rate information: hold the rate
        # at one millisecond rather than dividing by zero.
        dt = max(float(t) - self._t, 1e-3)
        p = self.params
        dx = (x - self._x) / dt
        self._dx = self._dx + _alpha(p.d_cutoff_hz, dt) * (dx - self._dx)
        speed = np.linalg.norm(self._dx, axis=-1, keepdims=True)
        a = _alpha(p.min_cutoff_hz + p.beta * speed, dt)
        self._x = self._x + a * (x - self._x)
        self._t = float(t)
        return self._x.copy()


class QuaternionOneEuroFilter:
    """One Euro on ``(*, 4)`` unit quaternions (wxyz) with sign continuity (see module doc)."""

    def __init__(self, params: OneEuroParams = OneEuroParams(min_cutoff_hz=2.0, beta=2.0)) -> None:
        self._f = OneEuroFilter(params)
        self._last: np.ndarray | None = None

    def reset(self) -> None:
        self._f.reset()
        self._last = None

    def __call__(self, q: np.ndarray, t: float) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if self._last is not None and self._last.shape == q.shape:
            flip = np.sum(q * self._last, axis=-1, keepdims=True) < 0
            q = np.where(flip, -q, q)
        out = self._f(q, t)
        out = out / np.linalg.norm(out, axis=-1, keepdims=True)
        self._last = out
        return out


@dataclass(frozen=True)
class BodyFilterParams:
    """Parameters per part of the body (see :class:`OneEuroParams`)."""

    position: OneEuroParams = OneEuroParams(min_cutoff_hz=2.0, beta=4.0)
    rotation: OneEuroParams = OneEuroParams(min_cutoff_hz=2.0, beta=2.0)
    # Shape hardly changes: smooth it strongly, without speed adaptation.
    shape: OneEuroParams = OneEuroParams(min_cutoff_hz=0.3, beta=0.0)


class BodyFilter:
    """Filters one person's :class:`PersonState` over time (causal, one sample in, one out)."""

    def __init__(self, params: BodyFilterParams = BodyFilterParams()) -> None:
        self.params = params
        self._transl = OneEuroFilter(params.position)
        self._joints = OneEuroFilter(params.position)
        self._root = QuaternionOneEuroFilter(params.rotation)
        self._pose = QuaternionOneEuroFilter(params.rotation)
        self._betas = OneEuroFilter(params.shape)

    def __call__(self, p: PersonState, t: float) -> PersonState:
        pose_q = Rotation.from_rotvec(np.asarray(p.body_pose, float)).as_quat(scalar_first=True)
        pose_q = self._pose(pose_q, t)
        joints = self._joints(p.joints, t)
        return replace(
            p,
            root_position=joints[0].copy(),
            root_quat_wxyz=self._root(p.root_quat_wxyz, t),
            transl=self._transl(p.transl, t),
            joints=joints,
            body_pose=Rotation.from_quat(pose_q, scalar_first=True).as_rotvec(),
            betas=self._betas(np.asarray(p.betas, float)[None], t)[0],
            view_weights=np.asarray(p.view_weights, float),
        )


class LiveFilter:
    """One :class:`BodyFilter` per person id; a person unseen for ``reset_after_s`` starts afresh."""

    def __init__(self, params: BodyFilterParams | None = BodyFilterParams(), reset_after_s: float = 0.5) -> None:
        self.params = params
        self.reset_after_s = reset_after_s
        self._filters: dict[int, tuple[BodyFilter, float]] = {}

    def __call__(self, people: tuple[PersonState, ...], t: float) -> tuple[PersonState, ...]:
        """Filter the people of one fused frame at capture time ``t`` (s). ``params=None``: pass through."""
        if self.params is None:
            return people
        out = []
        for p in people:
            f, last = self._filters.get(p.person_id, (None, -math.inf))
            if f is None or not (0.0 <= t - last <= self.reset_after_s):
                f = BodyFilter(self.params)
            out.append(f(p, t))
            self._filters[p.person_id] = (f, t)
        # Forget people gone for long so memory stays bounded.
        for pid in [k for k, (_, last) in self._filters.items() if abs(t - last) > self.reset_after_s]:
            del self._filters[pid]
        return tuple(out)
