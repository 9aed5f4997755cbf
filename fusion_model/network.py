"""The fusion network: shared per-view encoder, confidence-weighted pooling, parameter decoder.

Per view, the subsampled surface (``[N, 3]`` metres, canonical frame, see
:mod:`fusion_model.canonical`) is flattened and encoded by one shared MLP
(``3N -> 512 -> 256``). A confidence head gives one logit per view; a softmax over the
available views (masked, order-invariant) weights the view features, and their weighted sum is
decoded to 6D rotations (global orientation in the canonical frame + 21 body joints) and
shape coefficients. With one available view the weight is exactly 1, so the fused output equals
the single-view path bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from fusion_model._checks import check_shape
from fusion_model.rotations import rot6d_to_matrix
from fusion_model.skeleton import NUM_BODY_JOINTS

_IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes of the fusion network (stored in checkpoints)."""

    num_points: int = 1000
    hidden: int = 512
    feature: int = 256
    decoder_hidden: int = 512
    num_betas: int = 10
    view_dims: int = 3
    """Per-view inputs besides the points: the camera's viewing direction toward the body, in
    the canonical frame (3), which tells the encoder which side of the body each view sees."""


@dataclass(frozen=True)
class NetworkOutput:
    """Raw network output, canonical frame.

    Attributes:
        global_orient: ``[B, 3, 3]`` root orientation, canonical frame.
        body_pose: ``[B, 21, 3, 3]`` joint rotations relative to their parents.
        betas: ``[B, num_betas]``.
        view_weights: ``[B, V]`` softmax weights, 0 for masked views, rows sum to 1.
        view_logits: ``[B, V]`` confidence logits (``-inf`` for masked views).
    """

    global_orient: torch.Tensor
    body_pose: torch.Tensor
    betas: torch.Tensor
    view_weights: torch.Tensor
    view_logits: torch.Tensor


