"""Synthetic multi-view data: error-model levels, rigs looking at the subject, exact subset posing."""

import numpy as np
import pytest
import torch
from _fusion_helpers import indices, standin, synth_batch

from fusion_model.metrics import mpjpe, pa_mpjpe
from fusion_model.synth.errors import DEFAULT_ERRORS, EMDB_LIKE_ERRORS, mirror_pose
from fusion_model.synth.generator import SynthConfig, SynthGenerator
from fusion_model.synth.rigs import look_at, random_rig, rig_arrays


def _levels(errors, n=384):
    arrays, _ = standin()
    b = SynthGenerator(arrays, indices(), SynthConfig(errors=errors), seed=3).batch(n, num_views=2)
    vj, gj = b.view_joints, b.joints[:, None].expand_as(b.view_joints)
    m = b.mask
    return 1000 * float(mpjpe(vj, gj)[m].mean()), 1000 * float(pa_mpjpe(vj, gj)[m].mean())


def test_error_model_matches_sam3d_body_published_levels():
    # SAM 3D Body: 3DPW MPJPE ~55-60 mm, PA-MPJPE ~30-34 mm; EMDB ~62-65 mm / ~37-38 mm.
    m, pa = _levels(DEFAULT_ERRORS)
    assert 53 <= m <= 62 and 29 <= pa <= 36, (m, pa)
    m, pa = _levels(EMDB_LIKE_ERRORS)
    assert 59 <= m <= 69 and 34 <= pa <= 40, (m, pa)


def test_depth_errors_run_along_the_camera_ray():
    b = synth_batch(64, views=2, pose_deg=0.0, rot_deg=(0.0, 0.0, 0.0), betas_std=0.0, surface_m=0.0,
                    image_plane_m=0.0, swap_prob=0.0)
    C = -torch.einsum("bcji,bcj->bci", b.R, b.t)
    d_true = torch.nn.functional.normalize(b.joints[:, None, 0] - C, dim=-1)
    d_pred = torch.nn.functional.normalize(b.view_joints[:, :, 0] - C, dim=-1)
    torch.testing.assert_close(d_pred, d_true, atol=1e-5, rtol=0)
    depth_err = (b.view_joints[:, :, 0] - C).norm(dim=-1) / (b.joints[:, None, 0] - C).norm(dim=-1) - 1
    assert 0.03 < float(depth_err.std()) < 0.1


def test_without_errors_views_are_the_true_body():
    b = synth_batch(8, views=3, pose_deg=0.0, depth_pose_deg=0.0, rot_deg=(0.0, 0.0, 0.0), betas_std=0.0, surface_m=0.0,
                    image_plane_m=0.0, depth_rel=0.0, swap_prob=0.0, miss_prob=0.0)
    torch.testing.assert_close(b.points, b.gt_points[:, None].expand_as(b.points), atol=1e-5, rtol=0)
    # The 2D keypoints are the projections of the joints.
    cam = torch.einsum("bcij,bkj->bcki", b.R, b.joints) + b.t[:, :, None]
    uv = torch.einsum("bcij,bckj->bcki", b.K, cam)
    torch.testing.assert_close(b.keypoints_2d, uv[..., :2] / uv[..., 2:], atol=1e-3, rtol=0)


def test_subset_posing_equals_the_body_model():
    _, body = standin()
    b = synth_batch(8)
    full = body(b.global_orient, b.body_pose, b.betas, b.transl)
    torch.testing.assert_close(full.vertices[:, indices()], b.gt_points, atol=1e-5, rtol=0)
    torch.testing.assert_close(full.joints, b.joints, atol=1e-5, rtol=0)
    # Feet on the floor (placed by the subsample's lowest point: the full mesh may dip a few mm below).
    low = full.vertices[..., 2].min(1).values
    assert torch.all(low <= 1e-5) and torch.all(low > -0.01), low


