"""A body between and after samples: interpolation, and the per-tick bound on published motion.

Positions (root, SMPL translation, joints, shape, view weights) move linearly; rotations
(the root and the 21 body joints) by slerp on the shortest arc.

The per-tick bound (:class:`StepLimiter`): a view dropping in or out, a single-view
fallback or a re-association can move the fused body by decimetres from one fused frame
to the next (measured: 0.4 m in the teleop demo). The publisher therefore bounds, per tick
and person, three things apart: the root's translation (``max_step_m``), the root's turn
(``max_turn_rad``) and the pose, i.e. every joint's position relative to the root in the
root's own frame (``max_joint_step_m``). A bound that trips carries its part a fraction of
the way to the new estimate (the pose by one fraction for all joints, so the skeleton stays
whole) and flags the person ``blending``; the following ticks close the rest. The parts are
independent on purpose: a fused pose's joint noise (several centimetres per frame at the
hands and feet) must not slow the root a robot follows, nor a walking root the limbs.
"""

from __future__ import annotations

import math
from collections import Counter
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


def slerp_rotvec(r0: np.ndarray, r1: np.ndarray, a: float) -> np.ndarray:
    """Slerp of ``(*, 3)`` axis-angle rotations (rad), ``a`` as in :func:`slerp_wxyz`."""
    q0 = Rotation.from_rotvec(np.asarray(r0, float).reshape(-1, 3)).as_quat(scalar_first=True)
    q1 = Rotation.from_rotvec(np.asarray(r1, float).reshape(-1, 3)).as_quat(scalar_first=True)
    return Rotation.from_quat(slerp_wxyz(q0, q1, a), scalar_first=True).as_rotvec().reshape(np.shape(r0))


