"""The shipped fusion on error-free views: exact in any body orientation, on procedural and real
motion, and equivariant to rotations of the whole scene (issue 14, item 1)."""

from dataclasses import replace
from types import SimpleNamespace

import pytest
import roma
import torch

from fusion_model import load_fusion_model
from fusion_model.evaluate import motion_batch
from fusion_model.metrics import mpjpe, orientation_error_deg, pve
from fusion_model.synth.errors import DEFAULT_ERRORS, NO_ERRORS
from fusion_model.synth.generator import SynthConfig, SynthGenerator

from _fusion_helpers import SHARED

CMU = SHARED / "motion" / "cmu_amp"
needs_cmu = pytest.mark.skipif(not (CMU / "cartwheel.npz").exists(),
                               reason="../shared/motion/cmu_amp (real CMU clips) absent")


@pytest.fixture(scope="module")
def model():
    return load_fusion_model()


def _camera_frame(b):
    return torch.einsum("bcij,bcnj->bcni", b.R, b.points) + b.t[:, :, None]


def _scores(model, b):
    with torch.no_grad():
        f = model.fuse(_camera_frame(b), b.R, b.t, b.mask, return_vertices=True)
        true = model.body(b.global_orient, b.body_pose, b.betas, b.transl)
    e = 1000 * mpjpe(f.joints, true.joints)
    return {"mpjpe": float(e.mean()), "p95": float(e.quantile(0.95)),
            "pve": float(1000 * pve(f.vertices, true.vertices, f.joints[:, 0], true.joints[:, 0]).mean()),
            "orient": float(orientation_error_deg(f.global_orient, b.global_orient).mean())}


def _assert_exact(s):
    assert s["mpjpe"] <= 10 and s["p95"] <= 20 and s["pve"] <= 12 and s["orient"] <= 2, s


@pytest.mark.parametrize("views", [1, 2, 4])
def test_clean_views_of_turned_bodies_give_the_body(model, views):
    # Bent over, lying, kneeling, upside down: every body turned by a uniformly random rotation.
    gen = SynthGenerator(model.body_arrays, model.indices.numpy(), SynthConfig(errors=NO_ERRORS, turn_prob=1.0),
                         seed=31 + views)
    _assert_exact(_scores(model, gen.batch(64, num_views=views)))


@needs_cmu
@pytest.mark.parametrize("clip,views", [("cartwheel", 1), ("cartwheel", 2), ("backflip", 4), ("dance", 2)])
def test_clean_views_of_real_motion_give_the_body(model, clip, views):
    from fusion_model.motion import fit_motion, read_amp

    src = read_amp(CMU / f"{clip}.npz")
    step = max(1, src.num_frames // 30)
    src = replace(src, positions=src.positions[::step][:30])
    fit = fit_motion(src, model.body)
    motion = SimpleNamespace(global_orient=fit.global_orient, body_pose=fit.body_pose, betas=fit.betas,
                             transl=fit.transl, fps=src.fps / step, name=clip)
    _assert_exact(_scores(model, motion_batch(model, motion, views, seed=5, errors=NO_ERRORS)))


def test_rotating_the_whole_scene_rotates_the_output(model):
    gen = SynthGenerator(model.body_arrays, model.indices.numpy(), SynthConfig(errors=replace(DEFAULT_ERRORS, miss_prob=0)),
                         seed=4)
    b = gen.batch(32, num_views=3)
    R = roma.random_rotmat(1, generator=torch.Generator().manual_seed(9))[0]
    t = torch.tensor([1.0, -0.5, 0.3])
    # World points x -> R x + t; cameras keep seeing the same image: R_cam' = R_cam R^T, t' = t_cam - R_cam' t.
    pts2 = b.points @ R.T + t
    cam_R2 = b.R @ R.T
    cam_t2 = b.t - torch.einsum("bvij,j->bvi", cam_R2, t)
    with torch.no_grad():
        a = model.fuse_world(b.points, b.R, b.t, b.mask)
        c = model.fuse_world(pts2, cam_R2, cam_t2, b.mask)
    assert float((a.joints @ R.T + t - c.joints).norm(dim=-1).max()) < 2e-3
    assert float(orientation_error_deg(R @ a.global_orient, c.global_orient).max()) < 0.1


def test_one_view_masked_is_the_single_view_path(model):
    gen = SynthGenerator(model.body_arrays, model.indices.numpy(), SynthConfig(errors=replace(DEFAULT_ERRORS, miss_prob=0)),
                         seed=8)
    b = gen.batch(64, num_views=2)
    mask = b.mask.clone()
    mask[:, 1] = False
    with torch.no_grad():
        masked = model.fuse_world(b.points, b.R, b.t, mask)
        pts = b.points.clone()
        pts[:, 1] = float("nan")                      # a missing view may hold anything
        masked_nan = model.fuse_world(pts, b.R, b.t, mask)
        alone = model.fuse_world(b.points[:, :1], b.R[:, :1], b.t[:, :1])
    assert torch.equal(masked.joints, alone.joints) and torch.equal(masked_nan.joints, alone.joints)


def test_a_much_worse_view_among_three_gets_the_least_weight(model):
    # The same bodies and cameras, one view's errors x 3. With two views nothing tells which one
    # is wrong but the cameras' geometry (mvfuse eval's weight/error correlation measures that);
    # with three, the two that agree outvote it. 256 frames: at 64 the share of frames moved by
    # +-0.1 between two trainings with the same settings.
    three = SynthGenerator(model.body_arrays, model.indices.numpy(), SynthConfig(errors=replace(DEFAULT_ERRORS, miss_prob=0)),
                           seed=8).batch(256, num_views=3)
    worse = SynthGenerator(model.body_arrays, model.indices.numpy(),
                           SynthConfig(errors=replace(DEFAULT_ERRORS.scaled(3.0), miss_prob=0)), seed=8).batch(256, num_views=3)
    assert torch.equal(worse.joints, three.joints)
    pts = three.points.clone()
    pts[:, 2] = worse.points[:, 2]
    with torch.no_grad():
        w = model.fuse_world(pts, three.R, three.t).view_weights
    assert float(w[:, 2].mean()) < 0.3 and float((w[:, 2] < w[:, :2].min(1).values).float().mean()) > 0.6, w
