"""Synthetic board observations with known truth: rendered board images and rig observations.

Used by the tests and ``mvfuse bench calib``. Frames as in ``calib.board``/``calib.camera``:
``cam_from_board`` maps board-frame points (metres) into the camera frame.
"""

from __future__ import annotations

import cv2
import numpy as np

from calib.board import Board
from calib.camera import Camera
from calib.detect import Detection
from calib.rig import Rig


def render_view(board: Board, camera: Camera, R_cam_from_board: np.ndarray, t_cam_from_board: np.ndarray,
                px_per_square: int = 60) -> np.ndarray:
    """``(height, width)`` uint8 image of the board seen by a distortion-free ``camera`` (grey background)."""
    img = board.image(px_per_square)
    margin = px_per_square
    origin = margin + (px_per_square if board.kind == "chessboard" else 0)
    # Board image pixel (u, v) <-> board point: square edges lie on pixel edges, and OpenCV
    # puts pixel centres at integers, hence the half-pixel shift.
    scale = px_per_square / board.square_m
    board_from_px = np.linalg.inv(np.array([[scale, 0, origin - 0.5], [0, scale, origin - 0.5], [0, 0, 1.0]]))
    Rt = np.column_stack([np.asarray(R_cam_from_board)[:, :2], np.asarray(t_cam_from_board).reshape(3)])
    H = camera.K @ Rt @ board_from_px
    return cv2.warpPerspective(img, H, (camera.width, camera.height), flags=cv2.INTER_AREA
                               if np.linalg.norm(H[:2, :2]) < 1 else cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=128)


def look_at(center: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> tuple[np.ndarray, np.ndarray]:
    """``cam_from_world (R, t)`` of a camera at ``center`` looking at ``target`` (world z up)."""
    z = np.asarray(target, float) - np.asarray(center, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ np.asarray(center, float)


def ring_rig(n_cameras: int, radius_m: float = 2.5, height_m: float = 1.6, size: tuple[int, int] = (1280, 720),
             focal_px: float = 900.0, spread_deg: float = 360.0, rng: np.random.Generator | None = None) -> Rig:
    """``n_cameras`` cameras on an arc of ``spread_deg`` around the origin, looking at (0, 0, 1 m)."""
    rng = rng or np.random.default_rng(0)
    w, h = size
    cams = []
    step = spread_deg / (n_cameras if spread_deg >= 360 else max(n_cameras - 1, 1))
    for i in range(n_cameras):
        a = np.deg2rad(i * step + rng.uniform(-5, 5))
        c = np.array([radius_m * np.cos(a), radius_m * np.sin(a), height_m + rng.uniform(-0.2, 0.2)])
        R, t = look_at(c, np.array([0, 0, 1.0]) + rng.uniform(-0.1, 0.1, 3))
        K = np.array([[focal_px * rng.uniform(0.95, 1.05), 0, w / 2 + rng.uniform(-10, 10)],
                      [0, focal_px * rng.uniform(0.95, 1.05), h / 2 + rng.uniform(-10, 10)], [0, 0, 1]])
        dist = np.array([rng.uniform(-0.1, 0.05), rng.uniform(-0.02, 0.02), 0, 0, 0])
        cams.append(Camera(f"cam{i}", w, h, K, dist, R, t))
    return Rig(tuple(cams), "unknown")


def random_board_poses(rig: Rig, board: Board, n_frames: int, rng: np.random.Generator,
                       center: np.ndarray = np.array([0.0, 0.0, 1.0]), spread_m: float = 0.5
                       ) -> list[tuple[np.ndarray, np.ndarray]]:
    """``world_from_board (R, t)`` per frame: the board near ``center``, its printed side turned
    towards a random camera (tilted up to ~35 degrees), so neighbouring cameras co-see it."""
    w, h = board.extent_m
    mid = board.object_points.mean(axis=0) if board.kind == "chessboard" else np.array([w / 2, h / 2, 0.0])
    out = []
    for _ in range(n_frames):
        pos = center + rng.uniform(-spread_m, spread_m, 3) * np.array([1, 1, 0.6])
        cam = rig.cameras[rng.integers(len(rig))]
        # Board axes = that camera's axes (printed side towards it, z away from it), tilted.
        R_cam_like, _ = look_at(cam.center + rng.normal(0, 0.6, 3), pos)
        tilt = cv2.Rodrigues(rng.normal(0, 0.25, 3))[0]
        R_wb = R_cam_like.T @ tilt
        t_wb = pos - R_wb @ mid
        out.append((R_wb, t_wb))
    return out


def observe(rig: Rig, board: Board, world_from_board: list[tuple[np.ndarray, np.ndarray]], noise_px: float,
            rng: np.random.Generator, min_corners: int = 6, min_facing_cos: float = 0.25,
            occlude_prob: float = 0.3) -> dict[str, list[Detection]]:
    """Per camera, one ``Detection`` per frame (empty when unseen): the corners projected with
    each camera's own model, Gaussian pixel noise of ``noise_px``; corners outside the image
    are dropped, a ChArUco board is partly occluded with probability ``occlude_prob``, and
    boards seen edge-on or from behind are not detected. A chessboard is all or nothing.
    ``frame_index`` is the frame number; ``source`` names the camera and frame."""
    obj = board.object_points
    out: dict[str, list[Detection]] = {c.name: [] for c in rig}
    for f, (R_wb, t_wb) in enumerate(world_from_board):
        for cam in rig:
            R_cb, t_cb = cam.R @ R_wb, cam.R @ t_wb + cam.t
            pts_cam = obj @ R_cb.T + t_cb
            normal_cam = R_cb[:, 2]
            view = pts_cam.mean(axis=0)
            facing = float(normal_cam @ view / np.linalg.norm(view))
            keep = np.zeros(len(obj), bool)
            if facing > min_facing_cos and np.all(pts_cam[:, 2] > 0.05):
                uv = cam.project_cam(pts_cam) + rng.normal(0, noise_px, (len(obj), 2))
                keep = (uv[:, 0] >= 0) & (uv[:, 0] <= cam.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= cam.height - 1)
                if board.kind == "chessboard":
                    keep[:] = keep.all()
                elif rng.uniform() < occlude_prob:
                    # An occluder covering one side of the board (a hand, an arm).
                    cut = rng.uniform(0.3, 0.7) * obj[:, 0].max()
                    keep &= obj[:, 0] > cut if rng.uniform() < 0.5 else obj[:, 0] < cut
            if keep.sum() < min_corners:
                keep[:] = False
            ids = np.flatnonzero(keep).astype(np.int64)
            out[cam.name].append(Detection(f"{cam.name}/frame{f:04d}", (cam.width, cam.height), ids,
                                           uv[ids] if ids.size else np.zeros((0, 2)), obj[ids].copy(), f))
    return out
