"""Render a body mesh to a PNG (front and side views) with matplotlib, for looking at it.

Orthographic, flat-shaded, painter's algorithm with back faces culled. Works for any mesh in
SMPL's canonical frame (y up, facing +z) or, with ``up="z"``, the world frame (z up, facing -y).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

# Views: (name, image-right axis, image-up axis, towards-viewer axis), SMPL canonical frame.
_VIEWS = {
    "front": (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])),
    "side": (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]), np.array([-1.0, 0.0, 0.0])),
}
_LIGHT = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])


def _draw(ax, vertices: np.ndarray, faces: np.ndarray, view: str, joints: np.ndarray | None) -> None:
    from matplotlib.collections import PolyCollection

    right, up, toward = _VIEWS[view]
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    visible = normals @ toward > 0.0
    tri, normals = tri[visible], normals[visible]
    order = np.argsort(tri.mean(axis=1) @ toward)  # far to near
    tri, normals = tri[order], normals[order]
    light = right * _LIGHT[0] + up * _LIGHT[1] + toward * _LIGHT[2]
    shade = 0.25 + 0.75 * np.clip(normals @ light, 0.0, 1.0)
    colour = np.array([0.85, 0.72, 0.62])[None, :] * shade[:, None]
    xy = np.stack([tri @ right, tri @ up], axis=-1)
    ax.add_collection(PolyCollection(xy, facecolors=colour, edgecolors=colour, linewidths=0.1))
    if joints is not None:
        ax.plot(joints @ right, joints @ up, "o", color="tab:blue", markersize=2.5)
    pts = vertices @ np.stack([right, up], axis=1)
    ax.set_xlim(pts[:, 0].min() - 0.05, pts[:, 0].max() + 0.05)
    ax.set_ylim(pts[:, 1].min() - 0.05, pts[:, 1].max() + 0.05)
    ax.set_aspect("equal")
    ax.set_title(view, fontsize=9)
    ax.tick_params(labelsize=6)


def render_preview(
    path: str | Path,
    meshes: Sequence[tuple[str, np.ndarray, np.ndarray | None]],
    faces: np.ndarray,
    views: Sequence[str] = ("front", "side"),
) -> Path:
    """Render each ``(label, vertices (V, 3), joints (J, 3) or None)`` in each view to ``path`` (PNG).

    Vertices and joints in metres, SMPL canonical frame; ``faces (F, 3)`` shared by all meshes.
    Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(meshes), len(views), figsize=(4.0 * len(views), 4.0 * len(meshes)),
                             squeeze=False)
    for row, (label, verts, joints) in enumerate(meshes):
        for col, view in enumerate(views):
            _draw(axes[row, col], np.asarray(verts, dtype=np.float64), np.asarray(faces), view,
                  None if joints is None else np.asarray(joints, dtype=np.float64))
        axes[row, 0].set_ylabel(label, fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
