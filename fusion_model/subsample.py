"""Deterministic vertex subsets for the fusion network's input.

The network reads a fixed subset of the body model's vertices (e.g. 1500 of
6890), the same for every view and frame; the subset is stored with the
checkpoint that was trained on it. :func:`surface_subsample` spreads most of the
subset evenly over the surface by farthest point sampling, and spends a share
of it on the feet and ankles, where the few vertices that settle ground
contact and foot orientation would otherwise get only a handful of samples
(Fast SAM 3D Body samples its input the same way).

Plain arrays in, int64 indices out: no knowledge of files or captures.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from fusion_model._checks import check_finite, check_shape

#: SMPL joints whose skinning weight marks a foot vertex: left/right ankle and foot.
FOOT_JOINTS: tuple[int, ...] = (7, 8, 10, 11)


def farthest_point_sampling(points: np.ndarray, n: int, start: int, initial: np.ndarray | None = None) -> np.ndarray:
    """Indices of ``n`` points of ``points`` ``[M, 3]``, each the farthest from those chosen before.

    Args:
        points: ``[M, 3]`` positions (any unit).
        n: how many to choose (at most M).
        start: index of the first point, used only when ``initial`` is ``None``.
        initial: ``[M]`` distances to points already chosen elsewhere; sampling continues from them.

    Returns:
        ``[n]`` int64 indices into ``points``, in the order chosen (every prefix is itself a
        roughly even subset).
    """
    M = len(points)
    if not 0 <= n <= M:
        raise ValueError(f"cannot choose {n} of {M} points")
    out = np.empty(n, np.int64)
    dist = np.full(M, np.inf) if initial is None else np.asarray(initial, dtype=np.float64).copy()
    for i in range(n):
        # ties (e.g. all-inf at the start) go to the lowest index: deterministic
        nxt = int(start) if (i == 0 and initial is None) else int(np.argmax(dist))
        out[i] = nxt
        d = np.einsum("ij,ij->i", points - points[nxt], points - points[nxt])
        np.minimum(dist, d, out=dist)
    return out


def surface_subsample(
    vertices: np.ndarray,
    faces: np.ndarray | None,
    weights: np.ndarray | None = None,
    n: int = 1500,
    foot_fraction: float = 0.15,
    seed: int = 0,
    foot_joints: Sequence[int] = FOOT_JOINTS,
    foot_threshold: float = 0.5,
) -> np.ndarray:
    """A deterministic set of ``n`` vertex indices: even over the surface, denser on the feet.

    Args:
        vertices: ``[V, 3]`` rest-pose vertices (metres; any frame).
        faces: ``[F, 3]`` triangles; vertices no face uses are never chosen. ``None``: all vertices.
        weights: ``[V, J]`` skinning weights (SMPL order, J >= 12), or ``None`` for no foot share.
        n: how many vertices to choose.
        foot_fraction: share of ``n`` reserved for foot vertices (0 for a purely even set).
        seed: picks the first foot (or surface) vertex; the rest follows deterministically.
        foot_joints: joints whose summed weight marks a foot vertex (ankles and feet).
        foot_threshold: summed weight at or above which a vertex counts as foot.

    Returns:
        ``[n]`` int64 unique indices into ``vertices``: first the foot share, then the rest
        in farthest-point order (which continues from the foot samples, so no region gets
        sampled twice).

    Raises:
        ValueError: wrong shapes, non-finite vertices, indices out of range, or ``n`` larger
            than the number of surface vertices.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    check_shape(vertices, ["V", 3], "vertices")
    check_finite(vertices, "vertices")
    V = len(vertices)
    on_surface = np.ones(V, bool)
    if faces is not None:
        faces = np.asarray(faces)
        check_shape(faces, ["F", 3], "faces")
        if faces.size and (faces.min() < 0 or faces.max() >= V):
            raise ValueError(f"faces: vertex index out of range [0, {V}): min {faces.min()}, max {faces.max()}")
        on_surface = np.zeros(V, bool)
        on_surface[faces.ravel()] = True
    surface = np.flatnonzero(on_surface)
    if not 0 < n <= len(surface):
        raise ValueError(f"n = {n}: must be between 1 and the {len(surface)} surface vertices")
    if not 0.0 <= foot_fraction < 1.0:
        raise ValueError(f"foot_fraction must be in [0, 1), got {foot_fraction}")
    rng = np.random.default_rng(seed)
    points = vertices[surface]

    foot_local = np.zeros(0, np.int64)
    if weights is not None and foot_fraction > 0:
        weights = np.asarray(weights, dtype=np.float64)
        check_shape(weights, [V, "J"], "weights")
        if max(foot_joints) >= weights.shape[1]:
            raise ValueError(f"weights: {weights.shape[1]} joints, foot joints {list(foot_joints)} need more")
        is_foot = weights[surface][:, list(foot_joints)].sum(1) >= foot_threshold
        foot_idx = np.flatnonzero(is_foot)
        n_foot = min(int(round(n * foot_fraction)), len(foot_idx))
        if n_foot:
            start = int(rng.integers(len(foot_idx)))
            foot_local = foot_idx[farthest_point_sampling(points[foot_idx], n_foot, start)]

    if len(foot_local):
        dist = cKDTree(points[foot_local]).query(points)[0] ** 2  # squared, like farthest_point_sampling
        rest = farthest_point_sampling(points, n - len(foot_local), 0, initial=dist)
    else:
        rest = farthest_point_sampling(points, n, int(rng.integers(len(points))))
    chosen = surface[np.concatenate([foot_local, rest])]
    if len(np.unique(chosen)) != n:  # only if the mesh has duplicate vertices at one position
        raise ValueError("vertices: duplicate positions left too few distinct vertices to choose from")
    return chosen.astype(np.int64)


def coverage_radius(vertices: np.ndarray, indices: np.ndarray, among: np.ndarray | None = None) -> float:
    """Largest distance from a vertex (of ``among``, default all) to its nearest chosen vertex (vertex units)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    query = vertices if among is None else vertices[np.asarray(among)]
    return float(cKDTree(vertices[np.asarray(indices)]).query(query)[0].max())
