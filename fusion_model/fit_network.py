"""The fusion network on the views' fitted bodies: corrections to their combined fit.

Each view's surface is first fitted in closed form (:mod:`fusion_model.surface_fit`): its 22 part
rotations ``G_vj`` and shape ``beta_v``, in the world frame. Their combination, each view weighted
by how a monocular estimate from its camera can be wrong (:mod:`fusion_model.view_fusion`), is
the *reference* body. The network sees each view only relative to that reference, in the
reference's own part frames:

* ``Ref_j^T G_vj`` as 6D minus the identity (22 x 6): how the view's part disagrees with the
  reference, in that part's frame;
* ``beta_v - mean beta`` (S);
* the camera's viewing direction in each reference part frame, ``Ref_j^T d_v`` (22 x 3): which
  side of each part the view sees, so depth-like errors can be told from the others.

A shared encoder maps that row to a feature (256); a confidence head gives one logit per view; the
softmax over the available views weights the sum of features; the decoder gives per-part
corrections (6D, applied in each part's frame: ``G_j = Ref_j C_j``) and a shape correction.
Trained on all 22 parts, it is applied to the joints' rotations relative to their parents only:
the fused body keeps the reference's global orientation (:meth:`FitFusionNet.forward`). The
correction is the decoder's output minus its output for the same cameras with no disagreement
(every residual zero), so views that agree -- clean input, or a single view -- get none: the
answer is then the fit's, exactly, whatever the pose. Nothing the network sees depends on where
the body or the rig is, or how the body is turned: rotating the whole scene rotates the output
with it. With ``pose_prior`` the decoder also sees the reference's joint rotations relative to
their parents (not its orientation in the world): a learned prior on poses, off by default
because it pulls real motion toward the training poses (``docs/fusion_model.md``).

With one available view its weight is exactly 1 and the result is that view's fit: the
single-view path, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn

from fusion_model._checks import check_shape
from fusion_model.linalg import exporting
from fusion_model.network import _IDENTITY_6D, FusionNet, _Encoder
from fusion_model.rotations import matrix_to_rot6d, rot6d_to_matrix
from fusion_model.skeleton import NUM_BODY_JOINTS
from fusion_model.surface_fit import POSED_PARTS, local_from_part_rotations
from fusion_model.view_fusion import JointsFn, fuse_fits, resolve_swaps


@dataclass(frozen=True)
class FitNetworkConfig:
    """Sizes of the fit-input fusion network (stored in checkpoints as ``network``, with
    ``"input": "fit"``)."""

    input: str = "fit"
    num_betas: int = 10
    hidden: int = 512
    feature: int = 256
    decoder_hidden: int = 512
    pose_prior: bool = False
    """Give the decoder the reference's joint rotations (relative to their parents, 21 x 6D)."""
    gelu: str = "tanh"

    @property
    def view_inputs(self) -> int:
        return POSED_PARTS * 6 + self.num_betas + POSED_PARTS * 3


@dataclass(frozen=True)
class ViewFits:
    """The views' fitted bodies and cameras, world axes.

    Attributes:
        part_rotations: ``[B, V, 22, 3, 3]`` each view's part rotations (world frame).
        betas: ``[B, V, S]``.
        offsets: ``[B, V, 3]`` metres, from each camera's centre to its view's surface centroid.
        cam_R: ``[B, V, 3, 3]`` ``R_cam_from_world`` (the camera axes the global rotation error is
            drawn in).
        rotation_cov: ``[22, 3, 3]`` the fit's own rotation error per unit surface noise
            (:attr:`fusion_model.surface_fit.SurfaceFit.rotation_cov`), or ``None`` (fits taken as
            exact: the body's own parameters).
    """

    part_rotations: torch.Tensor
    betas: torch.Tensor
    offsets: torch.Tensor
    cam_R: torch.Tensor
    rotation_cov: torch.Tensor | None = None

    @property
    def view_dirs(self) -> torch.Tensor:
        """``[B, V, 3]`` unit viewing directions, camera -> body."""
        return torch.nn.functional.normalize(self.offsets, dim=-1)


