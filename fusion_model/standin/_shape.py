"""The stand-in's 10 shape directions: displacement fields of its one rest mesh.

Every direction is a fixed ``(V, 3)`` displacement (metres per unit beta) of the rest vertices,
so shapes are linear in betas and keep the vertex order. Bone-length directions move skeleton
control points and carry each vertex along with the segments it is bound to, interpolated along
each segment; girth directions push each vertex radially away from its segments' axes. Betas of
+-3 are the intended extremes (as for SMPL's betas, roughly +-3 standard deviations).
"""

from __future__ import annotations

import numpy as np

from fusion_model.skeleton import JOINT_NAMES
from fusion_model.standin._anatomy import POINT_NAMES, POINTS, REST_JOINTS, SEGMENTS
from fusion_model.standin._skinning import Binding

SHAPE_MEANINGS: tuple[str, ...] = (
    "stature: uniform scale about the pelvis, +4.5% (about +7.6 cm of height) per unit",
    "weight/girth: trunk, thighs, upper arms and neck thicker (belly forward) per unit",
    "leg length: knees 2 cm and ankles 4 cm lower per unit",
    "arm length: elbows 1.3 cm and wrists 2.6 cm further out per unit",
    "shoulder width: collars 0.5 cm and shoulders 1.2 cm further out per unit",
    "hip width: pelvis sides and legs 1.8 cm further out per unit",
    "torso length: spine and everything above it up to 1.8 cm higher per unit",
    "head size: head 6% larger per unit",
    "limb thickness: arms and legs 7% thicker per unit",
    "neck length: head 0.8 cm higher per unit",
)
"""What a +1 change of each beta does, in order (betas 0..9)."""

NUM_BETAS = len(SHAPE_MEANINGS)


def _point(name: str) -> int:
    return POINT_NAMES.index(name)


def _side_points(names: tuple[str, ...]) -> list[tuple[int, float]]:
    """(point index, +1 for left / -1 for right) for left_/right_ versions of ``names``."""
    return [(_point(f"{side}_{n}"), sign) for n in names for side, sign in (("left", 1.0), ("right", -1.0))]


def _carry(binding: Binding, point_disp: np.ndarray) -> np.ndarray:
    """``(V, 3)`` displacement of vertices whose bound segments' ends move by ``point_disp (P, 3)``."""
    a = point_disp[[s.a for s in SEGMENTS]]  # (S, 3)
    b = point_disp[[s.b for s in SEGMENTS]]
    t = binding.along[..., None]
    per_seg = (1.0 - t) * a[None] + t * b[None]  # (V, S, 3)
    return np.einsum("vs,vsk->vk", binding.segment_weights, per_seg)


def _radial(binding: Binding, gain_by_owner: dict[str, float]) -> np.ndarray:
    """``(V, 3)`` push away from segment axes by a fraction of the offset, per owning joint."""
    gain = np.array([gain_by_owner.get(JOINT_NAMES[s.owner].removeprefix("left_").removeprefix("right_"), 0.0)
                     for s in SEGMENTS])
    return np.einsum("vs,s,vsk->vk", binding.segment_weights, gain, binding.offset)


def _points_moved(moves: list[tuple[list[int], np.ndarray]]) -> np.ndarray:
    d = np.zeros_like(POINTS)
    for idx, disp in moves:
        d[idx] += disp
    return d


def shape_directions(vertices: np.ndarray, binding: Binding) -> np.ndarray:
    """``(V, 3, 10)`` shapedirs (metres per unit beta) for rest ``vertices (V, 3)``."""
    dirs: list[np.ndarray] = []
    # 0 stature
    dirs.append(0.045 * (vertices - REST_JOINTS[0]))
    # 1 weight / girth, with the belly pushed forward
    girth = _radial(binding, {"pelvis": 0.07, "spine1": 0.09, "spine2": 0.08, "spine3": 0.06,
                              "neck": 0.04, "hip": 0.06, "knee": 0.02, "collar": 0.04,
                              "shoulder": 0.05, "elbow": 0.02})
    belly_w = binding.joint_weights[:, [0, 3, 6]].sum(axis=1) * (vertices[:, 2] > 0.02)
    girth[:, 2] += 0.012 * belly_w * np.clip((vertices[:, 2] - 0.02) / 0.08, 0.0, 1.0)
    dirs.append(girth)
    # 2 leg length
    down = np.array([0.0, -1.0, 0.0])
    knees = [i for i, _ in _side_points(("knee",))]
    feet = [i for i, _ in _side_points(("ankle", "foot", "toe", "heel"))]
    dirs.append(_carry(binding, _points_moved([(knees, 0.02 * down), (feet, 0.04 * down)])))
    # 3 arm length, 4 shoulder width, 5 hip width: lateral moves, mirrored by side
    def lateral(groups: list[tuple[tuple[str, ...], float]]) -> np.ndarray:
        d = np.zeros_like(POINTS)
        for names, metres in groups:
            for i, sign in _side_points(names):
                d[i, 0] += sign * metres
        return _carry(binding, d)

    dirs.append(lateral([(("elbow",), 0.013), (("wrist", "hand", "fingertip"), 0.026)]))
    dirs.append(lateral([(("collar",), 0.005),
                         (("shoulder", "elbow", "wrist", "hand", "fingertip"), 0.012)]))
    dirs.append(lateral([(("hip", "knee", "ankle", "foot", "toe", "heel"), 0.018)]))
    # 6 torso length
    up = np.array([0.0, 1.0, 0.0])
    upper = [_point(n) for n in ("spine3", "neck", "head", "head_top")]
    upper += [i for i, _ in _side_points(("collar", "shoulder", "elbow", "wrist", "hand", "fingertip"))]
    dirs.append(_carry(binding, _points_moved([([_point("spine1")], 0.005 * up),
                                               ([_point("spine2")], 0.012 * up), (upper, 0.018 * up)])))
    # 7 head size: the head segment's end moves out and its flesh grows by the same fraction
    head = _points_moved([([_point("head_top")], 0.06 * (POINTS[_point("head_top")] - REST_JOINTS[15]))])
    dirs.append(_carry(binding, head) + _radial(binding, {"head": 0.06}))
    # 8 limb thickness
    dirs.append(_radial(binding, {"hip": 0.07, "knee": 0.07, "shoulder": 0.07, "elbow": 0.07}))
    # 9 neck length
    dirs.append(_carry(binding, _points_moved([([_point("head"), _point("head_top")], 0.008 * up)])))
    return np.stack(dirs, axis=-1)
