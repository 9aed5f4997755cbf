"""Posing a fixed subset of a body model's vertices, fast, for training and synthesis.

The fusion network only ever sees (and is supervised on) the subsampled vertices, so synthetic
batches pose just those: the shape blend, pose correctives and skinning run on ``N`` rows
instead of all ``V``; the rest joints still come from the full mesh (through a joint regressor
folded into the shape basis once). Same maths as :func:`fusion_model.body.lbs.lbs`, checked
against it in ``tests/test_synth_posing.py``.
"""

from __future__ import annotations

import numpy as np
import torch

from fusion_model.body.lbs import forward_kinematics


class SubsetBody(torch.nn.Module):
    """Poses the vertices ``indices`` of an SMPL-format body (arrays in SMPL's y-up frame).

    ``arrays`` is anything with ``v_template [V,3]``, ``shapedirs [V,3,S]``, ``posedirs [V,3,207]``,
    ``J_regressor [24,V]``, ``weights [V,24]`` and ``parents`` (a
    :class:`fusion_model.body.arrays.BodyArrays`).
    """

    def __init__(self, arrays, indices: np.ndarray, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        idx = np.asarray(indices, dtype=np.int64)
        J = np.asarray(arrays.J_regressor, dtype=np.float64)
        vt = np.asarray(arrays.v_template, dtype=np.float64)
        sd = np.asarray(arrays.shapedirs, dtype=np.float64)
        t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)  # noqa: E731
        self.register_buffer("v_template", t(vt[idx]))
        self.register_buffer("shapedirs", t(sd[idx]))
        self.register_buffer("posedirs", t(np.asarray(arrays.posedirs)[idx]))
        self.register_buffer("weights", t(np.asarray(arrays.weights)[idx]))
        self.register_buffer("J_template", t(J @ vt))
        self.register_buffer("J_shapedirs", t(np.einsum("jv,vks->jks", J, sd)))
        self.parents = tuple(int(p) for p in arrays.parents)
        self.num_betas = int(sd.shape[2])

    def rest_joints(self, betas: torch.Tensor) -> torch.Tensor:
        """``[B, S']`` betas -> ``[B, 24, 3]`` rest joints, SMPL frame, metres."""
        S = betas.shape[-1]
        return self.J_template + torch.einsum("bs,jks->bjk", betas, self.J_shapedirs[..., :S])

    def joints(self, rot_mats: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
        """Posed joints only, ``[B, 24, 3]`` metres (no translation); cheap."""
        return forward_kinematics(rot_mats, self.rest_joints(betas), self.parents)[1]

    def forward(self, rot_mats: torch.Tensor, betas: torch.Tensor, transl: torch.Tensor | None = None,
                pose_correctives: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Pose the subset.

        Args:
            rot_mats: ``[B, 24, 3, 3]``; joint 0 is the global orientation in the frame the
                output should be in (e.g. world-frame orientation ``WORLD_FROM_SMPL @ R``).
            betas: ``[B, S']``.
            transl: optional ``[B, 3]`` added afterwards, metres.

        Returns:
            ``(points [B, N, 3], joints [B, 24, 3])`` metres.
        """
        B = rot_mats.shape[0]
        S = betas.shape[-1]
        v = self.v_template + torch.einsum("bs,vks->bvk", betas, self.shapedirs[..., :S])
        if pose_correctives:
            eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
            feat = (rot_mats[:, 1:] - eye).reshape(B, -1)
            v = v + torch.einsum("bp,vkp->bvk", feat, self.posedirs)
        transforms, joints = forward_kinematics(rot_mats, self.rest_joints(betas), self.parents)
        T = torch.einsum("vj,bjrc->bvrc", self.weights, transforms)          # [B, N, 3, 4]
        # Three fused multiply-adds, not N tiny 3x3 matmuls.
        pts = T[..., 0] * v[..., 0:1] + T[..., 1] * v[..., 1:2] + T[..., 2] * v[..., 2:3] + T[..., 3]
        if transl is not None:
            pts = pts + transl[:, None]
            joints = joints + transl[:, None]
        return pts, joints


def subsample_regressor(arrays, indices: np.ndarray) -> np.ndarray:
    """``[24, N]`` joint regressor on the subset: each full-mesh weight moved to its nearest subset vertex.

    Rows still sum to 1 (translation-equivariant), so joints regressed from a subsampled
    surface sit where the full regressor would put them, within the subsample spacing.
    """
    from scipy.spatial import cKDTree

    idx = np.asarray(indices, dtype=np.int64)
    vt = np.asarray(arrays.v_template, dtype=np.float64)
    J = np.asarray(arrays.J_regressor, dtype=np.float64)
    _, nearest = cKDTree(vt[idx]).query(vt)
    out = np.zeros((J.shape[0], len(idx)))
    np.add.at(out.T, nearest, J.T)
    return out / out.sum(1, keepdims=True)
