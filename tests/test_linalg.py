"""The fusion's graph-friendly linear algebra against torch.linalg (a second implementation)."""

import torch

from fusion_model.linalg import _solve_spd_unrolled, cofactors_3x3, inv_3x3, solve_3x3, solve_spd


def test_3x3_inverse_solve_and_determinant_match_torch():
    g = torch.Generator().manual_seed(0)
    M = torch.randn(500, 3, 3, generator=g, dtype=torch.float64)
    b = torch.randn(500, 3, generator=g, dtype=torch.float64)
    assert torch.allclose(inv_3x3(M), torch.linalg.inv(M), atol=1e-9)
    assert torch.allclose(solve_3x3(M, b), torch.linalg.solve(M, b), atol=1e-9)
    cof, det = cofactors_3x3(M)
    assert torch.allclose(det, torch.linalg.det(M), atol=1e-12)
    assert torch.allclose(cof, torch.linalg.inv(M).transpose(-1, -2) * det[..., None, None], atol=1e-9)


def test_unrolled_spd_solve_matches_torch():
    # The shape solve's systems: S = 10 normal equations of a few hundred rows, a small Tikhonov term.
    g = torch.Generator().manual_seed(1)
    A = torch.randn(64, 10, 300, generator=g, dtype=torch.float64)
    H = A @ A.transpose(1, 2) + 1e-3 * torch.eye(10, dtype=torch.float64)
    b = torch.randn(64, 10, generator=g, dtype=torch.float64)
    want = torch.linalg.solve(H, b[..., None])[..., 0]
    assert torch.allclose(_solve_spd_unrolled(H, b), want, atol=1e-10)
    assert torch.allclose(solve_spd(H, b), want, atol=1e-12)
    # float32, as the fit runs: within float rounding of the conditioning.
    got = _solve_spd_unrolled(H.float(), b.float()).double()
    assert float(((got - want).abs().max() / want.abs().max())) < 1e-4