class _Encoder(nn.Module):
    """``in -> hidden -> feature`` MLP with a linear skip path: ``f = W2 gelu(h) + Ws h``, ``h = W1 x``.

    The linear path makes the confidence-weighted sum of view features contain the code of the
    confidence-weighted mean surface (so the fusion can always do what naive averaging does, with
    learned weights); the nonlinear path carries what averaging cannot (which parts a view sees).
    """

    def __init__(self, n_in: int, hidden: int, feature: int) -> None:
        super().__init__()
        self.inp = nn.Linear(n_in, hidden)
        self.out = nn.Linear(hidden, feature)
        self.skip = nn.Linear(hidden, feature, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        return self.out(torch.nn.functional.gelu(h)) + self.skip(h)


class FusionNet(nn.Module):
    """Order-invariant fusion of 1..V views' canonical surfaces into body parameters."""

    def __init__(self, config: NetworkConfig = NetworkConfig()) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = _Encoder(3 * c.num_points + c.view_dims, c.hidden, c.feature)
        self.confidence = nn.Sequential(nn.Linear(c.feature, 64), nn.GELU(), nn.Linear(64, 1))
        self.num_out = 6 * (1 + NUM_BODY_JOINTS) + c.num_betas
        self.decoder = nn.Sequential(
            nn.Linear(c.feature + 1, c.decoder_hidden), nn.GELU(),
            nn.Linear(c.decoder_hidden, c.decoder_hidden), nn.GELU(),
            nn.Linear(c.decoder_hidden, self.num_out),
        )
        # Start at identity rotations and mean shape: the last layer adds a residual to them.
        bias = torch.zeros(self.num_out)
        bias[: 6 * (1 + NUM_BODY_JOINTS)] = torch.tensor(_IDENTITY_6D).repeat(1 + NUM_BODY_JOINTS)
        self.register_buffer("out_bias", bias, persistent=False)
        nn.init.zeros_(self.decoder[-1].weight)
        nn.init.zeros_(self.decoder[-1].bias)

    def encode(self, points: torch.Tensor, mask: torch.Tensor | None = None,
               view_dirs: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B, V, N, 3]`` canonical points (+ ``[B, V, 3]`` viewing directions) -> features
        ``[B, V, F]`` and logits ``[B, V]``.

        With ``mask`` only the available views are encoded (others get zero features): less work
        when many slots are empty (training batches).
        """
        check_shape(points, ["B", "V", self.config.num_points, 3], "points")
        x = points.flatten(2)
        if self.config.view_dims:
            if view_dirs is None:
                view_dirs = points.new_zeros(points.shape[:2] + (self.config.view_dims,))
            check_shape(view_dirs, [points.shape[0], points.shape[1], self.config.view_dims], "view_dirs")
            x = torch.cat([x, view_dirs.to(x.dtype)], dim=-1)
        if mask is None:
            feat = self.encoder(x)
        else:
            feat = points.new_zeros(points.shape[:2] + (self.config.feature,))
            feat[mask] = self.encoder(x[mask])
        return feat, self.confidence(feat)[..., 0]

    def decode(self, feature: torch.Tensor, evidence: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(*, F)`` pooled feature -> (global_orient ``(*, 3, 3)``, body_pose ``(*, 21, 3, 3)``, betas).

        ``evidence`` ``(*)``: how many views the feature effectively pools, ``1 / sum(w^2)`` (1 for
        a single view, the default): with more evidence the decoder can lean less on its prior.
        """
        if evidence is None:
            evidence = feature.new_ones(feature.shape[:-1])
        out = self.decoder(torch.cat([feature, evidence[..., None] - 1], dim=-1)) + self.out_bias
        n_rot = 6 * (1 + NUM_BODY_JOINTS)
        rots = rot6d_to_matrix(out[..., :n_rot].unflatten(-1, (1 + NUM_BODY_JOINTS, 6)))
        return rots[..., 0, :, :], rots[..., 1:, :, :], out[..., n_rot:]

    @staticmethod
    def evidence(weights: torch.Tensor) -> torch.Tensor:
        """Effective number of pooled views, ``1 / sum(w^2)``, ``[B]`` (exactly 1 for one view)."""
        return 1.0 / weights.pow(2).sum(-1)

    @staticmethod
    def pool(feat: torch.Tensor, logits: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Masked softmax pooling: (pooled ``[B, F]``, weights ``[B, V]``, masked logits ``[B, V]``)."""
        mask = mask.bool()
        if not bool(mask.any(dim=1).all()):
            raise ValueError("view mask: every row needs at least one available view")
        logits = logits.masked_fill(~mask, float("-inf"))
        weights = torch.softmax(logits, dim=1)
        # where(), not a product: a masked view's features (maybe garbage) never reach the sum.
        contrib = torch.where(mask[..., None], weights[..., None] * feat, torch.zeros_like(feat))
        return contrib.sum(1), weights, logits

    def forward(self, points: torch.Tensor, mask: torch.Tensor, view_dirs: torch.Tensor | None = None) -> NetworkOutput:
        """Fuse ``[B, V, N, 3]`` canonical view surfaces with availability ``mask [B, V]``
        (and the views' ``[B, V, 3]`` canonical viewing directions)."""
        feat, logits = self.encode(points, view_dirs=view_dirs)
        pooled, weights, logits = self.pool(feat, logits, mask)
        go, bp, betas = self.decode(pooled, self.evidence(weights))
        return NetworkOutput(go, bp, betas, weights, logits)

    def forward_views(self, points: torch.Tensor, view_dirs: torch.Tensor | None = None) -> tuple[NetworkOutput, torch.Tensor]:
        """Each view decoded alone (the single-view path), plus the pooling inputs.

        Returns the per-view ``NetworkOutput`` (leading dims ``[B, V]``, weights 1) and the
        confidence logits ``[B, V]``.
        """
        feat, logits = self.encode(points, view_dirs=view_dirs)
        go, bp, betas = self.decode(feat)
        ones = torch.ones_like(logits)
        return NetworkOutput(go, bp, betas, ones, logits), logits
