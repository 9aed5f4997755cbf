"""Small batched linear algebra in plain tensor ops, so that the fusion exports as one graph.

ONNX (and TensorRT) have no matrix inverse, solve, eigen or SVD operators. The fusion only
needs 3 x 3 inverses (closed form: cofactors over the determinant) and one small symmetric
positive-definite solve per view (the fit's shape coefficients, ``S x S`` with ``S`` about 10):
eager torch takes ``torch.linalg.solve`` (one call), an export Gauss-Jordan elimination
unrolled over the ``S`` pivots, the same numbers to float rounding (``tests/test_linalg.py``).
"""

from __future__ import annotations

import torch


def exporting() -> bool:
    """Whether a graph export (``torch.export``/dynamo ONNX, or TorchScript tracing) is running:
    code that branches on data or calls an operator graph formats lack takes its graph form."""
    return torch.compiler.is_exporting() or torch.jit.is_tracing()


def constant_on(t: torch.Tensor, device: torch.device) -> torch.Tensor:
    """A module-level constant tensor on ``device``: itself where it already is (``Tensor.to``
    is a dispatched op even then, and a frame's time is its op count)."""
    return t if t.device == device else t.to(device)


# Cofactor (i, j) of a 3 x 3 matrix, flattened row-major: M[a] M[b] - M[c] M[d] (the 9 quadruples in a row).
_COF = torch.tensor([[4, 8, 5, 7], [5, 6, 3, 8], [3, 7, 4, 6],
                     [7, 2, 8, 1], [8, 0, 6, 2], [6, 1, 7, 0],
                     [1, 5, 2, 4], [2, 3, 0, 5], [0, 4, 1, 3]])
# The same quadruples in the transposed order: the adjugate, C^T, without a transpose (ONNX
# Runtime's Transpose of [*, 3, 3] takes about 10x a gather of the same entries).
_ADJ = _COF[[0, 3, 6, 1, 4, 7, 2, 5, 8]].flatten()
_COF = _COF.flatten()


def gather_columns(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x [R, K]``, ``index [L]`` int64 -> ``x[:, index]`` ``[R, L]``.

    ``index_select`` in torch; in a traced ONNX graph a product with the one-hot ``[K, L]``
    matrix of ``index`` (folded into a constant), the same numbers exactly (ones and zeros):
    ONNX Runtime's Gather of a few columns from many rows took 15x the MatMul (1.71 against
    0.11 ms for ``[11264, 9] -> 36``, 2 threads), while in torch at batch 1 the product is the
    slower op (5 against 2 us).
    """
    if torch.jit.is_tracing():
        rows = torch.arange(x.shape[1], device=x.device)
        return x @ (rows[:, None] == index[None, :]).to(x.dtype)
    return x.index_select(1, index)


def cofactors_3x3(M: torch.Tensor, *, adjugate: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """``(*, 3, 3)`` -> (the cofactor matrix ``C (*, 3, 3)``, or its transpose the adjugate with
    ``adjugate=True``; the determinant ``(*)``): ``M^-T = C / det``, ``M^-1 = C^T / det``.

    One gather of the nine entries and one multiply-subtract (fewer ops than three cross
    products, which matters at batch 1 and in an exported graph); :func:`gather_columns`, not
    advanced indexing, on the matrices as rows (along the last of more dims it is as slow).
    """
    m = M.reshape(-1, 9)
    pairs = gather_columns(m, constant_on(_ADJ if adjugate else _COF, M.device)).view(-1, 9, 4)
    cof = pairs[..., 0] * pairs[..., 1] - pairs[..., 2] * pairs[..., 3]
    # det = M's first row against C's first row (the adjugate's first column).
    first = cof[:, ::3] if adjugate else cof[:, :3]
    return cof.view(M.shape), (m[:, :3] * first).sum(-1).view(M.shape[:-2])


def inv_3x3(M: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` invertible matrices -> their inverses (the adjugate over the determinant)."""
    adj, det = cofactors_3x3(M, adjugate=True)
    return adj / det[..., None, None]


def solve_3x3(M: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``M (*, 3, 3)`` invertible, ``b (*, 3)`` -> ``x (*, 3)`` with ``M x = b`` (Cramer's rule)."""
    cof, det = cofactors_3x3(M)
    return (cof * b[..., :, None]).sum(-2) / det[..., None]


def _solve_spd_unrolled(H: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Gauss-Jordan elimination on ``[H | b]``, one whole-matrix update per pivot (no pivoting:
    ``H`` is positive definite): ``n`` rank-one updates of about eight ops each."""
    n = H.shape[-1]
    M = torch.cat([H, b[..., None]], dim=-1)                 # (*, n, n + 1)
    eye = torch.eye(n, dtype=H.dtype, device=H.device)
    for k in range(n):
        row = M[..., k:k + 1, :] / M[..., k:k + 1, k:k + 1]  # (*, 1, n + 1), pivot 1
        M = M - (M[..., :, k:k + 1] - eye[:, k:k + 1]) * row
    return M[..., :, n]


def solve_spd(H: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``H (*, n, n)`` symmetric positive definite, ``b (*, n)`` -> ``x (*, n)`` with ``H x = b``."""
    if exporting():
        return _solve_spd_unrolled(H, b)
    return torch.linalg.solve(H, b[..., None])[..., 0]


__all__ = ["exporting", "constant_on", "gather_columns", "cofactors_3x3", "inv_3x3", "solve_3x3", "solve_spd"]
