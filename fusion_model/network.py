"""The fusion network: shared per-view encoder, confidence-weighted pooling, parameter decoder.

Per view, the subsampled surface (``[N, 3]`` metres, canonical frame, see
:mod:`fusion_model.canonical`) is flattened and encoded by one shared MLP
(``3N -> 512 -> 256``, the first layer optionally of low rank). A confidence head gives one logit per view; a softmax over the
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
from fusion_model.linalg import exporting
from fusion_model.root import ray_fusion_maps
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
    rank: int = 128
    """Rank of the encoder's input layer (0: full). A surface of ``N`` points varies in far fewer
    than ``3N`` directions, so ``3N -> rank -> hidden`` loses nothing measurable while reading
    ``rank / hidden`` as many weights: at batch 1 that product is memory-bound (the full
    ``3003 x 512`` layer is 6 MB per call)."""
    ray_view: bool = False
    """Pool one more row besides the views: the calibrated *ray-fused* surface, each point the
    least-squares combination of the views' points trusting each view ``1 / k`` times less along
    its own viewing direction than across it (``k`` learned, starting at 0.3). A monocular
    surface is wrong mostly in depth, and another camera sees that depth across its own ray;
    an average cannot use that, and a per-view weight cannot either. The row takes part only
    when two or more views are available, so one view still gives the single-view path (to the
    last bit: on one thread the encoder's product over the extra row may round differently).
    :attr:`NetworkOutput.view_weights` report the real views' share, renormalised. Measured with
    the default training (docs/fusion_model.md): 2.5 % lower fused MPJPE, 38 % lower batched
    throughput (one more encoder row per frame), so off by default."""
    gelu: str = "tanh"
    """GELU variant (``nn.GELU(approximate=...)``): ``"tanh"`` (3x faster than the exact ``"none"`` on
    CPU at batch 1, where its 4 calls were 20 % of the network's time)."""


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
    """``in -> hidden -> feature`` MLP with a linear skip path: ``f = W2 gelu(h) + Ws h``, ``h = W1 x``
    (``W1 = A B`` of rank ``rank`` when ``rank > 0``).

    The linear path makes the confidence-weighted sum of view features contain the code of the
    confidence-weighted mean surface (so the fusion can always do what naive averaging does, with
    learned weights); the nonlinear path carries what averaging cannot (which parts a view sees).
    """

    def __init__(self, n_in: int, hidden: int, feature: int, rank: int = 0, gelu: str = "none") -> None:
        super().__init__()
        self.act = nn.GELU(approximate=gelu)
        self.inp = nn.Linear(n_in, hidden) if rank <= 0 else nn.Sequential(
            nn.Linear(n_in, rank, bias=False), nn.Linear(rank, hidden))
        self.out = nn.Linear(hidden, feature)
        self.skip = nn.Linear(hidden, feature, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        return self.out(self.act(h)) + self.skip(h)


class FusionNet(nn.Module):
    """Order-invariant fusion of 1..V views' canonical surfaces into body parameters."""

    def __init__(self, config: NetworkConfig = NetworkConfig()) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = _Encoder(3 * c.num_points + c.view_dims, c.hidden, c.feature, c.rank, c.gelu)
        self.confidence = nn.Sequential(nn.Linear(c.feature, 64), nn.GELU(approximate=c.gelu), nn.Linear(64, 1))
        self.num_out = 6 * (1 + NUM_BODY_JOINTS) + c.num_betas
        self.decoder = nn.Sequential(
            nn.Linear(c.feature + 1, c.decoder_hidden), nn.GELU(approximate=c.gelu),
            nn.Linear(c.decoder_hidden, c.decoder_hidden), nn.GELU(approximate=c.gelu),
            nn.Linear(c.decoder_hidden, self.num_out),
        )
        # Start at identity rotations and mean shape: the last layer adds a residual to them.
        bias = torch.zeros(self.num_out)
        bias[: 6 * (1 + NUM_BODY_JOINTS)] = torch.tensor(_IDENTITY_6D).repeat(1 + NUM_BODY_JOINTS)
        self.register_buffer("out_bias", bias, persistent=False)
        nn.init.zeros_(self.decoder[-1].weight)
        nn.init.zeros_(self.decoder[-1].bias)
        if c.ray_view:
            self.ray_k_logit = nn.Parameter(torch.logit(torch.tensor(0.3)))

    def rows(self, points: torch.Tensor, view_dirs: torch.Tensor | None = None) -> torch.Tensor:
        """``[B, V, N, 3]`` canonical points (+ ``[B, V, 3]`` viewing directions) -> encoder input
        rows ``[B, V, 3N + view_dims]``."""
        check_shape(points, ["B", "V", self.config.num_points, 3], "points")
        x = points.flatten(2)
        if self.config.view_dims:
            if view_dirs is None:
                view_dirs = points.new_zeros(points.shape[:2] + (self.config.view_dims,))
            check_shape(view_dirs, [points.shape[0], points.shape[1], self.config.view_dims], "view_dirs")
            x = torch.cat([x, view_dirs.to(x.dtype)], dim=-1)
        return x

    def encode_rows(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Input rows ``[B, R, D]`` -> features ``[B, R, F]`` and confidence logits ``[B, R]``.

        With ``mask`` only the available rows are encoded (others get zero features): less work
        when many slots are empty (training batches).
        """
        if mask is None:
            feat = self.encoder(x)
        else:
            feat = x.new_zeros(x.shape[:2] + (self.config.feature,))
            feat[mask] = self.encoder(x[mask])
        return feat, self.confidence(feat)[..., 0]

    def encode(self, points: torch.Tensor, mask: torch.Tensor | None = None,
               view_dirs: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Each view alone: ``[B, V, N, 3]`` canonical points (+ ``[B, V, 3]`` viewing directions)
        -> features ``[B, V, F]`` and logits ``[B, V]`` (see :meth:`encode_rows`)."""
        return self.encode_rows(self.rows(points, view_dirs), mask)

    @property
    def extra_rows(self) -> int:
        """Rows pooled besides the views: 1 with the ray view, else 0."""
        return int(self.config.ray_view)

    def ray_row(self, x: torch.Tensor, mask: torch.Tensor, out: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The ray-fused row (see :attr:`NetworkConfig.ray_view`) of input rows ``[B, V, D]``.

        Masked rows must be zero (as the canonical input makes them). Returns the row ``[B, D]``
        (written into ``out`` when given: the fast path fills a preallocated input in place) and
        ``[B]`` bool, where it takes part: two or more views available.
        """
        B, V, D = x.shape
        N = self.config.num_points
        # One 3 x 3 map per view instead of a solve per point, accumulated view by view into the row.
        M, ok = ray_fusion_maps(x[..., 3 * N:3 * N + 3], mask, 1 - torch.sigmoid(self.ray_k_logit))
        pts = x[..., :3 * N].view(B, V, N, 3)
        if torch.is_grad_enabled() and (M.requires_grad or x.requires_grad):
            # Training: out= and in-place products do not differentiate.
            row = torch.nn.functional.pad(torch.matmul(pts, M).sum(1).flatten(1), (0, D - 3 * N))
            return (row if out is None else out.copy_(row)), ok
        row = x.new_empty(B, D) if out is None else out
        fused = row[:, :3 * N].view(B, N, 3)
        torch.bmm(pts[:, 0], M[:, 0], out=fused)
        for v in range(1, V):
            fused.add_(torch.bmm(pts[:, v], M[:, v]))   # (baddbmm_ into a strided row loops per frame)
        row[:, 3 * N:] = 0.0                                   # no camera of its own
        return row, ok

    def with_ray_view(self, x: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Input rows ``[B, V, D]`` (masked rows zero) with the ray-fused row appended: rows
        ``[B, V + 1, D]`` and mask ``[B, V + 1]``; without ``ray_view`` the inputs unchanged."""
        if not self.config.ray_view:
            return x, mask
        row, ok = self.ray_row(x, mask)
        return torch.cat([x, row[:, None]], dim=1), torch.cat([mask, ok[:, None]], dim=1)

    def fuse_rows(self, x: torch.Tensor, mask: torch.Tensor,
                  sparse: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Input rows ``[B, V, D]`` (masked rows zero) -> (pooled ``[B, F]``, evidence ``[B]``, view
        weights ``[B, V]``, per-row features ``[B, V (+1), F]`` (the first ``V`` the views' own),
        the views' confidence logits ``[B, V]``, ``-inf`` where masked)."""
        xa, ma = self.with_ray_view(x, mask)
        return self.pool_rows(xa, ma, x.shape[1], sparse)

    def pool_rows(self, xa: torch.Tensor, ma: torch.Tensor, V: int,
                  sparse: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`fuse_rows` after the extra rows are in: ``xa [B, V + extra_rows, D]``, ``ma`` alike."""
        mask = ma[:, :V]
        feat, logits = self.encode_rows(xa, ma if sparse else None)
        pooled, weights, _ = self.pool(feat, logits, ma)
        if weights.shape[1] > V:
            view_w = weights[:, :V]
            view_w = view_w / view_w.sum(1, keepdim=True)
        else:
            view_w = weights
        return pooled, self.evidence(weights), view_w, feat, logits[:, :V].masked_fill(~mask, float("-inf"))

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
        if not exporting() and not bool(mask.any(dim=1).all()):
            raise ValueError("view mask: every row needs at least one available view")
        logits = logits.masked_fill(~mask, float("-inf"))
        weights = torch.softmax(logits, dim=1)
        # masked_fill, not a product: a masked view's features (maybe garbage) never reach the sum.
        contrib = (weights[..., None] * feat).masked_fill(~mask[..., None], 0.0)
        return contrib.sum(1), weights, logits

    def forward(self, points: torch.Tensor, mask: torch.Tensor, view_dirs: torch.Tensor | None = None) -> NetworkOutput:
        """Fuse ``[B, V, N, 3]`` canonical view surfaces with availability ``mask [B, V]``
        (and the views' ``[B, V, 3]`` canonical viewing directions)."""
        mask = mask.bool()
        x = self.rows(points, view_dirs).masked_fill(~mask[..., None], 0.0)
        pooled, evidence, weights, _, logits = self.fuse_rows(x, mask)
        go, bp, betas = self.decode(pooled, evidence)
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
