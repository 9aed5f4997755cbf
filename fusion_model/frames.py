"""The one place that relates SMPL's canonical body frame to the world frame.

SMPL's rest pose stands along +y (y up) facing +z, with the body's left along +x.
The package's world frame is z up (gravity along -z). ``WORLD_FROM_SMPL`` is the
rotation of +90 degrees about x that takes SMPL's y-up frame to z-up:

    x_world = WORLD_FROM_SMPL @ x_smpl,  so +y_smpl -> +z_world, +z_smpl -> -y_world.

A body with identity global orientation, expressed in the world, therefore stands
upright facing -y. See docs/conventions.md.
"""

from __future__ import annotations

import numpy as np
import torch

WORLD_FROM_SMPL_NP: np.ndarray = np.array(
    [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=np.float64
)
"""``(3, 3)`` rotation, SMPL canonical (y up) -> world (z up)."""


def world_from_smpl(dtype: torch.dtype = torch.float32, device: torch.device | str | None = None) -> torch.Tensor:
    """``WORLD_FROM_SMPL`` as a ``(3, 3)`` tensor."""
    return torch.as_tensor(WORLD_FROM_SMPL_NP, dtype=dtype, device=device)


def smpl_to_world_orient(global_orient_smpl: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` global orientation in SMPL's frame -> the same body's orientation in the world.

    Vertices posed in SMPL's frame ``v`` appear in the world at ``WORLD_FROM_SMPL @ v``, so the
    world-frame root rotation is ``WORLD_FROM_SMPL @ R``.
    """
    return world_from_smpl(global_orient_smpl.dtype, global_orient_smpl.device) @ global_orient_smpl


def world_to_smpl_orient(global_orient_world: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`smpl_to_world_orient`: ``WORLD_FROM_SMPL^T @ R``."""
    return world_from_smpl(global_orient_world.dtype, global_orient_world.device).T @ global_orient_world
