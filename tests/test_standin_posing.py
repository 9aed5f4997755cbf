"""Posing the stand-in with real SMPL poses: through smplx's LBS (an independent implementation)
and through mvfuse's own body model; the result must look like a person in that pose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from fusion_model.skeleton import JOINT_NAMES
from fusion_model.standin import standin_arrays

smplx_lbs = pytest.importorskip("smplx.lbs")

POSES = Path(__file__).resolve().parents[1].parent / "shared" / "mhr" / "example_smplx_poses.npy"
J = {n: i for i, n in enumerate(JOINT_NAMES)}
STANDING = {1, 2, 3, 4, 6, 7}  # of the 8 example poses: 0 lifts a knee high, 5 sits


@pytest.fixture(scope="module")
def standin() -> dict[str, np.ndarray]:
    return standin_arrays()


@pytest.fixture(scope="module")
def poses() -> np.ndarray:
    """``(8, 72)`` axis-angle: SMPL-compatible global orient + 21 body joints, hands at identity."""
    if not POSES.is_file():
        pytest.skip(f"reference poses not found at {POSES}")
    full = np.load(POSES).astype(np.float64)
    out = np.zeros((len(full), 72))
    out[:, :66] = full[:, :66]
    return out


def _smplx_pose(standin, pose: np.ndarray, betas: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    t = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    parents = torch.as_tensor(standin["kintree_table"][0].astype(np.int64))
    parents[0] = -1
    n = len(pose)
    betas = np.zeros((n, 10)) if betas is None else betas
    verts, joints = smplx_lbs.lbs(
        t(betas), t(pose), t(standin["v_template"]), t(standin["shapedirs"]),
        t(standin["posedirs"].reshape(-1, 207).T), t(standin["J_regressor"]), parents, t(standin["weights"]),
    )
    return verts.numpy(), joints.numpy()


@pytest.fixture(scope="module")
def posed_body_frame(standin, poses):
    """The example poses with the global orientation removed (the body's own frame, y up)."""
    local = poses.copy()
    local[:, :3] = 0.0
    return _smplx_pose(standin, local)


def _edge_stretch(standin, verts: np.ndarray) -> np.ndarray:
    v0 = standin["v_template"]
    e = trimesh.Trimesh(v0, standin["f"], process=False).edges_unique
    rest = np.linalg.norm(v0[e[:, 0]] - v0[e[:, 1]], axis=1)
    return np.linalg.norm(verts[..., e[:, 0], :] - verts[..., e[:, 1], :], axis=-1) / rest


def test_standing_poses_stand_like_a_person(posed_body_frame):
    verts, joints = posed_body_frame
    assert np.isfinite(verts).all() and np.isfinite(joints).all()
    y = joints[..., 1]
    knees, ankles = [J["left_knee"], J["right_knee"]], [J["left_ankle"], J["right_ankle"]]
    # Standing: both thighs hang down from the pelvis and both shins down from the knees.
    standing = {i for i in range(len(y)) if (y[i, J["pelvis"]] - y[i, knees] > 0.25).all()
                and (y[i, knees] - y[i, ankles] > 0.2).all()}
    assert standing == STANDING
    for i in sorted(standing):
        h = y[i]
        assert h[J["head"]] > h[J["neck"]] > h[J["spine3"]] > h[J["pelvis"]], i
        for side in ("left", "right"):
            assert h[J["pelvis"]] > h[J[f"{side}_knee"]] > h[J[f"{side}_ankle"]], (i, side)
        # The lowest vertex is a foot's, the highest the head's (or a raised hand's).
        low = verts[i][np.argmin(verts[i][:, 1])]
        assert low[1] < h[J["left_ankle"]] or low[1] < h[J["right_ankle"]]
        assert verts[i][:, 1].max() > h[J["head"]] + 0.05


def test_standing_poses_stand_upright_in_the_world(standin, poses):
    # These poses' global orientations are world-frame (z up, facing -y, see docs/conventions.md).
    verts, joints = _smplx_pose(standin, poses)
    for i in sorted(STANDING):
        z = joints[i, :, 2] - joints[i, J["pelvis"], 2]
        assert z[J["head"]] > z[J["neck"]] > 0 > z[J["left_knee"]] > z[J["left_ankle"]], i
        assert z[J["right_knee"]] > z[J["right_ankle"]], i
        assert verts[i][:, 2].max() - verts[i][:, 2].min() > 1.3, i


def test_posed_mesh_has_no_wildly_stretched_triangles(standin, posed_body_frame):
    stretch = _edge_stretch(standin, posed_body_frame[0])
    assert stretch[sorted(STANDING)].max() < 2.6
    assert stretch.max() < 3.2  # the sitting and knee-up poses bend the hips hardest
    # Shaped and posed: still finite and not torn apart.
    betas = np.tile(np.array([2.0, -1.5, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0]), (8, 1))
    local = np.zeros((8, 72))
    verts, _ = _smplx_pose(standin, local, betas)
    assert np.isfinite(verts).all()


def test_weights_are_local_under_an_elbow_bend(standin):
    """Bending the left elbow moves the forearm and hand rigidly and leaves the rest of the body alone."""
    pose = np.zeros((1, 72))
    pose[0, 3 * J["left_elbow"] + 1] = np.pi / 2  # about y: the forearm swings toward -z (back)
    verts, joints = _smplx_pose(standin, pose)
    v0, w = standin["v_template"], standin["weights"]
    forearm_chain = [J["left_elbow"], J["left_wrist"], J["left_hand"]]
    rigid = w[:, forearm_chain].sum(axis=1) > 1 - 1e-9
    still = w[:, forearm_chain].sum(axis=1) < 1e-9
    assert rigid.sum() > 200 and still.sum() > 0.8 * len(v0)
    elbow = joints[0, J["left_elbow"]]
    rot = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # 90 degrees about +y
    np.testing.assert_allclose(verts[0][rigid], (v0[rigid] - elbow) @ rot.T + elbow, atol=1e-9)
    np.testing.assert_allclose(verts[0][still], v0[still], atol=1e-12)
    assert joints[0, J["left_wrist"], 2] < elbow[2] - 0.2  # the hand went behind the body


def test_mvfuse_body_model_agrees_with_smplx(standin, poses):
    body = pytest.importorskip("fusion_model.body")
    model = body.load_body_model("standin", dtype=torch.float64)
    assert model.kind == "mvfuse-standin"
    betas = np.linspace(-2.0, 2.0, 8 * 10).reshape(8, 10)
    verts_ref, joints_ref = _smplx_pose(standin, poses, betas)
    out = model(torch.as_tensor(poses[:, :3]), torch.as_tensor(poses[:, 3:66]), torch.as_tensor(betas),
                rotation="axis_angle")
    np.testing.assert_allclose(out.joints.numpy(), joints_ref, rtol=0, atol=1e-7)
    np.testing.assert_allclose(out.vertices.numpy(), verts_ref, rtol=0, atol=1e-7)


def test_preview_renders_rest_and_posed(standin, posed_body_frame, tmp_path):
    import matplotlib.image

    from fusion_model.standin.preview import render_preview

    verts, joints = posed_body_frame
    rest_joints = standin["J_regressor"] @ standin["v_template"]
    path = render_preview(tmp_path / "p.png", [("rest", standin["v_template"], rest_joints),
                                               ("pose 2", verts[2], joints[2])], standin["f"])
    img = matplotlib.image.imread(path)
    assert img.shape[0] > 500 and img.shape[1] > 500
    skin = (np.abs(img[..., 0] - img[..., 2]) > 0.1)  # shaded skin is reddish, the background grey/white
    assert 0.03 < skin.mean() < 0.6
