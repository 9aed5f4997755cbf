"""The stand-in's 10 shape directions: displacement fields of its one rest mesh.

Every direction is a fixed ``(V, 3)`` displacement (metres per unit beta) of the rest vertices,
so shapes are linear in betas and keep the vertex order. Bone-length directions move skeleton
control points and carry each vertex along with the segments it is bound to, interpolated along
each segment; girth directions push each vertex out along its surface normal by an amount that
varies smoothly over the body (so the trunk and limbs thicken without creases where they meet);
head size scales the head about its segment. Betas of +-3 are the intended extremes (as for
SMPL's betas, roughly +-3 standard deviations); every direction is checked fold-free there.
"""

from __future__ import annotations

import numpy as np

from fusion_model.skeleton import JOINT_NAMES
from fusion_model.standin._anatomy import POINT_NAMES, POINTS, REST_JOINTS, SEGMENTS
from fusion_model.standin._mesh import vertex_adjacency_mean
from fusion_model.standin._sdf import body_sdf, body_sdf_gradient
from fusion_model.standin._skinning import Binding

MAX_BETA = 3.0
"""The intended extreme |beta|: directions are built to stay fold-free up to it."""
INFLATE_SMOOTHING_ROUNDS = 10
"""Rounds of neighbour averaging of girth amounts over the mesh."""

