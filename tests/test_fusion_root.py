"""Root position from calibrated pelvis rays: closed form against independent solutions."""

import numpy as np
import torch

from fusion_model.root import camera_centres, intersect_rays


def test_rays_through_one_point_meet_there_exactly():
    rng = np.random.default_rng(0)
    X = torch.tensor(rng.normal(0, 1, (5, 3)))
    C = torch.tensor(rng.normal(0, 3, (5, 4, 3)))
    # Points anywhere along each ray (depth errors) do not move the intersection.
    depth = torch.tensor(rng.uniform(0.5, 1.5, (5, 4, 1)))
    P = C + depth * (X[:, None] - C)
    got = intersect_rays(C, P, torch.ones(5, 4, dtype=torch.bool))
    torch.testing.assert_close(got, X, atol=1e-9, rtol=0)


def test_noisy_rays_match_a_generic_least_squares_solver():
    rng = np.random.default_rng(1)
    C = rng.normal(0, 3, (3, 3))
    P = rng.normal(0, 0.5, (3, 3))
    w = np.array([1.0, 2.0, 0.5])
    # Independent solution: stack sqrt(w) (I - d d^T) X = sqrt(w) (I - d d^T) C and solve with lstsq.
    rows, rhs = [], []
    for c, p, wi in zip(C, P, w):
        d = (p - c) / np.linalg.norm(p - c)
        M = np.sqrt(wi) * (np.eye(3) - np.outer(d, d))
        rows.append(M)
        rhs.append(M @ c)
    want = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)[0]
    got = intersect_rays(torch.tensor(C)[None], torch.tensor(P)[None], torch.ones(1, 3, dtype=torch.bool),
                         weights=torch.tensor(w)[None])
    np.testing.assert_allclose(got[0].numpy(), want, atol=1e-10)


def test_depth_prior_matches_its_objective_minimum():
    rng = np.random.default_rng(2)
    C = rng.normal(0, 3, (2, 3))
    P = rng.normal(0, 0.3, (2, 3))
    lam_ratio = 0.0625

    def objective(X):
        total = 0.0
        for c, p in zip(C, P):
            d = (p - c) / np.linalg.norm(p - c)
            r = X - c
            total += np.sum((r - d * (d @ r)) ** 2) + lam_ratio / np.sum((p - c) ** 2) * (d @ (X - p)) ** 2
        return total

    from scipy.optimize import minimize

    want = minimize(objective, P.mean(0), method="BFGS", options={"gtol": 1e-12}).x
    got = intersect_rays(torch.tensor(C)[None], torch.tensor(P)[None], torch.ones(1, 2, dtype=torch.bool),
                         depth_prior=lam_ratio)
    np.testing.assert_allclose(got[0].numpy(), want, atol=1e-6)


def test_one_view_keeps_its_own_depth_and_masked_views_are_ignored():
    C = torch.tensor([[[0.0, -3, 1], [3, 0, 1]]])
    P = torch.tensor([[[0.1, 0.2, 0.9], [9.0, 9, 9]]])
    mask = torch.tensor([[True, False]])
    for prior in (0.0, 0.0625):
        got = intersect_rays(C, P, mask, depth_prior=prior)
        assert torch.equal(got, P[:, 0])


def test_camera_centres():
    R = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    c = torch.tensor([1.0, 2, 3])
    t = -R @ c
    torch.testing.assert_close(camera_centres(R, t), c)


def test_ray_fusion_removes_each_views_error_along_its_own_ray():
    from fusion_model.root import ray_fusion_maps

    gen = torch.Generator().manual_seed(3)
    truth = torch.randn(4, 50, 3, generator=gen)                       # [B, N, 3]
    d = torch.nn.functional.normalize(torch.randn(4, 2, 3, generator=gen), dim=-1)
    d[:, 1] = torch.nn.functional.normalize(torch.linalg.cross(d[:, 0], torch.randn(4, 3, generator=gen)), dim=-1)
    depth_err = torch.randn(4, 2, 50, 1, generator=gen)                 # along each view's own ray only
    views = truth[:, None] + depth_err * d[:, :, None]
    mask = torch.ones(4, 2, dtype=torch.bool)
    M, ok = ray_fusion_maps(d, mask, 1.0)                             # k = 0: no trust along the ray
    fused = torch.einsum("bvnj,bvjk->bnk", views, M)
    assert bool(ok.all())
    torch.testing.assert_close(fused, truth, atol=1e-5, rtol=0)
    # Full trust (k = 1) is the plain average; one view is not a fusion.
    M1, _ = ray_fusion_maps(d, mask, 0.0)
    torch.testing.assert_close(torch.einsum("bvnj,bvjk->bnk", views, M1), views.mean(1))
    _, ok1 = ray_fusion_maps(d, torch.tensor([[True, False]] * 4), 0.7)
    assert not bool(ok1.any())
