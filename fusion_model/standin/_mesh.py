"""Mesh the stand-in's signed distance field into a closed, exactly mirror-symmetric surface.

Marching cubes runs on a grid whose x = 0 plane is a grid plane, so every triangle lies on one
side of it. The x >= 0 half (the body's left) is kept and mirrored; the two halves share the
vertices on x = 0, which makes the surface closed and its mirror map exact. A few rounds of
tangential relaxation then even out marching cubes' slivers, each followed by a projection back
onto the zero level set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skimage.measure import marching_cubes

from fusion_model.standin._sdf import body_sdf, body_sdf_gradient

_BOUNDS_Y = (-1.21, 0.56)
_BOUNDS_Z = (-0.17, 0.23)
_HALF_WIDTH_X = 0.90


@dataclass(frozen=True)
class SymmetricMesh:
    """A closed triangle mesh with its vertex mirror map (metres, SMPL canonical frame)."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from outside
    mirror: np.ndarray  # (V,) int64: index of the vertex at (-x, y, z)


def _axis(lo: float, hi: float, step: float) -> np.ndarray:
    n = int(np.ceil((hi - lo) / step))
    return lo + step * np.arange(n + 1)


def _half_surface(step: float) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes triangles with x >= 0, from a grid symmetric about x = 0."""
    n_half = int(np.ceil(_HALF_WIDTH_X / step))
    xs = step * np.arange(-1, n_half + 1)  # one column at -step so x = 0 is interior to the grid
    ys = _axis(*_BOUNDS_Y, step)
    zs = _axis(*_BOUNDS_Z, step)
    grid = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    sdf = body_sdf(grid).reshape(len(xs), len(ys), len(zs))
    # Keep grid values off zero so no triangle collapses onto a grid corner.
    tiny = 1e-3 * step
    sdf = np.where(np.abs(sdf) < tiny, np.where(sdf < 0, -tiny, tiny), sdf)
    idx, faces, _, _ = marching_cubes(sdf, level=0.0, method="lewiner", allow_degenerate=False)
    # Work in float64 grid-index units (marching_cubes returns float32): column 1 is x = 0.
    idx = idx.astype(np.float64)
    idx[np.abs(idx[:, 0] - 1.0) < 1e-4, 0] = 1.0
    # Cells lie on one side of x = 0: keep the triangles of the cells with x >= 0.
    faces = faces[idx[faces, 0].max(axis=1) > 1.0]
    used = np.unique(faces)
    remap = np.full(len(idx), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    verts = step * idx[used] + np.array([xs[0], ys[0], zs[0]])
    verts[idx[used, 0] == 1.0, 0] = 0.0
    faces = remap[faces]
    if (verts[:, 0] < 0).any():
        raise RuntimeError("stand-in mesher: a kept triangle crosses x = 0")
    # Lewiner's tables already wind triangles counter-clockwise seen from outside (larger values).
    return verts, faces.astype(np.int64)


def _mirror_half(verts: np.ndarray, faces: np.ndarray) -> SymmetricMesh:
    on_plane = verts[:, 0] == 0.0
    off = np.flatnonzero(~on_plane)
    mirror_of = np.arange(len(verts), dtype=np.int64)
    mirror_of[off] = len(verts) + np.arange(len(off))
    mirrored = verts[off] * np.array([-1.0, 1.0, 1.0])
    all_verts = np.concatenate([verts, mirrored])
    mirror = np.concatenate([mirror_of, off]).astype(np.int64)
    all_faces = np.concatenate([faces, mirror_of[faces][:, ::-1]])
    return SymmetricMesh(all_verts, all_faces, mirror)


def vertex_adjacency_mean(values: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Mean of ``values (V, ...)`` over each vertex's mesh neighbours (closed mesh ``faces``)."""
    # In a closed mesh every undirected edge appears once per adjacent face, once each way.
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    acc = np.zeros_like(values)
    cnt = np.zeros(len(values))
    np.add.at(acc, edges[:, 0], values[edges[:, 1]])
    np.add.at(cnt, edges[:, 0], 1.0)
    return acc / cnt.reshape((-1,) + (1,) * (values.ndim - 1))


def _relax(mesh: SymmetricMesh, rounds: int) -> SymmetricMesh:
    v = mesh.vertices.copy()
    flip = np.array([-1.0, 1.0, 1.0])
    left = v[:, 0] >= 0.0
    for _ in range(rounds):
        g = body_sdf_gradient(v)
        n = g / np.linalg.norm(g, axis=1, keepdims=True)
        move = vertex_adjacency_mean(v, mesh.faces) - v
        v = v + 0.5 * (move - (move * n).sum(axis=1, keepdims=True) * n)
        for _ in range(2):  # Newton steps back onto the zero level set
            g = body_sdf_gradient(v)
            v = v - (body_sdf(v) / np.maximum((g * g).sum(axis=1), 1e-12))[:, None] * g
        # Restore exact symmetry: the right half is the mirror image of the left.
        v[~left] = v[mesh.mirror[~left]] * flip
        v[mesh.mirror == np.arange(len(v)), 0] = 0.0
    return SymmetricMesh(v, mesh.faces, mesh.mirror)


def mesh_body(step: float = 0.0175, relax_rounds: int = 6) -> SymmetricMesh:
    """Mesh the rest surface of :func:`body_sdf` with grid ``step`` (metres)."""
    verts, faces = _half_surface(step)
    return _relax(_mirror_half(verts, faces), relax_rounds)
