"""AMASS-format motion files (``.npz``): poses for synthetic training when a user has them.

Keys: ``poses`` ``[T, 156]`` (SMPL-H) or ``[T, 72]`` (SMPL) axis-angle, the first 66 being
SMPL's global orientation + 21 body joints; ``trans`` ``[T, 3]`` metres; ``betas`` ``[S]``;
``mocap_framerate`` (or ``mocap_frame_rate``). AMASS's world is z up, like this package's, so its
global orientations are world-frame orientations as they stand.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from fusion_model.rotations import axis_angle_to_matrix
from fusion_model.synth.generator import PoseSource


@dataclass(frozen=True)
class AmassMotion:
    """One AMASS sequence: ``global_orient [T, 3]``, ``body_pose [T, 21, 3]`` (axis-angle),
    ``transl [T, 3]`` metres, world z up; ``betas [S]``; ``fps``."""

    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray
    betas: np.ndarray
    fps: float
    source: str


def read_amass(path: str | Path) -> AmassMotion:
    """Read one AMASS ``.npz``; errors name the file and key."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such AMASS file")
    with np.load(path, allow_pickle=False) as z:
        if "poses" not in z.files:
            raise ValueError(f"{path}: missing key 'poses' (an AMASS file has poses [T, 156] or [T, 72])")
        poses = z["poses"].astype(np.float32)
        if poses.ndim != 2 or poses.shape[1] < 66:
            raise ValueError(f"{path}: key 'poses': expected shape [T, 156] or [T, 72], got {list(poses.shape)}")
        T = poses.shape[0]
        trans = z["trans"].astype(np.float32) if "trans" in z.files else np.zeros((T, 3), np.float32)
        if trans.shape != (T, 3):
            raise ValueError(f"{path}: key 'trans': expected shape [{T}, 3], got {list(trans.shape)}")
        betas = z["betas"].astype(np.float32).reshape(-1) if "betas" in z.files else np.zeros(10, np.float32)
        fps_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in z.files), None)
        fps = float(z[fps_key]) if fps_key else 30.0
    if not np.isfinite(poses[:, :66]).all():
        raise ValueError(f"{path}: key 'poses': non-finite values")
    return AmassMotion(poses[:, :3], poses[:, 3:66].reshape(T, 21, 3), trans, betas, fps, str(path))


def amass_pose_source(paths: Iterable[str | Path], stride: int = 4) -> PoseSource:
    """Poses from AMASS files for :class:`~fusion_model.synth.generator.SynthGenerator`, every ``stride``-th frame."""
    go, bp = [], []
    for p in paths:
        m = read_amass(p)
        go.append(axis_angle_to_matrix(torch.as_tensor(m.global_orient[::stride], dtype=torch.float64)).numpy())
        bp.append(m.body_pose[::stride])
    if not go:
        raise ValueError("amass_pose_source: no files given")
    return PoseSource(np.concatenate(go), np.concatenate(bp))
