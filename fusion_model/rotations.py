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

from fusion_model.linalg import cofactors_3x3, constant_on, exporting

__all__ = [
    "matrix_to_rot6d", "rot6d_to_matrix", "axis_angle_to_matrix", "matrix_to_axis_angle",
    "quat_wxyz_to_matrix", "matrix_to_quat_wxyz", "axis_angle_to_quat_wxyz",
    "quat_wxyz_to_axis_angle", "quat_wxyz_to_xyzw", "quat_xyzw_to_wxyz", "geodesic_angle",
    "nearest_rotation", "rotation_exp", "rotation_log",
]


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` rotation matrices -> ``(*, 6)``: columns 0 and 1, concatenated."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rot6d_to_matrix(r6d: torch.Tensor) -> torch.Tensor:
    """``(*, 6)`` -> ``(*, 3, 3)`` rotation matrices by Gram-Schmidt (see module doc)."""
    # roma.special_gramschmidt's steps, on the two halves as they are: roma flattens the batch
    # dims and restores them from Python sizes, which a traced ONNX export can freeze to the
    # example's batch (it did, in the whole fusion graph).
    b1 = torch.nn.functional.normalize(r6d[..., :3], dim=-1)
    a2 = r6d[..., 3:]
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2, dim=-1)], dim=-1)


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """``(*, 3)`` rotation vectors (radians) -> ``(*, 3, 3)``; equals ``cv2.Rodrigues``."""
    return roma.rotvec_to_rotmat(rotvec)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` -> ``(*, 3)`` rotation vectors with angle in [0, pi]: :func:`rotation_log`
    (roma's ``rotmat_to_rotvec`` gives the same to float rounding, 3.6e-7 in float32, at 1.45x
    the time for one frame's 22 rotations and 1.2x batched; ``tests/test_rotations.py`` checks
    both against scipy)."""
    return rotation_log(R)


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


_SVD_MATRICES = 128
"""Up to this many matrices per call :func:`nearest_rotation` takes the SVD eagerly (in double),
above it the iteration (torch 2.13 on this project's 2-core machine, near-rotation inputs, one
thread: 0.19 against 0.42 ms for 22 matrices, 0.25 against 0.46 for 44, 0.57 against 0.55 for
132; 30 against 13 ms for 11,264)."""


def nearest_rotation(M: torch.Tensor, iterations: int = 5) -> torch.Tensor:
    """``(*, 3, 3)`` matrices -> the nearest rotations (Frobenius norm; ``roma.special_procrustes``).

    Newton's iteration for the polar factor with determinant scaling (Higham 1986; Byers & Xu
    2008), ``X <- (g X + (g X)^-T) / 2``, ``g = det(X)^(-1/3)``, the inverse transpose in closed
    form (cofactors over the determinant, which also gives ``g``): 5 steps reach float precision
    up to a condition number of about 100 (measured; the unscaled iteration needed 6 for 10, and
    a noisy view's worst part fits reach 6), in about 100 elementwise ops, against a batched SVD
    that is a few ops but slower per matrix, and absent from ONNX. So eagerly a few matrices
    (up to :data:`_SVD_MATRICES`: one frame's fits of up to five views) take the SVD with the
    sign fix, and so do matrices that are not near a rotation (``det <= 0``: a reflection, a
    degenerate or zero matrix; or not converged); in an export the latter take the Gram-Schmidt
    rotation of their first two columns, a rotation but not the nearest one.
    """
    if not exporting() and M.numel() <= 9 * _SVD_MATRICES:      # (a size test would fix an export's batch)
        # In double: LAPACK's float32 SVD is ten times less exact than the float32 iteration
        # (1.5e-6 against 1.4e-7 on the fits' matrices), and the two paths must agree (a live
        # frame fuses as its batch does).
        return _svd_nearest_rotation(M.double()).to(M.dtype)
    return _polar_newton(M, iterations)


def _polar_newton(M: torch.Tensor, iterations: int = 5) -> torch.Tensor:
    """:func:`nearest_rotation` by the iteration (its doc), the SVD or Gram-Schmidt where that
    does not apply."""
    X = M
    for i in range(iterations):
        cof, det = cofactors_3x3(X)
        if i == 0:
            ok = det > 1e-12 * M.pow(2).sum((-1, -2)).pow(1.5).clamp_min(1e-30)
        g = det.clamp_min(1e-30).pow(-1.0 / 3.0)[..., None, None]
        X = 0.5 * (g * X + cof / (g * det[..., None, None]))
    eye = torch.eye(3, dtype=M.dtype, device=M.device)
    ok = ok & ((X.transpose(-1, -2) @ X - eye).abs().amax((-1, -2)) < 1e-4)
    if exporting():
        # Nudged toward the identity's columns so that a zero or rank-one matrix gets one too.
        return torch.where(ok[..., None, None], X, roma.special_gramschmidt(M[..., :2] + 1e-6 * eye[:, :2]))
    if not bool(ok.all()):
        X = torch.where(ok[..., None, None], X, _svd_nearest_rotation(M))
    return X


# The skew matrix [w]_x, row-major, as indices into the 7-vector [0, w, -w].
_HAT = torch.tensor([0, 6, 2, 3, 0, 4, 5, 1, 0])


def rotation_exp(rotvec: torch.Tensor) -> torch.Tensor:
    """``(*, 3)`` rotation vectors -> ``(*, 3, 3)`` (Rodrigues: ``I + sin(a)/a K + (1 - cos a)/a^2 K^2``,
    ``K = [w]_x``); equal to :func:`axis_angle_to_matrix` to float rounding, in 22 tensor ops
    instead of roma's 58, which at one frame per call is what the view fusion's time is."""
    angle = rotvec.norm(dim=-1, keepdim=True)[..., None]                          # (*, 1, 1)
    hat = torch.cat([torch.zeros_like(rotvec[..., :1]), rotvec, -rotvec], dim=-1)
    K = hat.index_select(-1, constant_on(_HAT, rotvec.device)).unflatten(-1, (3, 3))
    small = angle < 1e-4
    a2 = angle.clamp_min(1e-4).pow(2)
    sinc = torch.where(small, 1.0 - a2 / 6.0, torch.sin(angle) / angle.clamp_min(1e-4))
    cosc = torch.where(small, 0.5 - a2 / 24.0, (1.0 - torch.cos(angle)) / a2)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    return eye + sinc * K + cosc * (K @ K)


# The axes 0, 1, 2 (for a one-hot of an argmax over them).
_AXES = torch.arange(3)


def rotation_log(R: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` rotations -> ``(*, 3)`` rotation vectors, angle in [0, pi]: the inverse of
    :func:`rotation_exp`, equal to roma's ``rotmat_to_rotvec`` to float rounding, in about 45
    tensor ops instead of roma's 110 (through a quaternion; 0.19 against 0.27 ms for 22
    matrices, one thread), which at one frame per call is the view fusion's time.

    The angle is ``atan2(|w|, (tr R - 1) / 2)`` with ``w = vee(R - R^T) / 2 = sin(a) axis``
    (accurate at every angle, unlike ``acos``); the vector is ``a / sin(a) w``. Past 90 deg the
    axis comes from the symmetric part instead, ``(R + R^T) / 2 - cos(a) I = (1 - cos a) axis
    axis^T`` (its largest diagonal entry's column, signed like ``w``): near 180 deg ``w``
    vanishes and its direction is rounding.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (row.unbind(-1) for row in R.unbind(-2))
    w = 0.5 * torch.stack([r21 - r12, r02 - r20, r10 - r01], dim=-1)
    diag = torch.stack([r00, r11, r22], dim=-1)
    cos = 0.5 * (diag.sum(-1, keepdim=True) - 1.0)
    sin = w.norm(dim=-1, keepdim=True)
    angle = torch.atan2(sin, cos)
    small = sin < 1e-4
    # a / sin(a), its series below the threshold (there cos > 0: a < 1e-4 rad).
    scale = torch.where(small, 1.0 + sin.pow(2) / 6.0, angle / sin.clamp_min(1e-4))
    # Past 90 deg: the column k of B = (R + R^T) / 2 - cos I with the largest diagonal entry,
    # (R e_k + R^T e_k) / 2 - cos e_k (no transpose: ONNX Runtime's is slow on small matrices).
    e = ((diag - cos).argmax(-1, keepdim=True) == constant_on(_AXES, R.device)).to(R.dtype)   # (*, 3) one-hot
    col = 0.5 * ((R * e[..., None, :]).sum(-1) + (R * e[..., :, None]).sum(-2)) - cos * e      # (*, 3), |col| > 0
    axis = col * torch.where((col * w).sum(-1, keepdim=True) < 0, -angle, angle) / col.norm(dim=-1, keepdim=True)
    return torch.where(cos < 0, axis, scale * w)


def geodesic_angle(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Angle in radians of ``R1^T R2`` for ``(*, 3, 3)`` pairs: the rotation error, ``(*)``."""
    return roma.rotmat_geodesic_distance(R1, R2)
