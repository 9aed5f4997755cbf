"""The procedural motion library: every kind valid, limits hold the real example poses."""

import numpy as np
import pytest
from _fusion_helpers import SHARED
from scipy.spatial.transform import Rotation

from fusion_model.synth.motions import JOINT_LIMITS, KINDS, make_motion, sample_poses


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_kind_makes_a_finite_smooth_clip(kind):
    m = make_motion(kind, 40, np.random.default_rng(0))
    assert m.body_pose.shape == (40, 21, 3) and np.isfinite(m.body_pose).all()
    # Consecutive frames of a 30 fps clip move each joint by well under 0.5 rad.
    step = np.linalg.norm(np.diff(m.body_pose, axis=0), axis=-1).max()
    assert step < 0.5, step
    assert np.linalg.norm(m.body_pose, axis=-1).max() < np.pi


def test_walk_moves_and_other_kinds_stay():
    rng = np.random.default_rng(1)
    assert np.linalg.norm(make_motion("walk", 60, rng).root_path[-1]) > 0.5
    assert np.allclose(make_motion("squat", 60, rng).root_path, 0)


def test_knees_bend_forward_in_squats():
    m = make_motion("squat", 60, np.random.default_rng(2))
    E = Rotation.from_rotvec(m.body_pose[:, 3]).as_euler("XYZ")   # left knee
    assert E[:, 0].max() > np.radians(30) and E[:, 0].min() > -np.radians(15)


def test_sample_poses_mixes_kinds():
    pose, root = sample_poses(200, np.random.default_rng(3))
    assert pose.shape == (200, 21, 3) and root.shape == (200, 3)
    assert len(np.unique(pose.round(3), axis=0)) == 200


def test_unknown_kind_is_a_clear_error():
    with pytest.raises(ValueError, match="motion kind"):
        make_motion("moonwalk", 10, np.random.default_rng(0))


def test_joint_limits_hold_the_real_example_poses():
    path = SHARED / "mhr" / "example_smplx_poses.npy"
    if not path.exists():
        pytest.skip(f"{path} absent (reference data beside the repository)")
    p = np.load(path)
    E = Rotation.from_rotvec(p[:, 3:66].reshape(-1, 3)).as_euler("XYZ").reshape(len(p), 21, 3)
    margin = np.radians(10)
    inside = (E >= JOINT_LIMITS[..., 0] - margin) & (E <= JOINT_LIMITS[..., 1] + margin)
    assert inside.mean() > 0.95, inside.mean()
