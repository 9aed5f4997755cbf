"""Rotation conversions, batched over any leading shape, differentiable (torch).

Thin wrappers over roma so that the whole package uses one convention:

Convention:
    * Rotation matrices act on column vectors: ``x' = R @ x``.
    * Quaternions are **wxyz** (scalar first, like kornia and viser). roma and
      pycolmap use xyzw: convert only at that boundary (``quat_wxyz_to_xyzw``).
      A caller passing xyzw gets a valid-looking rotation and no error.
    * Axis-angle is a rotation vector: unit axis times angle in radians, ``(*, 3)``.
    * 6D (Zhou et al. 2019) is the first two **columns** of the matrix,
      concatenated: ``r6d = [R[:, 0], R[:, 1]]``, ``(*, 6)``. Back to a matrix by
      Gram-Schmidt: ``b1 = a1/|a1|``, ``b2 = normalise(a2 - (b1.a2) b1)``, ``b3 = b1 x b2``.
"""

from __future__ import annotations

import roma
import torch

from fusion_model.linalg import cofactors_3x3, exporting

__all__ = [
    "matrix_to_rot6d", "rot6d_to_matrix", "axis_angle_to_matrix", "matrix_to_axis_angle",
    "quat_wxyz_to_matrix", "matrix_to_quat_wxyz", "axis_angle_to_quat_wxyz",
    "quat_wxyz_to_axis_angle", "quat_wxyz_to_xyzw", "quat_xyzw_to_wxyz", "geodesic_angle",
    "nearest_rotation",
]


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` rotation matrices -> ``(*, 6)``: columns 0 and 1, concatenated."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rot6d_to_matrix(r6d: torch.Tensor) -> torch.Tensor:
    """``(*, 6)`` -> ``(*, 3, 3)`` rotation matrices by Gram-Schmidt (see module doc)."""
    # roma.special_gramschmidt takes the two vectors as the columns of (*, 3, 2).
    return roma.special_gramschmidt(torch.stack([r6d[..., :3], r6d[..., 3:]], dim=-1))


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """``(*, 3)`` rotation vectors (radians) -> ``(*, 3, 3)``; equals ``cv2.Rodrigues``."""
    return roma.rotvec_to_rotmat(rotvec)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` -> ``(*, 3)`` rotation vectors with angle in [0, pi]."""
    return roma.rotmat_to_rotvec(R)


def quat_wxyz_to_xyzw(q_wxyz: torch.Tensor) -> torch.Tensor:
    """Reorder ``(*, 4)`` quaternions from wxyz to xyzw (pycolmap, roma, scipy)."""
    return roma.quat_wxyz_to_xyzw(q_wxyz)


def quat_xyzw_to_wxyz(q_xyzw: torch.Tensor) -> torch.Tensor:
    """Reorder ``(*, 4)`` quaternions from xyzw to wxyz (this package's order)."""
    return roma.quat_xyzw_to_wxyz(q_xyzw)


def quat_wxyz_to_matrix(q_wxyz: torch.Tensor) -> torch.Tensor:
    """``(*, 4)`` quaternions, wxyz, normalised here -> ``(*, 3, 3)``."""
    return roma.unitquat_to_rotmat(roma.quat_normalize(roma.quat_wxyz_to_xyzw(q_wxyz)))


def matrix_to_quat_wxyz(R: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` -> ``(*, 4)`` unit quaternions, wxyz, with w >= 0."""
    q = roma.quat_xyzw_to_wxyz(roma.rotmat_to_unitquat(R))
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_quat_wxyz(rotvec: torch.Tensor) -> torch.Tensor:
    """``(*, 3)`` rotation vectors -> ``(*, 4)`` unit quaternions, wxyz."""
    return roma.quat_xyzw_to_wxyz(roma.rotvec_to_unitquat(rotvec))


def quat_wxyz_to_axis_angle(q_wxyz: torch.Tensor) -> torch.Tensor:
    """``(*, 4)`` quaternions, wxyz -> ``(*, 3)`` rotation vectors."""
    return roma.unitquat_to_rotvec(roma.quat_normalize(roma.quat_wxyz_to_xyzw(q_wxyz)))


def _svd_nearest_rotation(M: torch.Tensor) -> torch.Tensor:
    U, _, Vh = torch.linalg.svd(M)
    det = torch.det(U @ Vh)
    U = torch.cat([U[..., :2], U[..., 2:] * det[..., None, None]], dim=-1)
    return U @ Vh


def nearest_rotation(M: torch.Tensor, iterations: int = 6) -> torch.Tensor:
    """``(*, 3, 3)`` matrices -> the nearest rotations (Frobenius norm; ``roma.special_procrustes``).

    Newton's iteration for the polar factor, ``X <- (X + X^-T) / 2`` from ``M / det(M)^(1/3)``
    (Higham 1986), with the inverse transpose in closed form (cofactors: cross products of the
    columns): quadratic convergence, so 6 steps reach float precision for matrices up to a
    condition number of about 10 (a noisy view's worst part fits reach 6; 4 steps stopped short
    there and sent whole batches to the SVD), and about 40 elementwise ops replace a batched SVD
    (5x faster for 256 x 22 matrices). Matrices that are not near a rotation (``det <= 0``: a
    reflection, a degenerate or zero matrix; or not converged, badly conditioned) take the SVD
    with the sign fix instead; in an export (no SVD operator in ONNX) they take the
    Gram-Schmidt rotation of their first two columns, a rotation but not the nearest one.
    """
    cof, det = cofactors_3x3(M)
    ok = det > 1e-12 * M.pow(2).sum((-1, -2)).pow(1.5).clamp_min(1e-30)
    scale = det.clamp_min(1e-30).pow(1.0 / 3.0)[..., None, None]
    X = M / scale
    for i in range(iterations):
        cof, det = (cof / scale.pow(2), det / scale[..., 0, 0].pow(3)) if i == 0 else cofactors_3x3(X)
        X = 0.5 * (X + cof / det[..., None, None])
    eye = torch.eye(3, dtype=M.dtype, device=M.device)
    ok = ok & ((X.transpose(-1, -2) @ X - eye).abs().amax((-1, -2)) < 1e-4)
    if exporting():
        return torch.where(ok[..., None, None], X, roma.special_gramschmidt(M[..., :2]))
    if not bool(ok.all()):
        X = torch.where(ok[..., None, None], X, _svd_nearest_rotation(M))
    return X


def geodesic_angle(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Angle in radians of ``R1^T R2`` for ``(*, 3, 3)`` pairs: the rotation error, ``(*)``."""
    return roma.rotmat_geodesic_distance(R1, R2)
