"""Fast SAM 3D Body's training-pair ``.npz`` format (its ``step1`` scripts), read and written.

Keys (``N`` samples, ``V`` view slots, ``P`` subsampled vertices):

* ``smpl_target_verts_sampled`` ``[N, V, P, 3]`` float32 metres: each view's subsampled surface,
  centroid removed (in its own camera frame in the original scripts);
* ``view_mask`` ``[N, V]`` bool; ``num_views_total`` ``[1]``;
* ``smpl_vert_sample_indices`` ``[P]``: the subsample, ids into the body model's vertices;
* ``gt_body_pose`` ``[N, 69]`` axis-angle (joints 1..23), ``gt_betas`` ``[N, 10]``,
  ``gt_global_orient`` ``[N, 3]`` axis-angle (optional; zeros when absent, as the original);
* ``smpl_joints_canonical`` ``[N, 24, 3]`` pelvis-centred joints with zero global orientation;
* optional ``smpl_joints_world`` ``[N, 24, 3]`` and ``supervision_mode`` ``[1]`` (0 = ground truth,
  1 = fitted).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

REQUIRED = ("smpl_target_verts_sampled", "view_mask", "smpl_vert_sample_indices", "gt_body_pose", "gt_betas")


@dataclass(frozen=True)
class TrainingPairs:
    """Contents of a training-pair file (shapes in the module doc)."""

    points: np.ndarray
    mask: np.ndarray
    indices: np.ndarray
    body_pose: np.ndarray         # [N, 21, 3] axis-angle, joints 1..21
    betas: np.ndarray
    global_orient: np.ndarray     # [N, 3] axis-angle
    joints_canonical: np.ndarray | None
    source: str

    def __len__(self) -> int:
        return int(self.points.shape[0])


def read_training_pairs(path: str | Path) -> TrainingPairs:
    """Read and validate one training-pair file; errors name the file and key."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such training-pair file")
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in REQUIRED if k not in z.files]
        if missing:
            raise ValueError(f"{path}: missing key(s) {missing} (a Fast SAM 3D Body training-pair file has {list(REQUIRED)})")
        pts = z["smpl_target_verts_sampled"].astype(np.float32)
        if pts.ndim != 4 or pts.shape[-1] != 3:
            raise ValueError(f"{path}: key 'smpl_target_verts_sampled': expected shape [N, V, P, 3], got {list(pts.shape)}")
        N, V, P, _ = pts.shape
        mask = z["view_mask"].astype(bool)
        idx = z["smpl_vert_sample_indices"].astype(np.int64)
        bp = z["gt_body_pose"].astype(np.float32)
        betas = z["gt_betas"].astype(np.float32)
        go = z["gt_global_orient"].astype(np.float32) if "gt_global_orient" in z.files else np.zeros((N, 3), np.float32)
        jc = z["smpl_joints_canonical"].astype(np.float32) if "smpl_joints_canonical" in z.files else None
    for key, arr, want in (("view_mask", mask, (N, V)), ("smpl_vert_sample_indices", idx, (P,)),
                           ("gt_global_orient", go, (N, 3))):
        if arr.shape != want:
            raise ValueError(f"{path}: key '{key}': expected shape {list(want)}, got {list(arr.shape)}")
    if bp.shape not in ((N, 69), (N, 63)):
        raise ValueError(f"{path}: key 'gt_body_pose': expected shape [{N}, 69] or [{N}, 63], got {list(bp.shape)}")
    if betas.ndim != 2 or betas.shape[0] != N:
        raise ValueError(f"{path}: key 'gt_betas': expected shape [{N}, S], got {list(betas.shape)}")
    if not mask.any(1).all():
        raise ValueError(f"{path}: key 'view_mask': {int((~mask.any(1)).sum())} sample(s) have no view")
    if not np.isfinite(pts[mask]).all():
        raise ValueError(f"{path}: key 'smpl_target_verts_sampled': non-finite values in available views")
    return TrainingPairs(pts, mask, idx, bp[:, :63].reshape(N, 21, 3), betas, go, jc, str(path))


def write_training_pairs(path: str | Path, points: np.ndarray, mask: np.ndarray, indices: np.ndarray,
                         body_pose: np.ndarray, betas: np.ndarray, global_orient: np.ndarray,
                         joints_canonical: np.ndarray, joints_world: np.ndarray | None = None) -> Path:
    """Write a training-pair file in the same format (``body_pose`` ``[N, 21, 3]`` or ``[N, 69]``)."""
    N = points.shape[0]
    bp = np.asarray(body_pose, np.float32).reshape(N, -1)
    if bp.shape[1] == 63:
        bp = np.concatenate([bp, np.zeros((N, 6), np.float32)], axis=1)     # hands at identity
    out = {
        "smpl_target_verts_sampled": np.asarray(points, np.float32),
        "view_mask": np.asarray(mask, bool),
        "num_views_total": np.array([points.shape[1]]),
        "smpl_vert_sample_indices": np.asarray(indices, np.int64),
        "smpl_joints_canonical": np.asarray(joints_canonical, np.float32),
        "gt_body_pose": bp,
        "gt_betas": np.asarray(betas, np.float32),
        "gt_global_orient": np.asarray(global_orient, np.float32),
        "supervision_mode": np.array([0]),
    }
    if joints_world is not None:
        out["smpl_joints_world"] = np.asarray(joints_world, np.float32)
    path = Path(path)
    np.savez(path, **out)
    return path
