"""Optional pose-prior refinement: a small denoiser on the fused body pose.

An MLP maps the 21 body-joint rotations (6D, ``[B, 126]``) to a residual 6D correction; trained
after the fusion network on its own fused outputs against the true poses, it pulls implausible
poses toward the motions it has seen. About 0.1 ms per frame; on with ``refine=True``
(``mvfuse eval --refine``), and its effect is measured there rather than assumed.
"""

from __future__ import annotations

import torch
from torch import nn

from fusion_model.rotations import matrix_to_rot6d, rot6d_to_matrix
from fusion_model.skeleton import NUM_BODY_JOINTS


class PosePrior(nn.Module):
    """Residual denoiser ``[B, 21, 3, 3] -> [B, 21, 3, 3]`` (rotations relative to parents)."""

    def __init__(self, hidden: int = 256) -> None:
        super().__init__()
        self.hidden = hidden
        n = 6 * NUM_BODY_JOINTS
        self.mlp = nn.Sequential(nn.Linear(n, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, n))
        nn.init.zeros_(self.mlp[-1].weight)        # starts as the identity map
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, body_pose: torch.Tensor) -> torch.Tensor:
        r6 = matrix_to_rot6d(body_pose).flatten(-2)
        return rot6d_to_matrix((r6 + self.mlp(r6)).unflatten(-1, (NUM_BODY_JOINTS, 6)))

    def config_dict(self) -> dict:
        return {"kind": "residual-mlp", "hidden": self.hidden}

    @classmethod
    def from_config_dict(cls, config: dict) -> PosePrior:
        if config.get("kind") != "residual-mlp":
            raise ValueError(f"prior: key 'kind': expected 'residual-mlp', got {config.get('kind')!r}")
        return cls(hidden=int(config.get("hidden", 256)))
