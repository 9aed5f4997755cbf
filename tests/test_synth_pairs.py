"""Fast SAM 3D Body training-pair files and AMASS motions: read, write, validate, train from them."""

import numpy as np
import pytest
import torch
from _fusion_helpers import SHARED, indices, standin, synth_batch

from fusion_model.rotations import matrix_to_axis_angle
from fusion_model.synth.amass import amass_pose_source, read_amass
from fusion_model.synth.generator import SynthGenerator
from fusion_model.synth.pairs import read_training_pairs, write_training_pairs


def _pairs_file(path, n=48):
    b = synth_batch(n, views=2)
    cam = torch.einsum("bvij,bvnj->bvni", b.R, b.points) + b.t[:, :, None]
    centred = cam - cam.mean(2, keepdim=True)          # camera frame, centroid removed (as the original)
    _, body = standin()
    eye = torch.eye(3).expand(n, 3, 3)
    canon = body.joints(eye, b.body_pose, b.betas)
    canon = canon - canon[:, :1]
    go_cam = b.R[:, 0] @ b.global_orient
    write_training_pairs(path, centred.numpy(), b.mask.numpy(), indices(), matrix_to_axis_angle(b.body_pose).numpy(),
                         b.betas.numpy(), matrix_to_axis_angle(go_cam).numpy(), canon.numpy(), b.joints.numpy())
    return b


def test_training_pairs_round_trip(tmp_path):
    b = _pairs_file(tmp_path / "pairs.npz")
    with np.load(tmp_path / "pairs.npz") as z:           # the original key names and shapes
        assert z["smpl_target_verts_sampled"].shape == (48, 2, len(indices()), 3)
        assert z["gt_body_pose"].shape == (48, 69) and z["view_mask"].dtype == bool
    tp = read_training_pairs(tmp_path / "pairs.npz")
    assert len(tp) == 48 and np.array_equal(tp.indices, indices())
    np.testing.assert_allclose(tp.body_pose, matrix_to_axis_angle(b.body_pose).numpy(), atol=1e-6)
    np.testing.assert_array_equal(tp.mask, b.mask.numpy())


def test_training_pair_errors_name_file_and_key(tmp_path):
    _pairs_file(tmp_path / "pairs.npz", n=8)
    with np.load(tmp_path / "pairs.npz") as z:
        d = dict(z)
    bad = dict(d, gt_body_pose=d["gt_body_pose"][:, :10])
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(ValueError, match="bad.npz: key 'gt_body_pose'"):
        read_training_pairs(tmp_path / "bad.npz")
    del d["view_mask"]
    np.savez(tmp_path / "missing.npz", **d)
    with pytest.raises(ValueError, match="missing.npz: missing key"):
        read_training_pairs(tmp_path / "missing.npz")


def test_training_from_pair_files_runs_and_saves_a_camera_frame_checkpoint(tmp_path):
    from fusion_model.checkpoint import read_checkpoint_config
    from fusion_model.train import TrainConfig, train

    _pairs_file(tmp_path / "pairs.npz", n=64)
    cfg = TrainConfig(steps=3, batch_size=16, val_every=3, prior_steps=0, data=[str(tmp_path / "pairs.npz")])
    val = train(cfg, tmp_path / "run", progress=False)
    assert np.isfinite(val["loss"])
    meta = read_checkpoint_config(tmp_path / "run")
    assert meta["frame"] == "camera" and meta["subsample_indices"] == [int(i) for i in indices()]


def test_amass_reader_and_pose_source(tmp_path):
    rng = np.random.default_rng(0)
    T = 20
    poses = rng.normal(0, 0.2, (T, 156)).astype(np.float32)
    np.savez(tmp_path / "seq.npz", poses=poses, trans=rng.normal(0, 1, (T, 3)), betas=np.zeros(16),
             mocap_framerate=np.array(120.0))
    m = read_amass(tmp_path / "seq.npz")
    assert m.fps == 120.0 and m.body_pose.shape == (T, 21, 3)
    np.testing.assert_array_equal(m.body_pose.reshape(T, 63), poses[:, 3:66])
    src = amass_pose_source([tmp_path / "seq.npz"], stride=2)
    assert src.body_pose.shape == (10, 21, 3) and src.global_orient.shape == (10, 3, 3)
    np.savez(tmp_path / "short.npz", poses=poses[:, :30])
    with pytest.raises(ValueError, match="short.npz: key 'poses'"):
        read_amass(tmp_path / "short.npz")


def test_real_smplx_poses_as_a_pose_source():
    path = SHARED / "mhr" / "example_smplx_poses.npy"
    if not path.exists():
        pytest.skip(f"{path} absent (reference data beside the repository)")
    from fusion_model.rotations import axis_angle_to_matrix
    from fusion_model.synth.generator import PoseSource

    p = np.load(path)
    src = PoseSource(axis_angle_to_matrix(torch.as_tensor(p[:, :3], dtype=torch.float64)).numpy(),
                     p[:, 3:66].reshape(-1, 21, 3))
    arrays, body = standin()
    b = SynthGenerator(arrays, indices(), poses=src, seed=0).batch(16, num_views=2)
    # Every true pose is one of the 8 real ones, placed upright-ish on the floor.
    real = axis_angle_to_matrix(torch.as_tensor(p[:, 3:66].reshape(-1, 21, 3)))          # [8, 21, 3, 3]
    diff = (b.body_pose[:, None] - real[None]).abs().flatten(2).max(-1).values          # [16, 8]
    assert torch.all(diff.min(1).values < 1e-5)
    full = body(b.global_orient, b.body_pose, b.betas, b.transl).vertices
    assert torch.all(full[..., 2].min(1).values > -0.01)


def test_training_draws_poses_from_amass_files(tmp_path):
    from fusion_model.train import TrainConfig, Trainer

    rng = np.random.default_rng(1)
    np.savez(tmp_path / "seq.npz", poses=rng.normal(0, 0.1, (40, 72)).astype(np.float32), trans=np.zeros((40, 3)),
             betas=np.zeros(10), mocap_framerate=np.array(30.0))
    cfg = TrainConfig(num_points=200, steps=1, batch_size=8, pool_size=16, chunk=16, val_size=8, prior_steps=0,
                      amass=[str(tmp_path / "seq.npz")])
    t = Trainer(cfg, tmp_path / "run", progress=False)
    assert t.synth.poses is t.poses and len(t.poses.body_pose) == 10      # every 4th of 40 frames
    b = t.synth.batch(4, num_views=1)
    real = torch.as_tensor(t.poses.body_pose)
    from fusion_model.rotations import axis_angle_to_matrix

    diff = (b.body_pose[:, None] - axis_angle_to_matrix(real)[None]).abs().flatten(2).max(-1).values
    assert torch.all(diff.min(1).values < 1e-5)
