"""Pose correctives (SMPL's ``posedirs``) for the stand-in, fitted to dual-quaternion skinning.

Linear blend skinning collapses a bent elbow or knee and pinches a twisted forearm ("candy
wrapper"); dual-quaternion skinning (Kavan et al. 2008) keeps their volume. SMPL learns pose
blend shapes from scans; the stand-in learns them, the same way in SMPL's linear form, from
dual-quaternion skinning of its own mesh: for each joint, a fixed set of rotations of that joint
alone is skinned both ways, the difference is taken back to the rest pose through the linear
blend, and a ridge regression on SMPL's pose features (``R - I`` of that joint, 9 numbers) gives
that joint's 9 columns of ``posedirs``. With one joint rotated, every vertex blends just two
transforms (the identity and that joint's rotation), which makes each fit exact and cheap.

Only the limbs' distal joints (:data:`CORRECTED_JOINTS`: knees, ankles, feet, elbows, wrists,
hands) get correctives. At the hips, shoulders and along the spine the blend regions are wide
and dual-quaternion skinning bulges (a sitting pose would stretch the seat), so those joints
keep plain linear blend skinning: their posedirs columns are zero.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial.transform import Rotation

from fusion_model.skeleton import JOINT_NAMES, MIRROR, NUM_JOINTS, PARENTS
from fusion_model.standin._anatomy import REST_JOINTS

NUM_POSE_BASIS = 9 * (NUM_JOINTS - 1)
CORRECTED_JOINTS: tuple[int, ...] = tuple(
    JOINT_NAMES.index(f"{side}_{part}")
    for part in ("knee", "ankle", "foot", "elbow", "wrist", "hand") for side in ("left", "right")
)
"""Joints whose rotations have pose correctives (see the module docstring)."""
SAMPLE_ANGLES_DEG: tuple[float, ...] = (15.0, 30.0, 45.0, 60.0, 90.0)
"""Rotation angles the correctives are fitted at (about each of 26 axes)."""
_RIDGE = 1e-3


def _sample_rotations() -> np.ndarray:
    """``(K, 3, 3)`` fixed rotations: 26 axes (the cube's faces, edges and corners) times SAMPLE_ANGLES_DEG.

    The axis set is closed under every sign flip, so a left joint's fit is exactly the mirror
    image of its right twin's; small angles are sampled more densely, where poses mostly are.
    """
    axes = np.array([p for p in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(p)])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.radians(np.array(SAMPLE_ANGLES_DEG))
    return Rotation.from_rotvec((axes[:, None, :] * angles[None, :, None]).reshape(-1, 3)).as_matrix()


def _subtree(joint: int) -> list[int]:
    out = [joint]
    for j in range(NUM_JOINTS):
        if PARENTS[j] in out:
            out.append(j)
    return out


def _dqs_two(rest: np.ndarray, s: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """Dual-quaternion blend of the identity (weight ``1 - s``) and ``(rot, trans)`` (weight ``s``)."""
    qx, qy, qz, qw = Rotation.from_matrix(rot).as_quat()  # scipy: xyzw
    if qw < 0:  # the shorter way round, on the identity's side
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    real_v = np.array([qx, qy, qz])
    dual_w = -0.5 * trans @ real_v
    dual_v = 0.5 * (qw * trans + np.cross(trans, real_v))
    bw = (1.0 - s) + s * qw  # blended real part, scalar and vector
    bv = s[:, None] * real_v[None]
    dw = s * dual_w
    dv = s[:, None] * dual_v[None]
    norm = np.sqrt(bw**2 + (bv**2).sum(axis=1))
    bw, bv, dw, dv = bw / norm, bv / norm[:, None], dw / norm, dv / norm[:, None]
    # Kavan et al.'s transform of a point by a (normalised) dual quaternion.
    t = 2.0 * (bw[:, None] * dv - dw[:, None] * bv + np.cross(bv, dv))
    return rest + 2.0 * np.cross(bv, np.cross(bv, rest) + bw[:, None] * rest) + t


def pose_correctives(vertices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``(V, 3, 207)`` SMPL-layout posedirs for rest ``vertices (V, 3)`` and skinning ``weights (V, 24)``.

    Column ``9 * (j - 1) + m`` multiplies entry ``m`` (row-major) of ``R_j - I`` for joint ``j``,
    as in SMPL. Metres.
    """
    rots = _sample_rotations()
    features = (rots - np.eye(3)).reshape(len(rots), 9)
    solve = np.linalg.solve(features.T @ features + _RIDGE * np.eye(9), features.T)  # (9, K)
    posedirs = np.zeros((len(vertices), 3, NUM_POSE_BASIS))
    for joint in CORRECTED_JOINTS:
        s = weights[:, _subtree(joint)].sum(axis=1)
        blended = np.flatnonzero((s > 1e-9) & (s < 1.0 - 1e-9))
        if len(blended) == 0:
            continue
        sb, rest = s[blended], vertices[blended]
        centre = REST_JOINTS[joint]
        residuals = np.empty((len(rots), len(blended), 3))
        for k, rot in enumerate(rots):
            trans = centre - rot @ centre  # rotation about the joint's rest position
            target = _dqs_two(rest, sb, rot, trans)
            # Back to the rest pose through the linear blend: M p + s t = target.
            m = (1.0 - sb)[:, None, None] * np.eye(3) + sb[:, None, None] * rot
            unposed = np.linalg.solve(m, (target - sb[:, None] * trans)[..., None])[..., 0]
            residuals[k] = unposed - rest
        coeffs = np.einsum("mk,kvc->vcm", solve, residuals)  # (Vb, 3, 9)
        posedirs[blended, :, 9 * (joint - 1): 9 * joint] = coeffs
    return posedirs


def symmetrize_posedirs(posedirs: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """Average ``posedirs (V, 3, 207)`` with its left/right mirror image (``mirror``: vertex map).

    Mirroring (x -> -x) takes joint ``j``'s rotation ``R`` to ``S R S`` of joint ``MIRROR[j]``, with
    ``S = diag(-1, 1, 1)``: feature entry ``(a, b)`` changes sign by ``S_aa S_bb``, and every
    corrective's x component changes sign.
    """
    sign = np.array([-1.0, 1.0, 1.0])
    feature_sign = np.outer(sign, sign).ravel()  # (9,)
    cols = np.concatenate([9 * (MIRROR[j] - 1) + np.arange(9) for j in range(1, NUM_JOINTS)])
    mirrored = posedirs[mirror][:, :, cols] * sign[None, :, None] * np.tile(feature_sign, NUM_JOINTS - 1)
    return 0.5 * (posedirs + mirrored)
