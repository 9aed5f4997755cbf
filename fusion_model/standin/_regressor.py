"""The stand-in's joint regressor: each joint as a convex combination of a ring of vertices.

For each joint, the ring is the set of surface vertices in a thin slab through the joint,
perpendicular to the joint's outgoing bone, and within a few flesh radii of it. The weights are
non-negative, sum to 1, reproduce the rest joint exactly (to solver precision), and otherwise stay
as close to uniform as possible, so that when a shape direction moves the ring the regressed
joint moves with it like the centre of that cross-section.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

from fusion_model.skeleton import JOINT_NAMES, NUM_JOINTS
from fusion_model.standin._anatomy import POINTS, REST_JOINTS, SEGMENTS

SLAB_HALF_WIDTH = 0.012
"""Metres: half thickness of the slab that picks each joint's ring of vertices."""
_CONSTRAINT_GAIN = 1e4


def _ring(vertices: np.ndarray, joint: int) -> np.ndarray:
    seg = next(s for s in SEGMENTS if s.owner == joint)  # the joint's first (main) segment
    axis = POINTS[seg.b] - POINTS[seg.a]
    axis /= np.linalg.norm(axis)
    rel = vertices - REST_JOINTS[joint]
    along = rel @ axis
    radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    for grow in (1.0, 1.5, 2.0, 3.0):  # widen only where a thin part gives too few vertices
        ring = np.flatnonzero((np.abs(along) < grow * SLAB_HALF_WIDTH) & (radial < 2.5 * grow * seg.radius))
        if len(ring) >= 12:
            return ring
    raise RuntimeError(f"stand-in regressor: too few vertices around joint {JOINT_NAMES[joint]}")


def joint_regressor(vertices: np.ndarray) -> np.ndarray:
    """``(24, V)`` regressor with ``regressor @ vertices ~= REST_JOINTS`` (rows sum to 1, >= 0)."""
    out = np.zeros((NUM_JOINTS, len(vertices)))
    for j in range(NUM_JOINTS):
        ring = _ring(vertices, j)
        n = len(ring)
        # Least squares toward uniform weights, with the joint position and the unit sum as
        # heavily weighted rows: non-negative least squares keeps it a convex combination.
        a = np.concatenate([_CONSTRAINT_GAIN * np.vstack([vertices[ring].T, np.ones((1, n))]), np.eye(n)])
        rhs = np.concatenate([_CONSTRAINT_GAIN * np.append(REST_JOINTS[j], 1.0), np.full(n, 1.0 / n)])
        w, _ = nnls(a, rhs, maxiter=50 * n)
        err = np.linalg.norm(w @ vertices[ring] - REST_JOINTS[j])
        if err > 1e-3:
            raise RuntimeError(
                f"stand-in regressor: joint {JOINT_NAMES[j]} lies {err * 1000:.1f} mm outside its ring of vertices"
            )
        out[j, ring] = w / w.sum()
    return out
