"""SMPL canonical frame vs world frame: closed-form checks of docs/conventions.md."""

import numpy as np
import torch

from fusion_model.frames import WORLD_FROM_SMPL_NP, smpl_to_world_orient, world_to_smpl_orient


def test_world_from_smpl_is_a_rotation_taking_y_up_to_z_up() -> None:
    R = WORLD_FROM_SMPL_NP
    np.testing.assert_allclose(R @ R.T, np.eye(3))
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1])  # SMPL up -> world up
    np.testing.assert_allclose(R @ [0, 0, 1], [0, -1, 0])  # SMPL facing +z -> world -y
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0])  # body's left stays +x


def test_orientation_conversions_invert_each_other() -> None:
    from scipy.spatial.transform import Rotation
    R = torch.tensor(Rotation.random(10, random_state=3).as_matrix())
    np.testing.assert_allclose(world_to_smpl_orient(smpl_to_world_orient(R)).numpy(), R.numpy(), atol=1e-12)
