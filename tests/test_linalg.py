"""The fusion's graph-friendly linear algebra against torch.linalg (a second implementation)."""

import warnings

import torch

from fusion_model.linalg import _solve_spd_unrolled, cofactors_3x3, gather_columns, inv_3x3, solve_3x3, solve_spd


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


def test_gather_columns_is_the_same_selection_traced():
    # Eager: index_select. Traced for an ONNX graph: a product with the one-hot matrix (ONNX
    # Runtime's Gather of a few columns was 15x slower), exactly the same numbers, any row count.
    index = torch.tensor([4, 8, 5, 7, 0, 0, 3])
    x = torch.randn(50, 9)
    assert torch.equal(gather_columns(x, index), x[:, index])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)     # the ONNX export traces this way
        traced = torch.jit.trace(lambda a: gather_columns(a, index), (x,))
    assert any(n.kind() == "aten::matmul" for n in traced.graph.nodes())
    y = torch.randn(70, 9) * 1e3
    assert torch.equal(traced(y), y[:, index])
