"""Fix a rig's world frame: z up (gravity along -z), metres (docs/conventions.md).

Three ways, each returning a new :class:`calib.rig.Rig` with ``world_origin`` set:

* :func:`world_from_floor_board` -- a calibration board lying flat on the floor, seen by
  one camera: origin at the board's origin (its outer top-left corner, OpenCV's board
  frame), x along the board's x, floor at z = 0 (``"floor"``).
* :func:`world_from_gravity` -- per-camera gravity vectors (IMU, e.g. RealSense), averaged
  robustly over the cameras: z = -gravity, x = camera 0's viewing direction on the floor
  plane, origin at camera 0's centre (``"gravity"``).
* :func:`world_from_camera` -- one camera's frame: levelled with its gravity if it has one
  (as above, ``"gravity"``), else exactly the camera frame -- x right, **y down**, z forward,
  so *not* z up (``"camera0"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.camera import CalibrationError
from calib.rig import Rig

# World from board for a board whose z (into the board, OpenCV) points down into the floor:
# a half turn about x, so x stays, y and z flip.
_WORLD_FROM_BOARD_Z_DOWN = np.diag([1.0, -1.0, -1.0])


def _as_rotation(R_or_rvec: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(R_or_rvec, dtype=np.float64)
    if a.size == 3:
        return cv2.Rodrigues(a.reshape(3, 1))[0]
    if a.shape != (3, 3):
        raise CalibrationError(f"{what}: expected a 3x3 rotation or a Rodrigues vector, got shape {list(a.shape)}")
    return a


def world_from_floor_board(rig: Rig, camera: int | str, R_cam_from_board: np.ndarray,
                           t_cam_from_board: np.ndarray) -> Rig:
    """World frame from a board lying on the floor, given its pose in one camera.

    Args:
        rig: the rig, in any world frame.
        camera: index or name of the camera that saw the board.
        R_cam_from_board: ``(3, 3)`` rotation or ``(3,)`` Rodrigues vector (``cv2.solvePnP``'s
            rvec), board -> camera. Board frame (OpenCV): origin at the outer top-left corner,
            x right, y down, z into the board.
        t_cam_from_board: ``(3,)`` translation, board -> camera, metres.

    Returns:
        The rig in the floor world: origin at the board origin, x along the board's x, z up,
        floor (the board plane) at z = 0; ``world_origin = "floor"``. A board lying face up
        has its z pointing down into the floor, which is the usual case; a pose whose z
        points up (the camera on the board's +z side, e.g. a flipped detection) is handled
        too, keeping z up. ``metadata["board_z"]`` says which (``"down"``/``"up"``).
    """
    cam = rig[camera]
    R_cb = _as_rotation(R_cam_from_board, "R_cam_from_board")
    t_cb = np.asarray(t_cam_from_board, dtype=np.float64).reshape(3)
    # board_from_world = board_from_cam @ cam_from_world
    R_bw = R_cb.T @ cam.R
    t_bw = R_cb.T @ (cam.t - t_cb)
    centre_in_board = -R_cb.T @ t_cb
    if centre_in_board[2] < 0:  # camera on the -z side: the board's z points into the floor
        R_wb, side = _WORLD_FROM_BOARD_Z_DOWN, "down"
    else:
        R_wb, side = np.eye(3), "up"
    out = rig.transformed(R_wb @ R_bw, R_wb @ t_bw, "floor")
    return Rig(out.cameras, "floor", {**out.metadata, "board_z": side, "world_camera": cam.name})


@dataclass(frozen=True)
class GravityEstimate:
    """Gravity from several cameras' IMUs, in the rig's current world frame.

    Attributes:
        down_world: ``(3,)`` unit vector, the robust average direction of gravity (down).
        angles_deg: ``(N,)`` angle between each camera's gravity and ``down_world``, degrees
            (NaN for cameras without gravity).
        cameras: names of the cameras, in rig order.
    """

    down_world: np.ndarray
    angles_deg: np.ndarray
    cameras: tuple[str, ...]

    @property
    def disagreement_deg(self) -> float:
        """Largest angle of a camera's gravity from the average, degrees."""
        return float(np.nanmax(self.angles_deg))


def estimate_gravity(rig: Rig) -> GravityEstimate:
    """Average the cameras' gravity vectors in the world frame, robust to one bad IMU.

    Each ``gravity_cam`` is rotated into the world (``R^T g``); the average is the
    geometric median of the unit vectors (Weiszfeld's iteration), renormalised, so a single
    camera with a wrong pose or IMU pulls it far less than a plain mean would.
    """
    have = [i for i, c in enumerate(rig.cameras) if c.gravity_cam is not None]
    if not have:
        raise CalibrationError(f"no camera of the rig has a gravity vector (cameras: {rig.names})")
    g = np.stack([rig.cameras[i].R.T @ rig.cameras[i].gravity_cam for i in have])
    m = g.mean(axis=0)
    for _ in range(100):
        d = np.maximum(np.linalg.norm(g - m, axis=1), 1e-12)
        new = (g / d[:, None]).sum(axis=0) / (1.0 / d).sum()
        if np.linalg.norm(new - m) < 1e-14:
            m = new
            break
        m = new
    n = np.linalg.norm(m)
    if n < 1e-9:
        raise CalibrationError(f"the cameras' gravity vectors cancel out (cameras {[rig.names[i] for i in have]})")
    down = m / n
    angles = np.full(len(rig), np.nan)
    angles[have] = np.degrees(np.arccos(np.clip(g @ down, -1.0, 1.0)))
    return GravityEstimate(down, angles, tuple(rig.names))


def _level_rotation(down_world: np.ndarray, forward_world: np.ndarray, fallback_world: np.ndarray) -> np.ndarray:
    """``new_from_world`` with z = -down and x = ``forward`` projected on the horizontal plane."""
    z = -down_world / np.linalg.norm(down_world)
    for f in (forward_world, fallback_world):
        x = f - (f @ z) * z
        if np.linalg.norm(x) > 1e-6:
            break
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: new axes expressed in the old world


def world_from_gravity(rig: Rig, camera: int | str = 0, *, max_disagreement_deg: float | None = None) -> Rig:
    """Level the rig with the cameras' gravity vectors (z = -gravity).

    Args:
        rig: the rig, in any world frame; cameras without ``gravity_cam`` are fine as long as
            one camera has it.
        camera: the camera whose centre becomes the origin and whose viewing direction,
            projected on the floor plane, becomes +x (its image "up" if it looks straight down).
        max_disagreement_deg: raise if a camera's gravity is further than this from the average
            (a loose IMU or a wrong pose).

    Returns:
        The rig with ``world_origin = "gravity"`` (the height of the origin is camera
        ``camera``'s height, the floor is not known); ``metadata["gravity_disagreement_deg"]``
        holds the largest per-camera angle from the average.
    """
    est = estimate_gravity(rig)
    if max_disagreement_deg is not None and est.disagreement_deg > max_disagreement_deg:
        worst = est.cameras[int(np.nanargmax(est.angles_deg))]
        raise CalibrationError(
            f"camera '{worst}' gravity is {est.disagreement_deg:.2f} deg from the rig average "
            f"(limit {max_disagreement_deg} deg); per camera: "
            + ", ".join(f"{n}={a:.2f}" for n, a in zip(est.cameras, est.angles_deg))
        )
    ref = rig[camera]
    R_nw = _level_rotation(est.down_world, ref.viewing_direction, -ref.R[1])
    out = rig.transformed(R_nw, -R_nw @ ref.center, "gravity")
    meta = {**out.metadata, "gravity_disagreement_deg": f"{est.disagreement_deg:.3f}", "world_camera": ref.name}
    return Rig(out.cameras, "gravity", meta)


def world_from_camera(rig: Rig, camera: int | str = 0) -> Rig:
    """World = one camera's frame, levelled with its own gravity if it has one.

    With ``gravity_cam``: origin at the camera centre, z = -gravity, x = the viewing direction
    on the floor plane (``world_origin = "gravity"``). Without: the camera frame itself,
    x right, y down, z forward (``world_origin = "camera0"``; z is *not* up).
    """
    ref = rig[camera]
    if ref.gravity_cam is not None:
        R_nw = _level_rotation(ref.R.T @ ref.gravity_cam, ref.viewing_direction, -ref.R[1])
        out = rig.transformed(R_nw, -R_nw @ ref.center, "gravity")
    else:
        out = rig.transformed(ref.R, ref.t, "camera0")
    return Rig(out.cameras, out.world_origin, {**out.metadata, "world_camera": ref.name})
