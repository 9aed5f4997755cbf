"""Multi-view DLT triangulation of 2D detections into world points, weighted by confidence.

Convention:
    * ``pixels`` are distorted image coordinates as detected (OpenCV: pixel (0, 0) is the
      centre of the top-left pixel), one slice per rig camera, views first: ``(V, *, 2)``.
    * Points come back in the rig's world frame, metres.
    * Each view contributes two DLT rows built from its *undistorted, normalised*
      coordinates and its ``cam_from_world`` ``[R | t]``, scaled by the camera's mean focal
      length (so the algebraic residual is in pixels, as in the classic pixel-space DLT)
      and by the confidence. A weight of 0 (or NaN input) removes the view.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from calib.camera import Camera
from calib.rig import Rig


@dataclass(frozen=True)
class Triangulation:
    """Result of :func:`triangulate`. ``*`` is the batch shape of the input (e.g. frames, joints).

    Attributes:
        points: ``(*, 3)`` world points, metres; NaN where fewer than ``min_views`` views remained.
        reprojection_error: ``(V, *)`` distance in pixels between each detection and the
            reprojected point (with distortion); NaN for views not used.
        used: ``(V, *)`` bool, views that took part in the final estimate.
    """

    points: np.ndarray
    reprojection_error: np.ndarray
    used: np.ndarray

    @property
    def num_views(self) -> np.ndarray:
        """``(*,)`` number of views used per point."""
        return self.used.sum(axis=0)

    @property
    def mean_reprojection_error(self) -> np.ndarray:
        """``(*,)`` mean reprojection error over the views used, pixels (NaN if none)."""
        err = np.where(self.used, self.reprojection_error, np.nan)
        with np.errstate(invalid="ignore"):
            out = np.nansum(err, axis=0) / np.maximum(self.used.sum(axis=0), 1)
        return np.where(self.used.any(axis=0), out, np.nan)


def dlt(cam_from_world: np.ndarray, xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted linear triangulation from normalised image coordinates.

    Args:
        cam_from_world: ``(V, 3, 4)`` ``[R | t]`` per view.
        xy: ``(V, N, 2)`` normalised (undistorted, z = 1 plane) coordinates.
        weights: ``(V, N)`` non-negative row weights; 0 removes a view for that point.

    Returns:
        ``(N, 3)`` points in the frame the matrices map from (the world); NaN where fewer than
        two views have a positive weight or the point is at infinity.
    """
    P = np.asarray(cam_from_world, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    V, N = xy.shape[:2]
    # rows: x * P[2] - P[0], y * P[2] - P[1]  -> A: (N, 2V, 4)
    rx = xy[..., 0:1] * P[:, None, 2] - P[:, None, 0]
    ry = xy[..., 1:2] * P[:, None, 2] - P[:, None, 1]
    A = np.stack([rx, ry], axis=1) * w[:, None, :, None]          # (V, 2, N, 4)
    A = A.transpose(2, 0, 1, 3).reshape(N, 2 * V, 4)
    ok = (w > 0).sum(axis=0) >= 2
    X = np.full((N, 3), np.nan)
    if ok.any():
        # Null vector of A: last right-singular vector (Hartley & Zisserman 12.2).
        _, _, vh = np.linalg.svd(A[ok])
        h = vh[:, -1, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            pts = h[:, :3] / h[:, 3:4]
        pts[np.abs(h[:, 3]) < 1e-12] = np.nan
        X[ok] = pts
    return X


def _cameras(rig: Rig | Sequence[Camera]) -> list[Camera]:
    return list(rig.cameras if isinstance(rig, Rig) else rig)


def reproject(cameras: Sequence[Camera], points: np.ndarray) -> np.ndarray:
    """``(N, 3)`` world points -> ``(V, N, 2)`` distorted pixels in each camera (NaN stays NaN)."""
    pts = np.asarray(points, dtype=np.float64)
    out = np.full((len(cameras), pts.shape[0], 2), np.nan)
    good = np.all(np.isfinite(pts), axis=1)
    if good.any():
        for v, cam in enumerate(cameras):
            out[v, good] = cam.project(pts[good])
    return out


def triangulate(
    rig: Rig | Sequence[Camera],
    pixels: np.ndarray,
    confidence: np.ndarray | None = None,
    *,
    min_confidence: float = 0.0,
    min_views: int = 2,
    max_reprojection_error: float | None = None,
) -> Triangulation:
    """Triangulate detections seen by several cameras of a rig.

    Args:
        rig: the cameras (``V`` of them), in the order of ``pixels``' first axis.
        pixels: ``(V, *, 2)`` distorted pixel coordinates; NaN marks a missing detection.
        confidence: ``(V, *)`` detection confidences in ``[0, 1]`` used as DLT weights; ``None``
            weighs all views equally.
        min_confidence: detections with a confidence below this are ignored (Pose2Sim uses 0.3).
        min_views: fewer views than this give NaN.
        max_reprojection_error: if given (pixels), the view with the largest reprojection error
            is dropped and the point re-triangulated while that error exceeds this threshold
            and more than ``min_views`` views remain.

    Returns:
        :class:`Triangulation` with ``points`` of shape ``(*, 3)``, world frame, metres.
    """
    cams = _cameras(rig)
    px = np.asarray(pixels, dtype=np.float64)
    V = len(cams)
    if px.ndim < 2 or px.shape[0] != V or px.shape[-1] != 2:
        raise ValueError(f"pixels: expected shape [V={V}, *, 2], got {list(px.shape)}")
    if min_views < 2:
        raise ValueError(f"min_views must be at least 2, got {min_views}")
    batch = px.shape[1:-1]
    px = px.reshape(V, -1, 2)
    N = px.shape[1]
    if confidence is None:
        conf = np.ones((V, N))
    else:
        conf = np.asarray(confidence, dtype=np.float64)
        if conf.shape != (V, *batch):
            raise ValueError(f"confidence: expected shape {[V, *batch]}, got {list(conf.shape)}")
        conf = conf.reshape(V, N)
    valid = np.all(np.isfinite(px), axis=-1) & np.isfinite(conf) & (conf >= min_confidence) & (conf > 0)

    xy = np.zeros((V, N, 2))
    for v, cam in enumerate(cams):
        if valid[v].any():
            xy[v, valid[v]] = cam.undistort_points(px[v, valid[v]])
    P = np.stack([np.concatenate([c.R, c.t[:, None]], axis=1) for c in cams])
    focal = np.array([0.5 * (c.K[0, 0] + c.K[1, 1]) for c in cams])
    base_w = np.where(valid, np.nan_to_num(conf) * focal[:, None], 0.0)

    used = valid.copy()
    used[:, used.sum(axis=0) < min_views] = False
    X = dlt(P, xy, np.where(used, base_w, 0.0))
    err = _errors(cams, X, px, used)
    if max_reprojection_error is not None:
        for _ in range(V - min_views):
            score = np.where(used & np.isfinite(err), err, -np.inf)
            worst = np.argmax(score, axis=0)
            worst_err = np.take_along_axis(score, worst[None], axis=0)[0]
            redo = (worst_err > max_reprojection_error) & (used.sum(axis=0) > min_views)
            if not redo.any():
                break
            used[worst[redo], np.flatnonzero(redo)] = False
            X[redo] = dlt(P, xy[:, redo], np.where(used[:, redo], base_w[:, redo], 0.0))
            err[:, redo] = _errors(cams, X[redo], px[:, redo], used[:, redo])
    X[used.sum(axis=0) < min_views] = np.nan
    return Triangulation(X.reshape(*batch, 3), err.reshape(V, *batch), used.reshape(V, *batch))


def _errors(cams: Sequence[Camera], X: np.ndarray, px: np.ndarray, used: np.ndarray) -> np.ndarray:
    uv = reproject(cams, X)
    err = np.linalg.norm(uv - px, axis=-1)
    return np.where(used, err, np.nan)
