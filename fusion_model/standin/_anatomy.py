"""The stand-in's rest skeleton and body parts, in SMPL's canonical frame.

SMPL's canonical frame: metres, y up, facing +z, the body's left along +x, T-pose with the
arms horizontal and the pelvis near the origin. The joint positions below approximate the
published rest joints of SMPL's neutral model (``J_regressor @ v_template``: pelvis about
(0, -0.22, 0.03), knees about y = -0.68, ankles about y = -1.09, wrists about x = +-0.69 at
shoulder height), so SMPL pose parameters mean the same rotations about the same places.
Everything is given for the left side (x >= 0) and mirrored, so the stand-in is exactly
left/right symmetric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion_model.skeleton import JOINT_NAMES, MIRROR, NUM_JOINTS

# Left-side and midline joints, metres, SMPL canonical frame.
_REST_JOINTS_LEFT: dict[str, tuple[float, float, float]] = {
    "pelvis": (0.0, -0.223, 0.028),
    "left_hip": (0.069, -0.314, 0.022),
    "spine1": (0.0, -0.112, 0.000),
    "left_knee": (0.105, -0.680, 0.030),
    "spine2": (0.0, 0.022, 0.028),
    "left_ankle": (0.088, -1.090, -0.013),
    "spine3": (0.0, 0.077, 0.030),
    "left_foot": (0.120, -1.143, 0.107),
    "neck": (0.0, 0.290, -0.015),
    "left_collar": (0.079, 0.200, -0.003),
    "head": (0.0, 0.375, 0.035),
    "left_shoulder": (0.173, 0.228, -0.017),
    "left_elbow": (0.430, 0.215, -0.040),
    "left_wrist": (0.690, 0.218, -0.046),
    "left_hand": (0.775, 0.212, -0.056),
}

# Points beyond the leaf joints, so that leaf parts (head, hands, feet) have a bone too.
_TIPS_LEFT: dict[str, tuple[float, float, float]] = {
    "head_top": (0.0, 0.515, 0.030),
    "left_fingertip": (0.860, 0.208, -0.060),
    "left_toe": (0.126, -1.150, 0.165),
    "left_heel": (0.084, -1.140, -0.055),
}


def _mirror_name(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


def _lookup(table: dict[str, tuple[float, float, float]], name: str) -> np.ndarray:
    if name in table:
        return np.array(table[name], dtype=np.float64)
    x, y, z = table[_mirror_name(name)]
    return np.array((-x, y, z), dtype=np.float64)


REST_JOINTS: np.ndarray = np.stack([_lookup(_REST_JOINTS_LEFT, n) for n in JOINT_NAMES])
"""``(24, 3)`` target rest joints, metres, SMPL canonical frame, SMPL joint order."""

TIP_NAMES: tuple[str, ...] = (
    "head_top", "left_fingertip", "right_fingertip", "left_toe", "right_toe", "left_heel", "right_heel",
)
TIPS: np.ndarray = np.stack([_lookup(_TIPS_LEFT, n) for n in TIP_NAMES])
"""``(7, 3)`` extra end points (metres) beyond the leaf joints, in ``TIP_NAMES`` order."""

POINT_NAMES: tuple[str, ...] = JOINT_NAMES + TIP_NAMES
POINTS: np.ndarray = np.concatenate([REST_JOINTS, TIPS])
"""``(31, 3)`` joints then tips: the control points that shape directions move."""

POINT_MIRROR: tuple[int, ...] = MIRROR + tuple(
    NUM_JOINTS + TIP_NAMES.index(_mirror_name(n)) for n in TIP_NAMES
)
"""Index of each control point's mirror image."""


@dataclass(frozen=True)
class Segment:
    """A bone segment between two control points, owned by the joint whose rotation moves it."""

    owner: int  # SMPL joint id whose skinning weight this segment feeds
    a: int  # control point index (POINTS) at the segment's start
    b: int  # control point index at the segment's end
    radius: float  # typical flesh radius about this segment, metres (normalises distances)


def _p(name: str) -> int:
    return POINT_NAMES.index(name)


def _segments() -> tuple[Segment, ...]:
    # (owner joint, start point, end point, flesh radius m); left side, midline, then mirrored.
    spec: list[tuple[str, str, str, float]] = [
        ("pelvis", "pelvis", "spine1", 0.13),
        ("pelvis", "left_hip", "right_hip", 0.11),
        ("spine1", "spine1", "spine2", 0.13),
        ("spine2", "spine2", "spine3", 0.14),
        ("spine3", "spine3", "neck", 0.14),
        ("neck", "neck", "head", 0.055),
        ("head", "head", "head_top", 0.085),
        ("left_hip", "left_hip", "left_knee", 0.075),
        ("left_knee", "left_knee", "left_ankle", 0.05),
        ("left_ankle", "left_ankle", "left_foot", 0.04),
        ("left_ankle", "left_ankle", "left_heel", 0.04),
        ("left_foot", "left_foot", "left_toe", 0.035),
        ("left_collar", "left_collar", "left_shoulder", 0.06),
        ("left_shoulder", "left_shoulder", "left_elbow", 0.045),
        ("left_elbow", "left_elbow", "left_wrist", 0.035),
        ("left_wrist", "left_wrist", "left_hand", 0.03),
        ("left_hand", "left_hand", "left_fingertip", 0.025),
    ]
    out: list[Segment] = []
    for owner, a, b, r in spec:
        out.append(Segment(JOINT_NAMES.index(owner), _p(a), _p(b), r))
        if owner.startswith("left_"):
            out.append(Segment(JOINT_NAMES.index(_mirror_name(owner)), _p(_mirror_name(a)), _p(_mirror_name(b)), r))
    return tuple(out)


SEGMENTS: tuple[Segment, ...] = _segments()
"""Bone segments used for skinning weights, shape directions and the joint regressor."""
