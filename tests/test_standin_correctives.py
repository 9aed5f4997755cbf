"""The stand-in's pose correctives: local, mirror symmetric, and closer to dual-quaternion
skinning (an independent implementation here) than plain linear blend skinning is."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fusion_model.skeleton import JOINT_NAMES, MIRROR
from fusion_model.standin import standin_arrays

smplx_lbs = pytest.importorskip("smplx.lbs")
J = {n: i for i, n in enumerate(JOINT_NAMES)}


@pytest.fixture(scope="module")
def standin() -> dict[str, np.ndarray]:
    return standin_arrays()


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(x, dtype=torch.float64)


def _parents(standin) -> torch.Tensor:
    p = torch.as_tensor(standin["kintree_table"][0].astype(np.int64))
    p[0] = -1
    return p


def _lbs(standin, pose: np.ndarray, correctives: bool = True) -> np.ndarray:
    posedirs = standin["posedirs"] if correctives else np.zeros_like(standin["posedirs"])
    verts, _ = smplx_lbs.lbs(
        torch.zeros(len(pose), 10, dtype=torch.float64), _t(pose), _t(standin["v_template"]),
        _t(standin["shapedirs"]), _t(posedirs.reshape(-1, 207).T), _t(standin["J_regressor"]),
        _parents(standin), _t(standin["weights"]),
    )
    return verts.numpy()


def _dqs(standin, pose: np.ndarray) -> np.ndarray:
    """Dual-quaternion skinning (Kavan et al. 2008) of the rest mesh, written out independently."""
    rot = Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix()
    joints = standin["J_regressor"] @ standin["v_template"]
    _, transforms = smplx_lbs.batch_rigid_transform(_t(rot[None]), _t(joints[None]), _parents(standin))
    a = transforms[0].numpy()  # (24, 4, 4): rest -> posed, per joint
    q = Rotation.from_matrix(a[:, :3, :3]).as_quat()  # xyzw
    q[q[:, 3] < 0] *= -1
    t = a[:, :3, 3]
    # dual part d = 0.5 * (0, t) * q, as (xyz, w)
    dv = 0.5 * (q[:, 3:4] * t + np.cross(t, q[:, :3]))
    dw = -0.5 * (t * q[:, :3]).sum(axis=1)
    w = standin["weights"]
    bv, bw, cv, cw = w @ q[:, :3], w @ q[:, 3], w @ dv, w @ dw
    n = np.sqrt(bw**2 + (bv**2).sum(axis=1))
    bv, bw, cv, cw = bv / n[:, None], bw / n, cv / n[:, None], cw / n
    v = standin["v_template"]
    trans = 2 * (bw[:, None] * cv - cw[:, None] * bv + np.cross(bv, cv))
    return v + 2 * np.cross(bv, np.cross(bv, v) + bw[:, None] * v) + trans


@pytest.mark.parametrize("joint, rotvec", [
    ("left_elbow", (0.0, 1.1, 0.3)),  # a bend, between the fitted angles and axes
    ("left_elbow", (1.2, 0.0, 0.0)),  # a forearm twist
    ("right_knee", (1.3, 0.1, 0.0)),
    ("left_ankle", (0.6, 0.2, 0.2)),
    ("right_wrist", (0.9, 0.3, 0.0)),
])
def test_correctives_move_lbs_toward_dqs(standin, joint, rotvec):
    pose = np.zeros((1, 72))
    pose[0, 3 * J[joint]: 3 * J[joint] + 3] = rotvec
    target = _dqs(standin, pose[0])
    plain = np.linalg.norm(_lbs(standin, pose, correctives=False)[0] - target, axis=1)
    fixed = np.linalg.norm(_lbs(standin, pose)[0] - target, axis=1)
    assert plain.max() > 0.002  # the pose really does make LBS and DQS differ (metres)
    assert fixed.max() < 0.6 * plain.max()
    assert np.sqrt((fixed**2).mean()) < 0.55 * np.sqrt((plain**2).mean())


def test_correctives_are_local(standin):
    pd = standin["posedirs"].reshape(len(standin["v_template"]), 3, 23, 9)
    v = standin["v_template"]
    joints = standin["J_regressor"] @ v
    for name in ("left_elbow", "right_knee", "left_ankle", "left_hand"):
        moved = np.abs(pd[:, :, J[name] - 1]).max(axis=(1, 2)) > 0
        assert moved.any(), name
        assert np.linalg.norm(v[moved] - joints[J[name]], axis=1).max() < 0.35, name
    for name in ("left_hip", "right_shoulder", "spine2", "neck"):  # documented: plain LBS there
        assert not pd[:, :, J[name] - 1].any(), name


def test_mirror_pose_gives_mirror_mesh(standin):
    """Posing the mirror image of a pose gives the mirror image of the posed mesh (weights, joints
    and correctives are all symmetric)."""
    from scipy.spatial import cKDTree

    v = standin["v_template"]
    _, mirror = cKDTree(v).query(v * [-1, 1, 1])
    rng = np.random.default_rng(7)
    pose = np.zeros((1, 72))
    pose[0, 3:66] = rng.normal(scale=0.4, size=63)
    mirrored = np.zeros_like(pose)
    aa = pose.reshape(24, 3)
    mirrored.reshape(24, 3)[list(MIRROR)] = aa * [1, -1, -1]  # x -> -x reflects rotations so
    posed, posed_m = _lbs(standin, pose)[0], _lbs(standin, mirrored)[0]
    np.testing.assert_allclose(posed_m[mirror] * [-1, 1, 1], posed, rtol=0, atol=1e-7)
