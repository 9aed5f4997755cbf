"""Built-in procedural motion library: everyday movements as SMPL-format pose clips.

Each motion kind is a function of a phase and a few random amplitudes, written as per-joint
XYZ Euler angles in SMPL's body frame (y up, facing +z, left along +x; see
``docs/conventions.md``), converted to axis-angle. Sign conventions used below, checked on the
stand-in: hip flexion (thigh forward) is negative x, knee flexion positive x, trunk forward bend
positive x, left arm down is negative z at the left shoulder (positive at the right), left elbow
flexion negative y (positive at the right).

Kinds: ``walk`` (with turning), ``squat``, ``lunge``, ``kneel``, ``single_leg``, ``wide_stance``,
``reach``, ``arm_raise``, ``wave``, ``bend``, ``random`` (uniform within joint limits).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fusion_model.skeleton import JOINT_NAMES, NUM_BODY_JOINTS

_J = {name: i - 1 for i, name in enumerate(JOINT_NAMES) if 1 <= i <= NUM_BODY_JOINTS}
"""Joint name -> index into the 21 body joints (joint id - 1)."""

# Per-joint Euler (XYZ, radians) limits for the ``random`` kind: a generous human range, wide
# enough to hold the real SMPL-X example poses in ../shared/mhr (checked in tests/test_synth_motions.py).
_D = np.deg2rad
JOINT_LIMITS = np.zeros((NUM_BODY_JOINTS, 3, 2))
for _name, _lim in {
    "left_hip": ((-110, 30), (-40, 40), (-15, 45)), "right_hip": ((-110, 30), (-40, 40), (-45, 15)),
    "spine1": ((-20, 75), (-25, 25), (-20, 20)), "left_knee": ((0, 140), (-25, 25), (-25, 25)),
    "right_knee": ((0, 140), (-25, 25), (-25, 25)), "spine2": ((-15, 30), (-20, 20), (-15, 15)),
    "left_ankle": ((-35, 45), (-30, 30), (-30, 25)), "right_ankle": ((-35, 45), (-30, 30), (-25, 30)),
    "spine3": ((-15, 30), (-20, 20), (-15, 15)), "left_foot": ((-40, 10), (-20, 20), (-30, 30)),
    "right_foot": ((-40, 10), (-20, 20), (-30, 30)), "neck": ((-30, 40), (-40, 40), (-25, 25)),
    "left_collar": ((-25, 20), (-55, 20), (-15, 25)), "right_collar": ((-25, 20), (-20, 55), (-25, 15)),
    "head": ((-25, 30), (-40, 40), (-20, 20)), "left_shoulder": ((-70, 70), (-90, 40), (-90, 60)),
    "right_shoulder": ((-70, 70), (-40, 90), (-60, 90)), "left_elbow": ((-90, 90), (-140, 0), (-30, 30)),
    "right_elbow": ((-90, 90), (0, 140), (-30, 30)), "left_wrist": ((-80, 40), (-25, 25), (-60, 70)),
    "right_wrist": ((-80, 40), (-25, 25), (-70, 60)),
}.items():
    JOINT_LIMITS[_J[_name]] = _D(np.array(_lim, dtype=float))


@dataclass(frozen=True)
class Motion:
    """A pose clip in SMPL format, body frame (no world placement yet).

    Attributes:
        body_pose: ``[T, 21, 3]`` axis-angle, radians, joints 1..21 relative to their parents.
        root_rot: ``[T, 3]`` axis-angle of the root in SMPL's body frame (tilts, turning).
        root_path: ``[T, 2]`` metres, floor-plane displacement of the root (walking).
        fps: frames per second.
        kind: motion kind name.
    """

    body_pose: np.ndarray
    root_rot: np.ndarray
    root_path: np.ndarray
    fps: float
    kind: str


def _euler_to_axis_angle(euler: np.ndarray) -> np.ndarray:
    shape = euler.shape
    return Rotation.from_euler("XYZ", euler.reshape(-1, 3)).as_rotvec().reshape(shape)


def _arms_down(E: np.ndarray, rng: np.random.Generator, down: float | np.ndarray = 75.0) -> None:
    d = _D(down + rng.normal(0, 8))
    E[:, _J["left_shoulder"], 2] -= d
    E[:, _J["right_shoulder"], 2] += d
    bend = _D(rng.uniform(5, 35))
    E[:, _J["left_elbow"], 1] -= bend
    E[:, _J["right_elbow"], 1] += bend


def _walk(ph, rng, E, root):
    a_hip, a_knee, a_arm = _D(rng.uniform(15, 35)), _D(rng.uniform(30, 65)), _D(rng.uniform(10, 35))
    s = np.sin(ph)
    E[:, _J["left_hip"], 0] = -a_hip * s
    E[:, _J["right_hip"], 0] = a_hip * s
    E[:, _J["left_knee"], 0] = a_knee * np.clip(np.sin(ph + 1.2), 0, None) + _D(5)
    E[:, _J["right_knee"], 0] = a_knee * np.clip(np.sin(ph + 1.2 + np.pi), 0, None) + _D(5)
    E[:, _J["left_ankle"], 0] = _D(10) * np.sin(ph + 0.5)
    E[:, _J["right_ankle"], 0] = -_D(10) * np.sin(ph + 0.5)
    _arms_down(E, rng)
    E[:, _J["left_shoulder"], 1] += a_arm * s      # arms swing against the legs
    E[:, _J["right_shoulder"], 1] += a_arm * s
    E[:, _J["spine2"], 1] = _D(5) * s
    turn = rng.uniform(-1.5, 1.5)                  # rad over the clip: walking and turning
    yaw = turn * np.linspace(0, 1, len(ph))
    root[0][:, 1] = yaw
    speed = rng.uniform(0.8, 1.5) / 30.0
    heading = np.stack([np.sin(yaw), np.cos(yaw)], -1)
    root[1][:] = np.cumsum(heading * speed, axis=0)


def _squat(ph, rng, E, root):
    s = (1 - np.cos(ph)) / 2 * rng.uniform(0.4, 1.0)
    E[:, _J["left_hip"], 0] = E[:, _J["right_hip"], 0] = -_D(110) * s
    E[:, _J["left_knee"], 0] = E[:, _J["right_knee"], 0] = _D(125) * s
    E[:, _J["left_ankle"], 0] = E[:, _J["right_ankle"], 0] = -_D(20) * s
    wide = _D(rng.uniform(0, 20))
    E[:, _J["left_hip"], 2], E[:, _J["right_hip"], 2] = wide, -wide
    root[0][:, 0] = _D(35) * s                     # trunk leans forward over the feet
    if rng.random() < 0.5:                         # arms forward for balance
        E[:, _J["left_shoulder"], 1] = -_D(80) * s
        E[:, _J["right_shoulder"], 1] = _D(80) * s
    else:
        _arms_down(E, rng)


def _lunge(ph, rng, E, root):
    s = (1 - np.cos(ph)) / 2 * rng.uniform(0.5, 1.0)
    front, back = ("left", "right") if rng.random() < 0.5 else ("right", "left")
    E[:, _J[f"{front}_hip"], 0] = -_D(85) * s
    E[:, _J[f"{front}_knee"], 0] = _D(90) * s
    E[:, _J[f"{back}_hip"], 0] = _D(25) * s
    E[:, _J[f"{back}_knee"], 0] = _D(85) * s
    E[:, _J[f"{back}_ankle"], 0] = _D(30) * s
    _arms_down(E, rng)


def _kneel(ph, rng, E, root):
    both = rng.random() < 0.5
    s = np.clip(0.8 + 0.2 * np.sin(ph), 0, 1)
    E[:, _J["left_knee"], 0] = E[:, _J["right_knee"], 0] = _D(95) * s
    E[:, _J["left_ankle"], 0] = E[:, _J["right_ankle"], 0] = _D(35) * s
    if not both:                                   # one knee down, the other foot forward
        side = "left" if rng.random() < 0.5 else "right"
        E[:, _J[f"{side}_hip"], 0] = -_D(90) * s
        E[:, _J[f"{side}_knee"], 0] = _D(90) * s
        E[:, _J[f"{side}_ankle"], 0] = 0
    E[:, _J["left_hip"], 0] -= _D(rng.uniform(0, 20))
    _arms_down(E, rng, down=rng.uniform(40, 80))


def _single_leg(ph, rng, E, root):
    side = "left" if rng.random() < 0.5 else "right"
    s = np.clip(0.7 + 0.3 * np.sin(ph), 0, 1)
    E[:, _J[f"{side}_hip"], 0] = -_D(rng.uniform(30, 95)) * s
    E[:, _J[f"{side}_knee"], 0] = _D(rng.uniform(40, 110)) * s
    _arms_down(E, rng, down=rng.uniform(10, 60))   # arms out for balance
    root[0][:, 2] = _D(rng.uniform(-8, 8))


def _wide_stance(ph, rng, E, root):
    ab = _D(rng.uniform(15, 35))
    E[:, _J["left_hip"], 2], E[:, _J["right_hip"], 2] = ab, -ab
    knee = _D(rng.uniform(0, 50)) * (0.8 + 0.2 * np.sin(ph))
    E[:, _J["left_knee"], 0] = E[:, _J["right_knee"], 0] = knee
    E[:, _J["left_hip"], 0] = E[:, _J["right_hip"], 0] = -knee * 0.6
    E[:, _J["spine1"], 2] = _D(15) * np.sin(ph) * rng.uniform(0, 1)   # side to side
    _arms_down(E, rng, down=rng.uniform(30, 80))


def _reach(ph, rng, E, root):
    s = (1 - np.cos(ph)) / 2
    side = "left" if rng.random() < 0.5 else "right"
    sgn = 1 if side == "left" else -1
    target = rng.uniform(JOINT_LIMITS[_J[f"{side}_shoulder"], :, 0], JOINT_LIMITS[_J[f"{side}_shoulder"], :, 1])
    E[:, _J[f"{side}_shoulder"]] = target * s[:, None]
    E[:, _J[f"{side}_elbow"], 1] = -sgn * _D(rng.uniform(0, 40)) * s
    other = "right" if side == "left" else "left"
    E[:, _J[f"{other}_shoulder"], 2] = sgn * _D(70)
    E[:, _J["spine2"], 1] = sgn * _D(rng.uniform(-25, 25)) * s       # twist toward the target
    E[:, _J["spine1"], 0] = _D(rng.uniform(0, 35)) * s


def _arm_raise(ph, rng, E, root):
    s = (1 - np.cos(ph)) / 2
    lift = _D(rng.uniform(60, 170))
    which = rng.integers(3)                        # left, right or both
    if which in (0, 2):
        E[:, _J["left_shoulder"], 2] = -_D(80) + lift * s
    else:
        E[:, _J["left_shoulder"], 2] = -_D(75)
    if which in (1, 2):
        E[:, _J["right_shoulder"], 2] = _D(80) - lift * s
    else:
        E[:, _J["right_shoulder"], 2] = _D(75)
    E[:, _J["left_shoulder"], 1] = -_D(rng.uniform(0, 60)) * s
    E[:, _J["right_shoulder"], 1] = _D(rng.uniform(0, 60)) * s


def _wave(ph, rng, E, root):
    side = "left" if rng.random() < 0.5 else "right"
    sgn = 1 if side == "left" else -1
    _arms_down(E, rng)
    E[:, _J[f"{side}_shoulder"], 2] = sgn * _D(rng.uniform(-10, 40))   # upper arm out, near horizontal
    E[:, _J[f"{side}_shoulder"], 0] = -_D(80)                           # forearm plane vertical
    E[:, _J[f"{side}_elbow"], 1] = -sgn * (_D(rng.uniform(60, 110)) + _D(25) * np.sin(3 * ph))
    E[:, _J[f"{side}_wrist"], 2] = _D(20) * np.sin(3 * ph)


def _bend(ph, rng, E, root):
    s = (1 - np.cos(ph)) / 2 * rng.uniform(0.4, 1.0)
    pitch = _D(rng.uniform(40, 90)) * s
    root[0][:, 0] = pitch                          # the whole body hinges at the hips...
    E[:, _J["left_hip"], 0] = E[:, _J["right_hip"], 0] = -pitch   # ...legs stay vertical
    for j in ("spine1", "spine2", "spine3"):
        E[:, _J[j], 0] = _D(rng.uniform(0, 15)) * s
    # arms hang down in the world: rotate them forward relative to the tilted trunk
    _arms_down(E, rng)
    E[:, _J["left_shoulder"], 1] = -pitch * 0.8
    E[:, _J["right_shoulder"], 1] = pitch * 0.8
    E[:, _J["neck"], 0] = -_D(20) * s


def _random(ph, rng, E, root):
    lo, hi = JOINT_LIMITS[..., 0], JOINT_LIMITS[..., 1]
    a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
    w = (1 - np.cos(ph))[:, None, None] / 2
    E[:] = a * (1 - w) + b * w                     # a smooth path between two random poses


KINDS: dict[str, Callable] = {
    "walk": _walk, "squat": _squat, "lunge": _lunge, "kneel": _kneel, "single_leg": _single_leg,
    "wide_stance": _wide_stance, "reach": _reach, "arm_raise": _arm_raise, "wave": _wave,
    "bend": _bend, "random": _random,
}
"""Motion kind name -> generator."""


def make_motion(kind: str, frames: int, rng: np.random.Generator, fps: float = 30.0,
                jitter_deg: float = 4.0) -> Motion:
    """One clip of ``kind`` with random amplitudes (one or a few cycles over ``frames``).

    ``jitter_deg`` adds a smooth per-joint wobble so no two clips repeat exactly.
    """
    if kind not in KINDS:
        raise ValueError(f"motion kind: expected one of {sorted(KINDS)}, got {kind!r}")
    if frames < 1:
        raise ValueError(f"frames: expected >= 1, got {frames}")
    cycles = rng.uniform(0.5, 2.0)
    ph = rng.uniform(0, 2 * np.pi) + np.linspace(0, 2 * np.pi * cycles, frames)
    E = np.zeros((frames, NUM_BODY_JOINTS, 3))
    root = (np.zeros((frames, 3)), np.zeros((frames, 2)))
    KINDS[kind](ph, rng, E, root)
    slow = np.sin(ph[:, None, None] * 0.5 + rng.uniform(0, 2 * np.pi, (1, NUM_BODY_JOINTS, 3)))
    E = E + _D(jitter_deg) * slow * rng.uniform(0.3, 1.0, (1, NUM_BODY_JOINTS, 3))
    return Motion(
        body_pose=_euler_to_axis_angle(E).astype(np.float32),
        root_rot=_euler_to_axis_angle(root[0]).astype(np.float32),
        root_path=root[1].astype(np.float32),
        fps=fps,
        kind=kind,
    )


def sample_poses(n: int, rng: np.random.Generator, kinds: tuple[str, ...] | None = None,
                 clip_frames: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """``n`` independent poses drawn from random clips of the library.

    Returns ``(body_pose [n, 21, 3], root_rot [n, 3])`` axis-angle, SMPL body frame.
    """
    kinds = tuple(kinds or KINDS)
    out_pose = np.empty((n, NUM_BODY_JOINTS, 3), np.float32)
    out_root = np.empty((n, 3), np.float32)
    per_clip = 8
    i = 0
    while i < n:
        m = make_motion(kinds[rng.integers(len(kinds))], clip_frames, rng)
        take = rng.choice(clip_frames, size=min(per_clip, n - i), replace=False)
        out_pose[i:i + len(take)] = m.body_pose[take]
        out_root[i:i + len(take)] = m.root_rot[take]
        i += len(take)
    return out_pose, out_root
