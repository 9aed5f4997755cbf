"""A body between and after samples: interpolation, and the per-tick bound on published motion.

Positions (root, SMPL translation, joints, shape, view weights) move linearly; rotations
(the root and the 21 body joints) by slerp on the shortest arc.

The per-tick bound (:class:`StepLimiter`): a view dropping in or out, a single-view
fallback or a re-association can move the fused body by decimetres from one fused frame
to the next (measured: 0.4 m in the teleop demo). The publisher therefore never moves the
published root or any joint by more than ``max_step_m`` per tick, nor turns the root by
more than ``max_turn_rad``: when the new estimate is farther, the message carries the body
a fraction of the way there (the same fraction for the whole body, so the skeleton stays
whole) and is flagged ``blending``; the following ticks close the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from multiview.teleop.schema import PersonState


def slerp_wxyz(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    """Slerp of ``(*, 4)`` wxyz quaternions (shortest arc), ``a`` in [0, 1] (beyond: extrapolates)."""
    q1 = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    r0 = Rotation.from_quat(q0.reshape(-1, 4), scalar_first=True)
    r1 = Rotation.from_quat(q1.reshape(-1, 4), scalar_first=True)
    delta = (r0.inv() * r1).as_rotvec()
    out = (r0 * Rotation.from_rotvec(a * delta)).as_quat(scalar_first=True)
    return out.reshape(q0.shape)


def interpolate_person(p0: PersonState, p1: PersonState, a: float) -> PersonState:
    """The body a fraction ``a`` of the way from ``p0`` to ``p1`` (flags from the nearer one).

    ``a`` in [0, 1] interpolates; ``a > 1`` extrapolates at the same rates (constant linear
    and angular velocity), which is what the predicting publisher uses.
    """
    lerp = lambda x, y: (1.0 - a) * np.asarray(x, float) + a * np.asarray(y, float)  # noqa: E731
    pose0 = Rotation.from_rotvec(np.asarray(p0.body_pose, float)).as_quat(scalar_first=True)
    pose1 = Rotation.from_rotvec(np.asarray(p1.body_pose, float)).as_quat(scalar_first=True)
    near = p0 if a < 0.5 else p1
    joints = lerp(p0.joints, p1.joints)
    return replace(
        near,
        root_position=joints[0].copy(),
        root_quat_wxyz=slerp_wxyz(np.asarray(p0.root_quat_wxyz, float), np.asarray(p1.root_quat_wxyz, float), a),
        transl=lerp(p0.transl, p1.transl),
        joints=joints,
        body_pose=Rotation.from_quat(slerp_wxyz(pose0, pose1, a), scalar_first=True).as_rotvec(),
        # Shape and weights are no motion: never extrapolated.
        betas=lerp(p0.betas, p1.betas) if a <= 1 else np.asarray(p1.betas, float),
        view_weights=lerp(p0.view_weights, p1.view_weights) if a <= 1 else np.asarray(p1.view_weights, float),
    )


def root_turn_rad(q0: np.ndarray, q1: np.ndarray) -> float:
    """Angle (rad) between two wxyz root orientations."""
    r0, r1 = Rotation.from_quat(q0, scalar_first=True), Rotation.from_quat(q1, scalar_first=True)
    return float((r0.inv() * r1).magnitude())  # atan2-based: exact near zero, where arccos(|q0.q1|) is not


@dataclass(frozen=True)
class StepLimit:
    """The most the published body may move in one publisher tick (see module doc).

    Attributes:
        max_step_m: metres per tick, for the root and every joint (world frame); 0: no bound.
            Default 0.05 m: 2.5 m/s at 50 Hz, above a walking person's root and most arm
            motion, far below the decimetre jumps of a view change.
        max_turn_rad: radians per tick for the root orientation; 0: no bound. Default
            10 degrees: 500 deg/s at 50 Hz.
    """

    max_step_m: float = 0.05
    max_turn_rad: float = math.radians(10.0)

    def __post_init__(self) -> None:
        if self.max_step_m < 0 or self.max_turn_rad < 0:
            raise ValueError(f"step limits must be >= 0 (0 = no bound), got {self.max_step_m} m, "
                             f"{self.max_turn_rad} rad")


class StepLimiter:
    """Applies a :class:`StepLimit` tick by tick, per person id.

    A person absent from a tick is forgotten: when they come back (after the publisher's
    hold), the first pose goes out as it is.
    """

    def __init__(self, limit: StepLimit = StepLimit()) -> None:
        self.limit = limit
        self._last: dict[int, PersonState] = {}

    def fraction(self, prev: PersonState, new: PersonState) -> float:
        """The share of the way from ``prev`` to ``new`` one tick may go, in (0, 1]."""
        lim = self.limit
        slack = 1.0 + 1e-9  # rounding of the previous steps must not leave a last sliver flagged
        a = 1.0
        if lim.max_step_m > 0:
            step = float(np.max(np.linalg.norm(np.asarray(new.joints, float) - np.asarray(prev.joints, float), axis=-1)))
            if step > lim.max_step_m * slack:
                a = lim.max_step_m / step
        if lim.max_turn_rad > 0:
            turn = root_turn_rad(np.asarray(prev.root_quat_wxyz, float), np.asarray(new.root_quat_wxyz, float))
            if turn > lim.max_turn_rad * slack:
                a = min(a, lim.max_turn_rad / turn)
        return a

    def __call__(self, people: tuple[PersonState, ...]) -> tuple[PersonState, ...]:
        """The people of one tick, each moved at most the bound from what the last tick sent."""
        out = []
        for p in people:
            prev = self._last.get(p.person_id)
            a = 1.0 if prev is None else self.fraction(prev, p)
            if a < 1.0:
                p = replace(interpolate_person(prev, p, a), single_view=p.single_view, stale=p.stale, blending=True)
            out.append(p)
        self._last = {p.person_id: p for p in out}
        return tuple(out)
