"""Closed-form fusion of the views' fits: one view is itself, agreeing views are exact, and errors
along each view's depth-ambiguous axis are undone by the other view."""

from dataclasses import replace

import torch

from fusion_model.fit_network import ViewFits
from fusion_model.metrics import mpjpe
from fusion_model.root import camera_centres
from fusion_model.surface_fit import local_from_part_rotations, part_rotations_from_local
from fusion_model.synth.errors import DEFAULT_ERRORS, NO_ERRORS, mirror_pose
from fusion_model.synth.generator import SynthConfig, SynthGenerator
from fusion_model.synth.posing import SubsetBody
from fusion_model.view_fusion import fuse_fits, resolve_swaps

from _fusion_helpers import indices, standin


def _setup(errors, n=64, views=2, seed=0):
    arrays, _ = standin()
    gen = SynthGenerator(arrays, indices(), SynthConfig(errors=errors), seed=seed)
    b = gen.batch(n, num_views=views)
    body = SubsetBody(arrays, indices())

    def joints(go, bp, betas):
        eye = torch.eye(3).expand(go.shape[0], 2, 3, 3)
        return body.joints(torch.cat([go[:, None], bp, eye], 1), betas)

    # The views' own parameters as their "fits" (what an exact fit of each surface returns).
    offsets = b.points.mean(2) - camera_centres(b.R, b.t)
    fits = ViewFits(part_rotations_from_local(b.view_global_orient, b.view_body_pose), b.view_betas, offsets, b.R)
    return b, fits, joints


def _mpjpe(rot, betas, b, joints):
    local = local_from_part_rotations(rot)
    return float(mpjpe(joints(local[:, 0], local[:, 1:], betas), joints(b.global_orient, b.body_pose, b.betas)).mean())


def test_one_view_is_its_own_fit_and_agreeing_views_are_exact():
    b, fits, joints = _setup(NO_ERRORS)
    rot, betas = fuse_fits(fits, b.mask, joints)
    assert _mpjpe(rot, betas, b, joints) < 1e-4
    one = b.mask.clone()
    one[:, 1] = False
    rot1, betas1 = fuse_fits(fits, one, joints)
    assert torch.allclose(rot1, fits.part_rotations[:, 0], atol=1e-5)
    assert torch.equal(betas1, fits.betas[:, 0])


def test_depth_ambiguous_errors_are_undone_by_the_other_view():
    # Mostly error along each view's own depth-ambiguous axes (little isotropic or global
    # rotation error, no swaps): a second camera sees each such error across its ray.
    errors = replace(NO_ERRORS, depth_pose_deg=6.0, pose_deg=0.3, rot_deg=(0.3, 0.3, 0.3))
    b, fits, joints = _setup(errors, n=128)
    fused = _mpjpe(*fuse_fits(fits, b.mask, joints, errors), b, joints)
    mean = _mpjpe(*fuse_fits(fits, b.mask, joints, errors, rounds=0), b, joints)
    assert fused < 0.4 * mean, (fused, mean)


def test_realistic_errors_beat_the_plain_mean():
    b, fits, joints = _setup(replace(DEFAULT_ERRORS, miss_prob=0.0, swap_prob=0.0), n=128)
    fused = _mpjpe(*fuse_fits(fits, b.mask, joints), b, joints)
    mean = _mpjpe(*fuse_fits(fits, b.mask, joints, rounds=0), b, joints)
    assert fused < 0.95 * mean, (fused, mean)


def _swapped_first_view(views: int, n: int = 96):
    """Error-free views except that view 0's legs are confused left/right in every frame."""
    b, fits, joints = _setup(replace(NO_ERRORS, pose_deg=0.5), n=n, views=views, seed=3)
    local = local_from_part_rotations(fits.part_rotations)
    swapped = part_rotations_from_local(local[:, 0, 0], mirror_pose(local[:, 0, 1:]))
    parts = torch.cat([swapped[:, None], fits.part_rotations[:, 1:]], 1)
    return b, replace(fits, part_rotations=parts), joints


def test_a_view_with_confused_legs_is_mirrored_back_by_three_views():
    b, fits, joints = _swapped_first_view(3)
    moving = (mirror_pose(b.body_pose) - b.body_pose).flatten(1).norm(dim=1) > 0.3     # asymmetric legs
    assert int(moving.sum()) > 20
    resolved = resolve_swaps(fits.part_rotations, b.mask)
    torch.testing.assert_close(resolved[moving, 0], part_rotations_from_local(
        b.view_global_orient[moving, 0], b.view_body_pose[moving, 0]), atol=1e-4, rtol=0)
    assert torch.equal(resolved[:, 1:], fits.part_rotations[:, 1:])
    before = _mpjpe(*fuse_fits(fits, b.mask, joints), b, joints)
    after = _mpjpe(*fuse_fits(replace(fits, part_rotations=resolved), b.mask, joints), b, joints)
    assert after < 0.005 and after < 0.2 * before, (after, before)     # the noise level alone: 3 mm


def test_two_views_and_agreeing_views_are_left_as_they_are():
    b, fits, _ = _swapped_first_view(2)
    # Each of two views mirrored agrees with the other: nothing says which one is confused.
    assert torch.equal(resolve_swaps(fits.part_rotations, b.mask), fits.part_rotations)
    b3, fits3, _ = _setup(replace(DEFAULT_ERRORS, swap_prob=0.0), views=3)
    assert torch.equal(resolve_swaps(fits3.part_rotations, b3.mask), fits3.part_rotations)
    # Two available views out of three (the confused one among them): left alone too.
    b, fits, _ = _swapped_first_view(3)
    two = b.mask.clone()
    two[:, 2] = False
    assert torch.equal(resolve_swaps(fits.part_rotations, two), fits.part_rotations)