SHAPE_MEANINGS: tuple[str, ...] = (
    "stature: uniform scale about the pelvis, +4.5% (about +7.6 cm of height) per unit",
    "weight/girth: waist 1.3 cm, hips 1 cm, thighs 0.6 cm, upper arms 0.4 cm thicker, belly forward, per unit",
    "leg length: knees 2 cm and ankles 4 cm lower per unit",
    "arm length: elbows 1.3 cm and wrists 2.6 cm further out per unit",
    "shoulder width: collars 0.5 cm and shoulders 1.2 cm further out per unit",
    "hip width: pelvis sides and legs 0.8 cm further out per unit",
    "torso length: spine and everything above it up to 1.8 cm higher per unit",
    "head size: head 6% larger per unit",
    "limb thickness: thighs 0.5 cm, calves 0.35 cm, upper arms 0.3 cm, forearms 0.25 cm thicker per unit",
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


def _segment_gains(by_owner: dict[str, float]) -> np.ndarray:
    """``(S,)`` value per segment from its owning joint's name without ``left_``/``right_`` (0 if absent)."""
    return np.array([by_owner.get(JOINT_NAMES[s.owner].removeprefix("left_").removeprefix("right_"), 0.0)
                     for s in SEGMENTS])


def _radial(binding: Binding, fraction_by_owner: dict[str, float]) -> np.ndarray:
    """``(V, 3)`` push away from segment axes by a fraction of the offset, per owning joint."""
    return np.einsum("vs,s,vsk->vk", binding.segment_weights, _segment_gains(fraction_by_owner), binding.offset)


def _lateral(binding: Binding, groups: list[tuple[tuple[str, ...], float]]) -> np.ndarray:
    """``(V, 3)`` displacement when both sides' points ``groups`` (names, metres) move outward in x."""
    d = np.zeros_like(POINTS)
    for names, metres in groups:
        for i, sign in _side_points(names):
            d[i, 0] += sign * metres
    return _carry(binding, d)


def _growth_directions(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions ``(V, 3)`` to grow along, and the most each vertex may grow per unit beta ``(V,)``.

    Directions are the signed distance field's gradient, smoothed over the mesh: in creases
    (crotch, armpits) raw normals cross and would fold. Where another part lies just outside
    (inner thighs at the crotch), growth is capped so that at beta = +MAX_BETA a fraction of
    the gap is left and parts never pass through each other.
    """
    normals = body_sdf_gradient(vertices)
    for _ in range(INFLATE_SMOOTHING_ROUNDS):
        normals = 0.5 * normals + 0.5 * vertex_adjacency_mean(normals, faces)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, 0.4 * _clearance(vertices, normals) / MAX_BETA


def _inflate(faces: np.ndarray, growth: tuple[np.ndarray, np.ndarray], binding: Binding,
             metres_by_owner: dict[str, float], extra: np.ndarray | None = None) -> np.ndarray:
    """``(V, 3)`` growth along ``growth`` (see :func:`_growth_directions`), ``metres_by_owner`` per joint.

    The per-vertex amount (plus ``extra (V,)``) is smoothed over the mesh so parts blend.
    """
    amount = binding.segment_weights @ _segment_gains(metres_by_owner)
    if extra is not None:
        amount = amount + extra
    for _ in range(INFLATE_SMOOTHING_ROUNDS):
        amount = 0.5 * amount + 0.5 * vertex_adjacency_mean(amount, faces)
    directions, cap = growth
    return np.minimum(amount, cap)[:, None] * directions


def _clearance(vertices: np.ndarray, normals: np.ndarray, reach: float = 0.06, step: float = 0.003) -> np.ndarray:
    """``(V,)`` distance (metres, at most ``reach``) along each outward normal to the next part of the body."""
    steps = np.arange(step, reach + step / 2, step)
    probes = vertices[:, None, :] + steps[None, :, None] * normals[:, None, :]  # (V, K, 3)
    inside = (body_sdf(probes.reshape(-1, 3)) < 0.0).reshape(len(vertices), len(steps))
    hit = inside.argmax(axis=1)
    return np.where(inside.any(axis=1), steps[hit], reach)


def _points_moved(moves: list[tuple[list[int], np.ndarray]]) -> np.ndarray:
    d = np.zeros_like(POINTS)
    for idx, disp in moves:
        d[idx] += disp
    return d


def shape_directions(vertices: np.ndarray, faces: np.ndarray, binding: Binding) -> np.ndarray:
    """``(V, 3, 10)`` shapedirs (metres per unit beta) for the rest mesh ``vertices (V, 3)``, ``faces``."""
    dirs: list[np.ndarray] = []
    # 0 stature
    dirs.append(0.045 * (vertices - REST_JOINTS[0]))
    # 1 weight / girth, with the belly pushed forward
    growth = _growth_directions(vertices, faces)
    belly = binding.joint_weights[:, [0, 3, 6]].sum(axis=1) * np.clip(growth[0][:, 2], 0.0, 1.0) ** 2
    dirs.append(_inflate(faces, growth, binding, {"pelvis": 0.010, "spine1": 0.013, "spine2": 0.011,
                                                  "spine3": 0.008, "neck": 0.003, "collar": 0.004, "hip": 0.006,
                                                  "knee": 0.002, "shoulder": 0.004, "elbow": 0.0015},
                         extra=0.008 * belly))
    # 2 leg length
    down = np.array([0.0, -1.0, 0.0])
    knees = [i for i, _ in _side_points(("knee",))]
    feet = [i for i, _ in _side_points(("ankle", "foot", "toe", "heel"))]
    dirs.append(_carry(binding, _points_moved([(knees, 0.02 * down), (feet, 0.04 * down)])))
    # 3 arm length, 4 shoulder width, 5 hip width
    dirs.append(_lateral(binding, [(("elbow",), 0.013), (("wrist", "hand", "fingertip"), 0.026)]))
    dirs.append(_lateral(binding, [(("collar",), 0.005),
                                   (("shoulder", "elbow", "wrist", "hand", "fingertip"), 0.012)]))
    dirs.append(_lateral(binding, [(("hip", "knee", "ankle", "foot", "toe", "heel"), 0.008)]))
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
    dirs.append(_inflate(faces, growth, binding, {"hip": 0.005, "knee": 0.0035, "shoulder": 0.003, "elbow": 0.0025}))
    # 9 neck length
    dirs.append(_carry(binding, _points_moved([([_point("head"), _point("head_top")], 0.008 * up)])))
    return np.stack([_fold_free(d, vertices, faces) for d in dirs], axis=-1)


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-18)


def _fold_free(direction: np.ndarray, vertices: np.ndarray, faces: np.ndarray, max_tilt_cos: float = 0.5,
               rounds: int = 30) -> np.ndarray:
    """Damp ``direction (V, 3)`` where, at beta = +-MAX_BETA, it would tilt a triangle by over 60 degrees.

    Deep creases (the crotch) can fold when both sides move into them; there the displacement
    is scaled down smoothly, and everywhere else it is left exactly as designed.
    """
    rest = _face_normals(vertices, faces)
    scale = np.ones(len(vertices))
    for _ in range(rounds):
        bad = np.zeros(len(faces), dtype=bool)
        for beta in (-MAX_BETA, MAX_BETA):
            moved = vertices + beta * scale[:, None] * direction
            bad |= (_face_normals(moved, faces) * rest).sum(axis=1) < max_tilt_cos
        if not bad.any():
            break
        hit = np.zeros(len(vertices))
        hit[faces[bad].ravel()] = 1.0
        for _ in range(3):  # spread the damping to a small neighbourhood, smoothly
            hit = np.maximum(hit, vertex_adjacency_mean(hit, faces))
        scale *= 1.0 - 0.3 * hit
    return scale[:, None] * direction
