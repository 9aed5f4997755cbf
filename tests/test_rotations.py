"""Rotation conversions against scipy's Rotation (an independent implementation)."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fusion_model import rotations as rot


@pytest.fixture
def rs() -> Rotation:
    return Rotation.random(200, random_state=0)


def test_axis_angle_to_matrix_matches_scipy(rs: Rotation) -> None:
    R = rot.axis_angle_to_matrix(torch.tensor(rs.as_rotvec()))
    np.testing.assert_allclose(R.numpy(), rs.as_matrix(), atol=1e-12)


def test_matrix_to_axis_angle_matches_scipy(rs: Rotation) -> None:
    v = rot.matrix_to_axis_angle(torch.tensor(rs.as_matrix()))
    np.testing.assert_allclose(v.numpy(), rs.as_rotvec(), atol=1e-9)


def test_quaternion_is_wxyz(rs: Rotation) -> None:
    q_xyzw = rs.as_quat()
    q = rot.matrix_to_quat_wxyz(torch.tensor(rs.as_matrix())).numpy()
    # q and -q are the same rotation: compare up to sign.
    sign = np.sign(np.sum(q[:, [1, 2, 3, 0]] * q_xyzw, axis=1, keepdims=True))
    np.testing.assert_allclose(q[:, [1, 2, 3, 0]] * sign, q_xyzw, atol=1e-9)
    assert np.all(q[:, 0] >= 0)
    R = rot.quat_wxyz_to_matrix(torch.tensor(q_xyzw[:, [3, 0, 1, 2]]))
    np.testing.assert_allclose(R.numpy(), rs.as_matrix(), atol=1e-12)


def test_axis_angle_quaternion_round_trip(rs: Rotation) -> None:
    v = torch.tensor(rs.as_rotvec())
    back = rot.quat_wxyz_to_axis_angle(rot.axis_angle_to_quat_wxyz(v))
    np.testing.assert_allclose(back.numpy(), v.numpy(), atol=1e-9)
    q = rot.axis_angle_to_quat_wxyz(v)
    np.testing.assert_allclose(rot.quat_xyzw_to_wxyz(rot.quat_wxyz_to_xyzw(q)).numpy(), q.numpy())


def test_rot6d_is_first_two_columns_and_round_trips(rs: Rotation) -> None:
    M = torch.tensor(rs.as_matrix())
    r6 = rot.matrix_to_rot6d(M)
    np.testing.assert_allclose(r6[:, :3].numpy(), rs.as_matrix()[:, :, 0])
    np.testing.assert_allclose(r6[:, 3:].numpy(), rs.as_matrix()[:, :, 1])
    np.testing.assert_allclose(rot.rot6d_to_matrix(r6).numpy(), rs.as_matrix(), atol=1e-12)


def test_rot6d_gram_schmidt_of_noisy_input_is_a_rotation() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(50, 6, generator=g, dtype=torch.float64)
    R = rot.rot6d_to_matrix(x)
    np.testing.assert_allclose((R @ R.transpose(-1, -2)).numpy(), np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(torch.linalg.det(R).numpy(), 1.0, atol=1e-12)
    # Gram-Schmidt keeps the direction of the first vector.
    a1 = x[:, :3] / x[:, :3].norm(dim=1, keepdim=True)
    np.testing.assert_allclose(R[:, :, 0].numpy(), a1.numpy(), atol=1e-12)


def test_any_leading_batch_shape_and_gradients() -> None:
    v = torch.randn(2, 5, 7, 3, dtype=torch.float64, requires_grad=True)
    assert rot.axis_angle_to_matrix(v).shape == (2, 5, 7, 3, 3)
    x = torch.randn(4, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rot.rot6d_to_matrix, (x,))


def test_geodesic_angle_matches_scipy(rs: Rotation) -> None:
    other = Rotation.random(200, random_state=1)
    ang = rot.geodesic_angle(torch.tensor(rs.as_matrix()), torch.tensor(other.as_matrix()))
    np.testing.assert_allclose(ang.numpy(), (rs.inv() * other).magnitude(), atol=1e-7)


def test_rotation_exp_matches_roma_and_the_small_angle_limit():
    import roma

    from fusion_model.rotations import rotation_exp

    g = torch.Generator().manual_seed(3)
    w = torch.randn(4000, 3, generator=g, dtype=torch.float64)
    w = w / w.norm(dim=-1, keepdim=True) * torch.rand(4000, 1, generator=g, dtype=torch.float64) * 3.1
    w[:20] *= 1e-7                                    # below the series threshold
    assert torch.allclose(rotation_exp(w), roma.rotvec_to_rotmat(w), atol=1e-12)
    assert torch.allclose(rotation_exp(w.float()), roma.rotvec_to_rotmat(w.float()), atol=1e-6)


def test_rotation_log_matches_roma_near_zero_and_half_turns():
    import roma

    from fusion_model.rotations import rotation_exp, rotation_log

    g = torch.Generator().manual_seed(4)
    axis = torch.nn.functional.normalize(torch.randn(3000, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = torch.rand(3000, 1, generator=g, dtype=torch.float64) * torch.pi
    angle[:100] *= 1e-7                                         # below the series threshold
    angle[100:300] = torch.pi - angle[100:300] * 1e-5           # within 1e-5 rad of a half turn
    angle[300:400] = torch.pi / 2 + (angle[300:400] - 1.5) * 1e-3   # either side of the branch at 90 deg
    w = axis * angle
    for dt, tol in ((torch.float64, 1e-10), (torch.float32, 2e-6)):
        R = roma.rotvec_to_rotmat(w).to(dt)
        out = rotation_log(R)
        # At a half turn +axis and -axis are the same rotation: compare the rotations there.
        assert torch.allclose(rotation_exp(out.double()), R.double(), atol=tol)
        assert torch.allclose(out[300:], roma.rotmat_to_rotvec(R)[300:], atol=tol)
        assert torch.allclose(out.norm(dim=-1), angle[:, 0].to(dt), atol=10 * tol)
