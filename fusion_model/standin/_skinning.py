"""Skinning weights of the stand-in from distances to its bone segments, smoothed over the mesh.

Each vertex is softly assigned to the bone segments of :data:`._anatomy.SEGMENTS` by a softmax
of its distance to each segment divided by that segment's flesh radius (so a thick trunk and a
thin forearm compete fairly). The assignment is smoothed by rounds of neighbour averaging on the
mesh, so weights fall off over several centimetres around each joint, then summed per owning
joint and pruned to at most four influences per vertex. The same per-segment assignment, with each vertex's position along its segments,
drives the shape directions (:mod:`._shape`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion_model.skeleton import MIRROR, NUM_JOINTS
from fusion_model.standin._anatomy import POINT_MIRROR, POINTS, SEGMENTS
from fusion_model.standin._mesh import SymmetricMesh, vertex_adjacency_mean

TEMPERATURE = 0.2
"""Softmax temperature on radius-normalised distances: smaller means sharper part boundaries."""
SMOOTHING_ROUNDS = 24
"""Rounds of neighbour averaging of the segment assignment over the mesh."""
AXIAL_SCALE = 0.02
"""Metres: how fast a segment's pull fades beyond its ends (see ``_segment_geometry``)."""
MAX_INFLUENCES = 4
"""Most joints that move one vertex (SMPL's weights have a handful at most, too)."""
MIN_WEIGHT = 0.01
"""Smaller skinning weights are dropped (and the rest renormalised)."""


@dataclass(frozen=True)
class Binding:
    """How each rest vertex hangs on the skeleton's segments."""

    segment_weights: np.ndarray  # (V, S) soft assignment to SEGMENTS, rows sum to 1
    along: np.ndarray  # (V, S) position along each segment, 0 at its start, 1 at its end
    offset: np.ndarray  # (V, S, 3) vertex minus its closest point on each segment, metres
    joint_weights: np.ndarray  # (V, 24) skinning weights (SMPL's ``weights``), rows sum to 1


def _segment_geometry(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position along each segment, offset from it, and radius-normalised distance to it."""
    a = POINTS[[s.a for s in SEGMENTS]]  # (S, 3)
    b = POINTS[[s.b for s in SEGMENTS]]
    ab = b - a
    length = np.linalg.norm(ab, axis=1)
    t_line = np.einsum("vsk,sk->vs", vertices[:, None, :] - a[None], ab) / length**2
    t = np.clip(t_line, 0.0, 1.0)
    offset = vertices[:, None, :] - (a[None] + t[..., None] * ab[None])
    perp = np.linalg.norm(vertices[:, None, :] - (a[None] + t_line[..., None] * ab[None]), axis=-1)
    # Beyond a segment's ends, distance counts on a short axial scale, so a thick segment
    # (the trunk) does not claim the thin parts (neck, limbs) that start where it ends.
    excess = np.abs(t_line - t) * length
    radius = np.array([s.radius for s in SEGMENTS])
    norm_dist = np.sqrt((perp / radius) ** 2 + (excess / np.minimum(radius, AXIAL_SCALE)) ** 2)
    return t, offset, norm_dist


def bind(mesh: SymmetricMesh) -> Binding:
    """Bind ``mesh`` (rest pose) to the stand-in skeleton."""
    along, offset, dist = _segment_geometry(mesh.vertices)
    logits = -dist / TEMPERATURE
    w = np.exp(logits - logits.max(axis=1, keepdims=True))
    w /= w.sum(axis=1, keepdims=True)
    for _ in range(SMOOTHING_ROUNDS):
        w = 0.5 * w + 0.5 * vertex_adjacency_mean(w, mesh.faces)
    # Exact mirror symmetry: average each vertex with its mirror's weights, columns mirrored.
    seg_mirror = [_mirror_segment(k) for k in range(len(SEGMENTS))]
    w = 0.5 * (w + w[mesh.mirror][:, seg_mirror])
    w /= w.sum(axis=1, keepdims=True)
    owners = np.array([s.owner for s in SEGMENTS])
    joint_w = np.zeros((len(w), NUM_JOINTS))
    for k, j in enumerate(owners):
        joint_w[:, j] += w[:, k]
    joint_w = _sparsify(joint_w)
    # Exact mirror symmetry again (pruning ties could otherwise differ between the two sides).
    joint_w = 0.5 * (joint_w + joint_w[mesh.mirror][:, list(MIRROR)])
    joint_w /= joint_w.sum(axis=1, keepdims=True)
    return Binding(w, along, offset, joint_w)


def _sparsify(weights: np.ndarray) -> np.ndarray:
    """Keep each vertex's ``MAX_INFLUENCES`` largest weights above ``MIN_WEIGHT``, renormalised.

    A softmax never reaches zero; without pruning every joint would nudge every vertex.
    """
    w = weights.copy()
    order = np.argsort(-w, axis=1, kind="stable")
    w[np.arange(len(w))[:, None], order[:, MAX_INFLUENCES:]] = 0.0
    w[w < MIN_WEIGHT] = 0.0
    return w / w.sum(axis=1, keepdims=True)


def _mirror_segment(k: int) -> int:
    s = SEGMENTS[k]
    a, b = POINT_MIRROR[s.a], POINT_MIRROR[s.b]
    for m, t in enumerate(SEGMENTS):
        if {t.a, t.b} == {a, b}:
            return m
    raise RuntimeError(f"stand-in anatomy: segment {k} has no mirror image")