def test_random_rigs_look_at_the_subject():
    rng = np.random.default_rng(0)
    subject = np.array([0.3, -0.2, 0.9])
    for n in (2, 3, 4):
        rig = random_rig(rng, n, subject=subject)
        cam = np.einsum("cij,j->ci", rig.R, subject) + rig.t
        assert np.all(cam[:, 2] > 1.0)                               # in front, >= 1.5 m minus aim
        uv = np.einsum("cij,cj->ci", rig.K, cam)
        uv = uv[:, :2] / uv[:, 2:]
        assert np.all((uv > 0) & (uv < rig.image_size)), uv          # inside the image
        ang = np.degrees(np.arccos(np.clip(np.einsum("ci,ci->c", rig.R[:, 2], (subject - rig.centres) /
                                                  np.linalg.norm(subject - rig.centres, axis=1)[:, None]), -1, 1)))
        assert np.all(ang < 10)                                       # roughly at the subject
        d = np.linalg.norm(rig.centres[:, :2] - subject[:2], axis=1)
        assert np.all((d > 1.49) & (d < 6.01)) and np.all((rig.centres[:, 2] > 0.49) & (rig.centres[:, 2] < 2.51))
        az = np.arctan2(*(rig.centres[:, :2] - subject[:2]).T[::-1])
        sep = np.abs((az[:, None] - az[None] + np.pi) % (2 * np.pi) - np.pi) + np.eye(n) * 10
        assert sep.min() >= np.radians(25) - 1e-9
        rig_arrays(rig.K, rig.R, rig.t)                               # valid as a given rig