def interpolate_person(p0: PersonState, p1: PersonState, a: float) -> PersonState:
    """The body a fraction ``a`` of the way from ``p0`` to ``p1`` (flags from the nearer one).

    ``a`` in [0, 1] interpolates; ``a > 1`` extrapolates at the same rates (constant linear
    and angular velocity), which is what the predicting publisher uses.
    """
    lerp = lambda x, y: (1.0 - a) * np.asarray(x, float) + a * np.asarray(y, float)  # noqa: E731
    near = p0 if a < 0.5 else p1
    joints = lerp(p0.joints, p1.joints)
    return replace(
        near,
        root_position=joints[0].copy(),
        root_quat_wxyz=slerp_wxyz(np.asarray(p0.root_quat_wxyz, float), np.asarray(p1.root_quat_wxyz, float), a),
        transl=lerp(p0.transl, p1.transl),
        joints=joints,
        body_pose=slerp_rotvec(p0.body_pose, p1.body_pose, a),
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
    """The most the published body may move in one publisher tick (see module doc); 0: no bound.

    Attributes:
        max_step_m: metres per tick for the root (pelvis) position, world frame. Default
            0.05 m: 2.5 m/s at 50 Hz, above a walking person's root, far below the decimetre
            jumps of a view change.
        max_turn_rad: radians per tick for the root orientation. Default 10 degrees: 500
            deg/s at 50 Hz.
        max_joint_step_m: metres per tick for every joint's position relative to the root,
            in the root's frame (the pose, apart from where the body is and which way it
            faces). Default 0.25 m, from ``mvfuse bench publish`` on the noisy synthetic
            stream (docs/stream_schema.md): above what a fused pose's noise moved a joint in
            one interpolated tick (at most 0.24 m; the predicting mode carries noise forward,
            farther), so noise is not limited, while a limb that jumps
            by half a metre or more (a single-view fallback, a re-association) is spread
            over two ticks or more.
    """

    max_step_m: float = 0.05
    max_turn_rad: float = math.radians(10.0)
    max_joint_step_m: float = 0.25

    def __post_init__(self) -> None:
        if min(self.max_step_m, self.max_turn_rad, self.max_joint_step_m) < 0:
            raise ValueError(f"step limits must be >= 0 (0 = no bound), got max_step_m {self.max_step_m} m, "
                             f"max_turn_rad {self.max_turn_rad} rad, max_joint_step_m {self.max_joint_step_m} m")

    @property
    def bounded(self) -> bool:
        """Whether any of the three bounds is set."""
        return bool(self.max_step_m or self.max_turn_rad or self.max_joint_step_m)

    @property
    def max_turn_deg(self) -> float:
        """``max_turn_rad`` in degrees, the unit of ``--max-turn`` (rounded to 1e-9 degrees, so that
        degrees given there read back as given)."""
        return round(math.degrees(self.max_turn_rad), 9)


def step_limit_or_none(max_step_m: float, max_turn_deg: float, max_joint_step_m: float) -> StepLimit | None:
    """The :class:`StepLimit` of the options' units (metres, degrees, metres: ``--max-step``,
    ``--max-turn``, ``--max-joint-step``); ``None`` (unbounded) when all three are 0."""
    limit = StepLimit(max_step_m, math.radians(max_turn_deg), max_joint_step_m)
    return limit if limit.bounded else None


@dataclass(frozen=True)
class StepFractions:
    """The share of the way from the last published body to the new estimate one tick may go,
    per part, each in (0, 1]: 1 where that part's bound did not trip."""

    root: float = 1.0  # root position
    turn: float = 1.0  # root orientation
    pose: float = 1.0  # joints relative to the root (with body_pose, shape and view weights)

    @property
    def limited(self) -> bool:
        return min(self.root, self.turn, self.pose) < 1.0


_RootFrame = tuple[np.ndarray, np.ndarray]


def _root_frame(p: PersonState) -> _RootFrame:
    """``(root [3] m world, joints relative to the root in the root's frame [24, 3] m)``."""
    root = np.asarray(p.root_position, float)
    rot = Rotation.from_quat(np.asarray(p.root_quat_wxyz, float), scalar_first=True)
    return root, rot.inv().apply(np.asarray(p.joints, float) - root)


def _fraction(distance: float, bound: float) -> float:
    # The slack keeps the rounding of the previous steps from leaving a last sliver flagged.
    return bound / distance if bound > 0 and distance > bound * (1.0 + 1e-9) else 1.0


def blend_parts(prev: PersonState, new: PersonState, f: StepFractions,
                frames: tuple[_RootFrame, _RootFrame] | None = None) -> PersonState:
    """The body with its root position, root orientation and pose each its own fraction of the
    way from ``prev`` to ``new`` (flags from ``new``, ``blending`` set where ``f`` limits).

    The pose moves in the root's frame, so a bounded root carries the limbs along rigidly and
    a bounded pose leaves the root where its own fraction puts it. ``transl`` follows the root
    (``root_position - transl`` depends on the shape alone, which moves with the pose).
    ``frames``: ``(_root_frame(prev), _root_frame(new))`` when the caller has them already.
    """
    (root0, local0), (root1, local1) = frames or (_root_frame(prev), _root_frame(new))
    lerp = lambda x, y, a: (1.0 - a) * np.asarray(x, float) + a * np.asarray(y, float)  # noqa: E731
    root = lerp(root0, root1, f.root)
    quat = slerp_wxyz(np.asarray(prev.root_quat_wxyz, float), np.asarray(new.root_quat_wxyz, float), f.turn)
    local = lerp(local0, local1, f.pose)
    offset = lerp(root0 - np.asarray(prev.transl, float), root1 - np.asarray(new.transl, float), f.pose)
    joints = root + Rotation.from_quat(quat, scalar_first=True).apply(local)
    return replace(
        new, root_position=joints[0].copy(), root_quat_wxyz=quat, transl=root - offset, joints=joints,
        body_pose=slerp_rotvec(prev.body_pose, new.body_pose, f.pose),
        betas=lerp(prev.betas, new.betas, f.pose), view_weights=lerp(prev.view_weights, new.view_weights, f.pose),
        blending=new.blending or f.limited)


class StepLimiter:
    """Applies a :class:`StepLimit` tick by tick, per person id.

    A person absent from a tick is forgotten: when they come back (after the publisher's
    hold), the first pose goes out as it is.
    """

    def __init__(self, limit: StepLimit = StepLimit()) -> None:
        self.limit = limit
        self._last: dict[int, PersonState] = {}
        self.trips: Counter[str] = Counter()  # person-ticks each bound limited: "root", "turn", "pose"

    def fractions(self, prev: PersonState, new: PersonState,
                  frames: tuple[_RootFrame, _RootFrame] | None = None) -> StepFractions:
        """How far from ``prev`` toward ``new`` each part may go this tick (``frames`` as in
        :func:`blend_parts`)."""
        lim = self.limit
        (root0, local0), (root1, local1) = frames or (_root_frame(prev), _root_frame(new))
        turn = root_turn_rad(np.asarray(prev.root_quat_wxyz, float), np.asarray(new.root_quat_wxyz, float))
        return StepFractions(root=_fraction(float(np.linalg.norm(root1 - root0)), lim.max_step_m),
                             turn=_fraction(turn, lim.max_turn_rad),
                             pose=_fraction(float(np.max(np.linalg.norm(local1 - local0, axis=-1))),
                                            lim.max_joint_step_m))

    def __call__(self, people: tuple[PersonState, ...]) -> tuple[PersonState, ...]:
        """The people of one tick, each part moved at most its bound from what the last tick sent."""
        out = []
        for p in people:
            prev = self._last.get(p.person_id)
            if prev is None:
                out.append(p)
                continue
            # Each root frame once per tick: the bound and, when it trips, the blend both need them.
            frames = (_root_frame(prev), _root_frame(p))
            f = self.fractions(prev, p, frames)
            self.trips.update(k for k in ("root", "turn", "pose") if getattr(f, k) < 1.0)
            out.append(blend_parts(prev, p, f, frames) if f.limited else p)
        self._last = {p.person_id: p for p in out}
        return tuple(out)
