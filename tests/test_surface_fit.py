"""The closed-form fit of the body model to a surface, and the nearest-rotation projection."""

import pytest
import roma
import torch

from fusion_model.metrics import mpjpe
from fusion_model.rotations import geodesic_angle, nearest_rotation
from fusion_model.surface_fit import SurfaceFit
from fusion_model.synth.errors import NO_ERRORS
from fusion_model.synth.generator import SynthConfig, SynthGenerator
from fusion_model.synth.posing import SubsetBody

from _fusion_helpers import indices, standin


N = 1000   # the shipped subsample size (300 points leave about 2 mm)


def _clean_bodies(n: int = 48, seed: int = 0, turn: float = 1.0):
    arrays, _ = standin()
    gen = SynthGenerator(arrays, indices(N), SynthConfig(errors=NO_ERRORS, turn_prob=turn), seed=seed)
    return gen.batch(n, num_views=1)


def _rot(go, bp):
    eye = torch.eye(3).expand(go.shape[0], 2, 3, 3)
    return torch.cat([go[:, None], bp, eye], 1)


def test_fit_recovers_error_free_surfaces_in_any_orientation():
    arrays, _ = standin()
    b = _clean_bodies()
    fit = SurfaceFit(arrays, indices(N))(b.gt_points)
    body = SubsetBody(arrays, indices(N))
    pts, joints = body(_rot(fit.global_orient, fit.body_pose), fit.betas, fit.transl)
    # Exact up to the blend regions: about a millimetre of joint error, whatever the turn.
    assert float(mpjpe(joints, b.joints).mean()) < 2e-3
    assert float(torch.rad2deg(geodesic_angle(fit.global_orient, b.global_orient)).max()) < 0.3
    assert float((joints[:, 0] - b.joints[:, 0]).norm(dim=-1).max()) < 3e-3     # transl is the model's
    assert float((pts - b.gt_points).norm(dim=-1).mean()) < 2e-3


def test_fit_is_equivariant_to_rotations_and_translations_of_the_points():
    arrays, _ = standin()
    sf = SurfaceFit(arrays, indices(N))
    b = _clean_bodies(8, seed=1, turn=0.0)
    R = roma.random_rotmat(8, generator=torch.Generator().manual_seed(3))
    t = torch.tensor([0.3, -2.0, 1.0])
    a, c = sf(b.points[:, 0]), sf(b.points[:, 0] @ R.transpose(-1, -2) + t)
    assert torch.allclose(R[:, None] @ a.part_rotations, c.part_rotations, atol=2e-4)
    assert torch.allclose(a.betas, c.betas, atol=2e-3)


@pytest.mark.parametrize("route", ["svd", "iteration", "graph"])
def test_nearest_rotation_matches_roma_and_handles_degenerate_matrices(route, monkeypatch):
    # Eagerly, a few matrices per call take the SVD and many the iteration; a graph export the
    # iteration with its Gram-Schmidt fallback.
    import fusion_model.rotations as rotations

    if route == "graph":
        monkeypatch.setattr(rotations, "exporting", lambda: True)
    per_call = 22 if route == "svd" else 2000
    g = torch.Generator().manual_seed(0)
    R = roma.random_rotmat(2000, generator=g)
    for noise in (0.0, 0.1, 1.0):
        M = (R + noise * torch.randn(2000, 3, 3, generator=g)) * torch.rand(2000, 1, 1, generator=g).add(0.5)
        out = torch.cat([nearest_rotation(c) for c in M.split(per_call)])
        # The graph form's iteration is for near-rotations (det > 0, condition number up to about 100).
        near = (torch.linalg.cond(M) < 100) & (torch.det(M) > 0) if route == "graph" else torch.ones(2000, dtype=torch.bool)
        assert near.float().mean() > 0.5
        assert torch.allclose(out[near], roma.special_procrustes(M)[near], atol=2e-4)
    special = torch.stack([torch.zeros(3, 3), torch.diag(torch.tensor([1.0, 1.0, -1.0])), torch.ones(3, 3)])
    for many in (False, True):
        out = nearest_rotation(special.repeat(100 if many else 1, 1, 1))
        assert torch.isfinite(out).all()
        assert torch.allclose(torch.det(out), torch.ones(len(out)), atol=1e-5)


def test_rotation_covariance_matches_the_fit_on_noisy_surfaces():
    # A second route to the same number: fit the same bodies with and without independent noise
    # on the points, and compare each part's rotation error with the closed-form covariance.
    arrays, _ = standin()
    b = _clean_bodies(n=192, seed=4)
    fitter = SurfaceFit(arrays, indices(N))
    sigma = 0.004
    noisy = b.gt_points + sigma * torch.randn(b.gt_points.shape, generator=torch.Generator().manual_seed(0))
    clean, fit = fitter(b.gt_points), fitter(noisy)
    # Right perturbation: clean^T noisy, as an axis-angle vector per part.
    err = roma.rotmat_to_rotvec(clean.part_rotations.transpose(-1, -2) @ fit.part_rotations)      # [B, 22, 3]
    measured = (err.pow(2).sum(-1).mean(0)).sqrt()                                               # rms angle
    predicted = (sigma ** 2 * fitter.rotation_cov.diagonal(dim1=-2, dim2=-1).sum(-1)).sqrt()
    ratio = measured / predicted
    assert float(ratio.min()) > 0.8 and float(ratio.max()) < 1.25, ratio
    # The parts few points determine are the ones it flags: feet, neck, head, wrists (22 parts, ids).
    worst = set(predicted.topk(6).indices.tolist())
    assert worst <= {10, 11, 12, 13, 14, 15, 20, 21}, worst