def test_look_at_is_an_opencv_camera():
    R = look_at(np.array([0.0, -3.0, 1.0]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[2], [0, 1, 0], atol=1e-12)          # viewing direction
    np.testing.assert_allclose(R[1], [0, 0, -1], atol=1e-12)         # image y down = world -z
    assert np.linalg.det(R) > 0


def test_given_rig_is_used_and_validated():
    rng = np.random.default_rng(1)
    rig = random_rig(rng, 3, subject=np.array([2.0, 1.0, 0.9]))
    arrays, _ = standin()
    b = SynthGenerator(arrays, indices(), seed=0).batch(4, rig=rig)
    assert b.R.shape == (4, 3, 3, 3)
    torch.testing.assert_close(b.R[0], torch.as_tensor(rig.R, dtype=torch.float32))
    # the subject stands where the rig looks
    assert float((b.joints[:, 0, :2] - torch.tensor([2.0, 1.0])).norm(dim=-1).max()) < 1.5
    with pytest.raises(ValueError, match="rotation"):
        rig_arrays(rig.K, rig.R * 2, rig.t)


def test_mirror_pose_is_an_involution_and_swaps_legs():
    torch.manual_seed(0)
    from fusion_model.rotations import axis_angle_to_matrix

    bp = axis_angle_to_matrix(torch.randn(5, 21, 3) * 0.5)
    mm = mirror_pose(mirror_pose(bp))
    torch.testing.assert_close(mm, bp)
    M = torch.diag(torch.tensor([-1.0, 1, 1]))
    torch.testing.assert_close(mirror_pose(bp)[:, 0], M @ bp[:, 1] @ M)     # left hip <- mirrored right hip
    torch.testing.assert_close(mirror_pose(bp)[:, 2], bp[:, 2])             # spine untouched


def test_view_parameters_reproduce_each_views_full_mesh():
    _, body = standin()
    b = synth_batch(4, views=2, surface_m=0.0, miss_prob=0.0)
    full = body(b.view_global_orient.flatten(0, 1), b.view_body_pose.flatten(0, 1), b.view_betas.flatten(0, 1),
                b.view_transl.flatten(0, 1)).vertices.unflatten(0, (4, 2))
    torch.testing.assert_close(full[:, :, indices()], b.points, atol=1e-5, rtol=0)


def test_depth_ambiguous_pose_errors_barely_move_the_image():
    # Turning a joint about its depth-ambiguous axis moves its child mostly along the camera ray:
    # in the image the child moves far less than for the same turn about the other axis across
    # the bone (the one a second camera at 90 degrees would see as depth).
    from fusion_model.rotations import axis_angle_to_matrix
    from fusion_model.skeleton import PARENTS
    from fusion_model.synth.errors import _CHILD, depth_ambiguous_axes

    _, body = standin()
    b = synth_batch(16, views=1, seed=5)
    go, bp, betas = b.global_orient, b.body_pose, b.betas
    joints = body.joints(go, bp, betas, b.transl)
    C = -torch.einsum("bcji,bcj->bci", b.R, b.t)                      # [B, 1, 3]
    axes = depth_ambiguous_axes(go, bp, joints, C)[:, 0]              # [B, 21, 3], parent frames

    def image_motion(j, axis_local):
        bp2 = bp.clone()
        bp2[:, j - 1] = axis_angle_to_matrix(np.radians(3.0) * axis_local) @ bp[:, j - 1]
        moved = body.joints(go, bp2, betas, b.transl)
        cam = lambda X: torch.einsum("bij,bkj->bki", b.R[:, 0], X) + b.t[:, 0, None]  # noqa: E731
        uv = lambda X: (torch.einsum("bij,bkj->bki", b.K[:, 0], cam(X))[..., :2] / cam(X)[..., 2:])  # noqa: E731
        c = _CHILD[j - 1]
        return (uv(moved)[:, c] - uv(joints)[:, c]).norm(dim=-1), (moved[:, c] - joints[:, c]).norm(dim=-1)

    ratios = []
    for j in (1, 2, 4, 5, 16, 17, 18, 19):                            # hips, knees, shoulders, elbows
        a = axes[:, j - 1]
        # The other axis across the bone, in the same parent frame: bone x a.
        world = [go]
        for k in range(1, 22):
            world.append(world[PARENTS[k]] @ bp[:, k - 1])
        Rp = world[PARENTS[j]]
        bone = torch.nn.functional.normalize(joints[:, _CHILD[j - 1]] - joints[:, j], dim=-1)
        other = torch.nn.functional.normalize(torch.linalg.cross(torch.einsum("bji,bj->bi", Rp, bone), a), dim=-1)
        px_depth, m_depth = image_motion(j, a)
        px_other, m_other = image_motion(j, other)
        torch.testing.assert_close(m_depth, m_other, atol=2e-4, rtol=0)    # the same 3D motion
        ratios.append(px_depth / px_other)
    assert float(torch.cat(ratios).median()) < 0.5, torch.cat(ratios)     # measured 0.38 (random axes: ~1)
    assert torch.all(axes[:, [9, 10, 14]] == 0)                       # feet and head: leaves, no bone below


def test_correlated_draws_are_a_stationary_ar1_process():
    from fusion_model.synth.errors import correlated_normal

    # rho = 0: the generator's own draws, bit for bit (every earlier number stands).
    a = correlated_normal((50, 3), torch.Generator().manual_seed(5), 0.0, torch.float64)
    assert torch.equal(a, torch.randn(50, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64))
    rho = 0.9
    z = correlated_normal((40000, 4), torch.Generator().manual_seed(6), rho, torch.float64).numpy()
    # Unit variance at every step (the first included: a stationary start) and lag-k correlation rho^k.
    assert abs(z.var() - 1) < 0.05 and abs(float(np.mean(z[0] ** 2))) < 10
    for k in (1, 2, 5):
        r = float(np.mean(z[k:] * z[:-k]))
        assert abs(r - rho ** k) < 0.03, (k, r)


def test_correlation_makes_errors_persist_with_the_same_levels():
    from dataclasses import replace

    from fusion_model.synth.errors import apply_errors

    arrays, body = standin()
    T, fps, tau = 3000, 30.0, 0.5
    go = torch.eye(3, dtype=torch.float32).expand(T, 3, 3)
    bp = torch.eye(3, dtype=torch.float32).expand(T, 21, 3, 3)
    betas = torch.zeros(T, 10)
    joints = body.joints(go, bp, betas)
    R = torch.eye(3).expand(T, 1, 3, 3)
    C = torch.tensor([0.0, -3.0, 1.0]).expand(T, 1, 3)

    def draw(errors, frame_rate):
        return apply_errors(errors, go, bp, betas, joints, R, C, torch.Generator().manual_seed(1), frame_rate)

    indep = draw(DEFAULT_ERRORS, None)
    # Without a time constant the frame rate changes nothing.
    assert torch.equal(draw(DEFAULT_ERRORS, fps).depth_scale, indep.depth_scale)
    # (Frequent swaps, so that there are many runs to average.)
    errors = replace(DEFAULT_ERRORS, swap_prob=0.2)
    indep, corr = draw(errors, None), draw(replace(errors, correlation_s=tau), fps)
    for e, lag1 in ((indep, 0.0), (corr, np.exp(-1 / (fps * tau)))):
        d = (e.depth_scale[:, 0] - 1).numpy()
        assert abs(d.std() / DEFAULT_ERRORS.depth_rel - 1) < 0.15, d.std()
        assert abs(np.corrcoef(d[1:], d[:-1])[0, 1] - lag1) < 0.05
        # Swaps keep their rate; persisting, they come in runs lasting tau on average.
        assert abs(float(e.swapped.float().mean()) - 0.2) < 0.06
    runs = lambda s: int(s.sum()) / max(1, int((s[1:] & ~s[:-1]).sum()))  # noqa: E731
    assert runs(indep.swapped[:, 0]) < 1.5 and abs(runs(corr.swapped[:, 0]) / (fps * tau) - 1) < 0.3
