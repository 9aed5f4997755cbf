"""World frames from a floor board, from IMU gravity and from one camera."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib import Camera, CalibrationError, Rig, estimate_gravity, world_from_camera, world_from_floor_board, world_from_gravity
from test_rig_io import assert_rigs_close, random_rig

# The board on the floor: x along world x, y along -world y, z (into the board) down into the floor.
WORLD_FROM_BOARD = np.diag([1.0, -1.0, -1.0])


def _scrambled(rig: Rig, seed: int = 0) -> Rig:
    """The same rig in an arbitrary world frame (random rotation and offset)."""
    rng = np.random.default_rng(seed)
    return rig.transformed(Rotation.random(random_state=seed).as_matrix(), rng.uniform(-3, 3, 3), "unknown")


def test_floor_board_pose_from_solvepnp_recovers_the_world() -> None:
    true = random_rig(4, seed=21)
    # 7x5 inner corners, 6 cm squares, board origin at the outer corner (one square in).
    ij = np.stack(np.meshgrid(np.arange(1, 8), np.arange(1, 6)), -1).reshape(-1, 2)
    board_pts = np.concatenate([ij * 0.06, np.zeros((len(ij), 1))], axis=1)
    cam = true[1]
    corners = cam.project(board_pts @ WORLD_FROM_BOARD.T)     # board points in the true world
    ok, rvec, tvec = cv2.solvePnP(board_pts, corners, cam.K, cam.dist, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    got = world_from_floor_board(_scrambled(true), 1, rvec.ravel(), tvec.ravel())
    assert got.world_origin == "floor" and got.metadata["board_z"] == "down"
    assert_rigs_close(true, got, 1e-6)
    assert np.all(got.centers[:, 2] > 0.9)  # cameras above the floor (z = 0)


def test_floor_board_with_z_pointing_up_keeps_z_up() -> None:
    true = random_rig(3, seed=22)
    c = true[0]
    # a board frame whose z points up out of the floor is the world frame itself here
    got = world_from_floor_board(_scrambled(true, 3), 0, c.R, c.t)
    assert got.metadata["board_z"] == "up"
    assert_rigs_close(true, got, 1e-9)
    # the usual pose (z down into the floor) of a board lying along the same axes: same world
    usual = world_from_floor_board(_scrambled(true, 3), 0, c.R @ WORLD_FROM_BOARD, c.t)
    assert usual.metadata["board_z"] == "down"
    assert_rigs_close(true, usual, 1e-9)


def test_gravity_world_is_z_up_with_camera0_at_origin() -> None:
    true = random_rig(4, seed=23)          # gravity_cam = R @ [0, 0, -1]
    got = world_from_gravity(_scrambled(true, 5))
    for c in got:
        np.testing.assert_allclose(c.R.T @ c.gravity_cam, [0, 0, -1], atol=1e-9)
    np.testing.assert_allclose(got[0].center, 0, atol=1e-9)
    fwd = got[0].viewing_direction
    assert abs(fwd[1]) < 1e-9 and fwd[0] > 0
    # Same relative geometry: heights above camera 0 and distances are preserved.
    np.testing.assert_allclose(got.centers[:, 2], true.centers[:, 2] - true.centers[0, 2], atol=1e-9)
    assert got.world_origin == "gravity" and float(got.metadata["gravity_disagreement_deg"]) < 1e-6


def _with_gravity(rig: Rig, gravities: list[np.ndarray]) -> Rig:
    return Rig(tuple(Camera(c.name, c.width, c.height, c.K, c.dist, c.R, c.t, c.model, c.serial, g)
                     for c, g in zip(rig, gravities)), rig.world_origin)


def test_gravity_average_is_robust_and_reports_disagreement() -> None:
    true = random_rig(5, seed=24)
    rng = np.random.default_rng(0)
    gs = []
    for i, c in enumerate(true):
        tilt = 10.0 if i == 3 else 0.3                       # camera 3's IMU is 10 deg off
        axis = np.cross(c.gravity_cam, rng.normal(size=3)); axis /= np.linalg.norm(axis)
        gs.append(Rotation.from_rotvec(np.radians(tilt) * axis).apply(np.array(c.gravity_cam)))
    rig = _with_gravity(true, gs)
    est = estimate_gravity(rig)
    err = np.degrees(np.arccos(est.down_world @ [0, 0, -1]))
    plain = np.mean([c.R.T @ c.gravity_cam for c in rig], axis=0)
    plain_err = np.degrees(np.arccos(plain / np.linalg.norm(plain) @ [0, 0, -1]))
    assert err < 0.5 < plain_err + 0.5 and err < plain_err
    assert int(np.nanargmax(est.angles_deg)) == 3 and 9.0 < est.disagreement_deg < 11.0
    with pytest.raises(CalibrationError, match=r"camera 'cam3' gravity is .* deg from the rig average \(limit 2"):
        world_from_gravity(rig, max_disagreement_deg=2.0)


def test_gravity_needs_at_least_one_camera() -> None:
    with pytest.raises(CalibrationError, match="no camera of the rig has a gravity vector"):
        world_from_gravity(random_rig(2, gravity=False))


def test_world_from_camera_with_and_without_gravity() -> None:
    true = random_rig(3, seed=25, gravity=False)
    got = world_from_camera(_scrambled(true), 1)
    np.testing.assert_allclose(got[1].R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(got[1].t, 0, atol=1e-12)
    assert got.world_origin == "camera0"
    R, t = true.relative_pose(1, 2)
    np.testing.assert_allclose(got[2].R, R, atol=1e-12)
    np.testing.assert_allclose(got[2].t, t, atol=1e-12)
    levelled = world_from_camera(_scrambled(random_rig(3, seed=25)), 1)
    assert levelled.world_origin == "gravity"
    for c in levelled:
        np.testing.assert_allclose(c.R.T @ c.gravity_cam, [0, 0, -1], atol=1e-9)


def test_floor_and_gravity_agree_when_both_are_right() -> None:
    true = random_rig(3, seed=26)
    c = true[2]
    floor = world_from_floor_board(_scrambled(true, 9), 2, c.R @ WORLD_FROM_BOARD, c.t)
    np.testing.assert_allclose(estimate_gravity(floor).down_world, [0, 0, -1], atol=1e-9)