class FitFusionNet(nn.Module):
    """Order-invariant fusion of 1..V views' fitted bodies (module doc)."""

    def __init__(self, config: FitNetworkConfig = FitNetworkConfig()) -> None:
        super().__init__()
        self.config = c = config
        self.encoder = _Encoder(c.view_inputs, c.hidden, c.feature, 0, c.gelu)
        self.confidence = nn.Sequential(nn.Linear(c.feature, 64), nn.GELU(approximate=c.gelu), nn.Linear(64, 1))
        n_prior = 6 * NUM_BODY_JOINTS + c.num_betas if c.pose_prior else 0
        self.num_out = 6 * POSED_PARTS + c.num_betas
        self.decoder = nn.Sequential(
            nn.Linear(c.feature + 1 + n_prior, c.decoder_hidden), nn.GELU(approximate=c.gelu),
            nn.Linear(c.decoder_hidden, c.decoder_hidden), nn.GELU(approximate=c.gelu),
            nn.Linear(c.decoder_hidden, self.num_out),
        )
        # Start at no correction: the last layer adds a residual to identity rotations and zero shape.
        bias = torch.zeros(self.num_out)
        bias[: 6 * POSED_PARTS] = torch.tensor(_IDENTITY_6D).repeat(POSED_PARTS)
        self.register_buffer("out_bias", bias, persistent=False)
        self.register_buffer("identity_6d", torch.tensor(_IDENTITY_6D).repeat(POSED_PARTS), persistent=False)
        nn.init.zeros_(self.decoder[-1].weight)
        nn.init.zeros_(self.decoder[-1].bias)

    def rows(self, fits: ViewFits, ref_rot: torch.Tensor, ref_betas: torch.Tensor) -> torch.Tensor:
        """Encoder input rows ``[B, V, view_inputs]`` relative to the reference (module doc)."""
        B, V = fits.betas.shape[:2]
        rel = ref_rot[:, None].transpose(-1, -2) @ fits.part_rotations                 # [B, V, 22, 3, 3]
        dirs = torch.einsum("bjcr,bvc->bvjr", ref_rot, fits.view_dirs)                 # Ref_j^T d_v
        return torch.cat([matrix_to_rot6d(rel).flatten(2) - self.identity_6d, fits.betas - ref_betas[:, None],
                          dirs.flatten(2)], dim=-1)

    def prior_inputs(self, ref_rot: torch.Tensor, ref_betas: torch.Tensor) -> torch.Tensor | None:
        """The decoder's prior inputs ``[B, 21 * 6 + S]`` (``None`` without ``pose_prior``)."""
        if not self.config.pose_prior:
            return None
        local = local_from_part_rotations(ref_rot)[:, 1:]
        return torch.cat([matrix_to_rot6d(local).flatten(1), ref_betas], dim=-1)

    def decode(self, feature: torch.Tensor, baseline: torch.Tensor, evidence: torch.Tensor, ref_rot: torch.Tensor,
               ref_betas: torch.Tensor, prior: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Pooled features of the views' rows and of the same rows with no disagreement
        (``baseline``), both ``(*, F)`` -> corrected part rotations ``(*, 22, 3, 3)`` (world) and
        betas ``(*, S)``; ``ref_*``, ``evidence`` and ``prior`` share the leading dims.

        The correction is the decoder's output minus its output for the baseline, so views that
        agree (every residual zero: clean input, or a single view) get none at all, exactly,
        whatever the pose and the cameras: a correction must come from the views' disagreement.
        """
        extra = [evidence[..., None] - 1] + ([] if prior is None else [prior])
        both = self.decoder(torch.cat([torch.stack([feature, baseline]), torch.stack([torch.cat(extra, -1)] * 2)], -1))
        out = both[0] - both[1] + self.out_bias
        corr = rot6d_to_matrix(out[..., : 6 * POSED_PARTS].unflatten(-1, (POSED_PARTS, 6)))
        return ref_rot @ corr, ref_betas + out[..., 6 * POSED_PARTS:]

    def forward(self, fits: ViewFits, mask: torch.Tensor, joints: JointsFn,
                correct_orientation: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Fuse: (part rotations ``[B, 22, 3, 3]`` world, betas ``[B, S]``, view weights ``[B, V]``,
        confidence logits ``[B, V]``, ``-inf`` where masked). ``joints`` poses the body model
        (the reference fusion needs its joints, :func:`fusion_model.view_fusion.fuse_fits`).

        The network is trained to correct all 22 parts (``correct_orientation=True``, the
        training's losses are in the world frame); fusing keeps the reference's global
        orientation and the joints' corrected rotations relative to their parents (every part
        turned by ``Ref_0 G_0^T``): the learned orientation correction made the orientation and
        the joints worse on every set measured, procedural and real (``docs/fusion_model.md``).
        """
        check_shape(fits.part_rotations, ["B", "V", POSED_PARTS, 3, 3], "part_rotations")
        mask = mask.bool()
        if fits.part_rotations.shape[1] >= 3 or exporting():      # it takes three views (a graph: any count)
            fits = replace(fits, part_rotations=resolve_swaps(fits.part_rotations, mask))
        ref_rot, ref_betas = fuse_fits(fits, mask, joints)
        rot, betas, weights, logits = self._fuse(fits, mask, ref_rot, ref_betas)
        if not correct_orientation:
            rot = (ref_rot[:, 0] @ rot[:, 0].transpose(-1, -2))[:, None] @ rot
        return rot, betas, weights, logits

    def _fuse(self, fits: ViewFits, mask: torch.Tensor, ref_rot: torch.Tensor,
              ref_betas: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.rows(fits, ref_rot, ref_betas).masked_fill(~mask[..., None], 0.0)
        n_res = 6 * POSED_PARTS + self.config.num_betas
        agree = torch.cat([torch.zeros_like(x[..., :n_res]), x[..., n_res:]], dim=-1)   # same cameras, no residuals
        feat, feat0 = self.encoder(torch.stack([x, agree])).unbind(0)
        pooled, weights, logits = FusionNet.pool(feat, self.confidence(feat)[..., 0], mask)
        pooled0 = (weights[..., None] * feat0).masked_fill(~mask[..., None], 0.0).sum(1)
        rot, betas = self.decode(pooled, pooled0, FusionNet.evidence(weights), ref_rot, ref_betas,
                                 self.prior_inputs(ref_rot, ref_betas))
        return rot, betas, weights, logits


__all__ = ["FitFusionNet", "FitNetworkConfig", "ViewFits"]
