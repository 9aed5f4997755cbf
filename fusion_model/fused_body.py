"""The typed result of fusing one frame's views: one body in the world frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class FusedBody:
    """Fused bodies, world frame (z up), metres; ``B`` frames or people, ``V`` view slots.

    Attributes:
        global_orient: ``[B, 3, 3]`` world-from-body root rotation (``R_world``, see
            ``docs/conventions.md``): ``model(global_orient, body_pose, betas, transl)`` gives
            world-frame vertices and joints.
        body_pose: ``[B, 21, 3, 3]`` rotations of joints 1..21 relative to their parents
            (hands 22, 23 at identity).
        betas: ``[B, S]`` shape coefficients of the body model the checkpoint was trained for.
        transl: ``[B, 3]`` metres, world; root position = ``J_pelvis(betas) + transl``.
        view_weights: ``[B, V]`` the network's softmax weight per view (0 for missing views).
        joints: ``[B, 24, 3]`` metres, world frame, SMPL's joint order.
        vertices: ``[B, Vb, 3]`` metres, world frame, or ``None`` when not asked for.
    """

    global_orient: torch.Tensor
    body_pose: torch.Tensor
    betas: torch.Tensor
    transl: torch.Tensor
    view_weights: torch.Tensor
    joints: torch.Tensor
    vertices: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return int(self.global_orient.shape[0])

    def numpy(self) -> dict[str, np.ndarray]:
        """All fields as float32 numpy arrays (``vertices`` only when present)."""
        out = {k: getattr(self, k) for k in ("global_orient", "body_pose", "betas", "transl", "view_weights", "joints", "vertices")}
        return {k: v.detach().cpu().float().numpy() for k, v in out.items() if v is not None}

    @staticmethod
    def cat(parts: list[FusedBody]) -> FusedBody:
        """Consecutive batches of the same views -> one batch (``vertices`` kept where all have them)."""
        fields = parts[0].__dict__.keys()
        return FusedBody(**{k: (None if any(getattr(p, k) is None for p in parts)
                                else torch.cat([getattr(p, k) for p in parts])) for k in fields})

    def __getitem__(self, index: int | slice) -> FusedBody:
        """Frames ``index`` (keeps the batch dimension for slices)."""
        if isinstance(index, int):
            index = slice(index, index + 1 if index != -1 else None)
        return FusedBody(**{k: (None if v is None else v[index]) for k, v in self.__dict__.items()})
