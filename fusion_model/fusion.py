"""``FusionModel``: view surfaces + calibrated cameras in, one world-frame body out.

The pipeline per frame (see ``docs/fusion_model.md``): subsample each view's surface (body-model
topology) -> world frame -> canonical frame (:mod:`fusion_model.canonical`) -> network
(:mod:`fusion_model.network`) -> orientation back to the world -> root from the pelvis rays of
the calibrated views (:mod:`fusion_model.root`) -> body-model FK. Cameras are plain arrays
(``R_cam_from_world [V, 3, 3]``, ``t [V, 3]``): this package does not import ``calib``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from fusion_model._checks import check_finite, check_shape
from fusion_model.body import STANDIN, BodyArrays, BodyModel, body_fingerprint, load_body_arrays
from fusion_model.canonical import Canonical, Frame, canonicalize, yaw_rotation
from fusion_model.fit_network import FitFusionNet, ViewFits
from fusion_model.fused_body import FusedBody
from fusion_model.linalg import exporting
from fusion_model.network import FusionNet, NetworkOutput
from fusion_model.root import camera_centres, intersect_rays
from fusion_model.surface_fit import SurfaceFit, local_from_part_rotations
from fusion_model.synth.posing import subsample_regressor


FUSE_CHUNK = 256
"""Frames per pass when fusing a larger batch: the frames are independent, and passes whose
intermediates stay in cache ran 1.1-1.35x the frames/s of one 4,096-frame pass on this project's
2-core machine (2 threads; 128 and 512 were slower than 256)."""


def finite_views(points: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """``[B, V, P, 3]`` surfaces, checked: ``ValueError`` if an available view holds NaN or inf.
    A missing camera's slot may hold anything, NaN included; such views come back zeroed (the
    fusion never reads them, but NaN must not reach a graph runtime's masked arithmetic)."""
    if mask is not None:
        check_shape(mask, list(points.shape[:2]), "mask")
    # One reduction per view, no copy, in the common all-finite case (this runs on every batch).
    bad = ~torch.isfinite(points.sum((-1, -2)))                          # [B, V]
    if not bool(bad.any()):
        return points
    if mask is not None:
        points = points.masked_fill(~mask.bool()[..., None, None], 0.0)
    check_finite(points, "points_cam")
    return points


class FusionModel(nn.Module):
    """A trained fusion network bound to its body model and vertex subsample.

    Attributes:
        net: the :class:`FusionNet`.
        body: the :class:`BodyModel` it was trained for (fingerprint checked on load).
        indices: ``[N]`` int64 vertex ids of the subsample (into the body's ``V`` vertices).
        frame: ``"world"`` (calibrated) or ``"camera"`` (uncalibrated, see :mod:`fusion_model.canonical`).
        prior: optional pose-prior denoiser applied when ``refine=True``.
        root_depth_prior: ``(lateral / depth)^2`` uncertainty ratio of a monocular pelvis, for
            :func:`fusion_model.root.intersect_rays` (default: 1.5 cm across the ray, 6 % of the
            distance along it, SAM 3D Body-like).
    """

    root_depth_prior: float = (0.015 / 0.06) ** 2

    def __init__(self, net: FusionNet | FitFusionNet, body: BodyModel, indices: np.ndarray, frame: Frame = "world",
                 prior: nn.Module | None = None, meta: dict | None = None, arrays: BodyArrays | None = None) -> None:
        super().__init__()
        self._arrays = arrays
        if isinstance(net, FusionNet) and len(indices) != net.config.num_points:
            raise ValueError(f"indices: network expects {net.config.num_points} vertices, got {len(indices)}")
        if isinstance(net, FitFusionNet) and frame != "world":
            raise ValueError(f"frame: a fit-input network works in the calibrated world frame, got {frame!r}")
        self.net, self.body, self.frame, self.prior = net, body, frame, prior
        self.meta = dict(meta or {})
        idx = np.asarray(indices, dtype=np.int64)
        if idx.min() < 0 or idx.max() >= body.num_vertices:
            raise ValueError(f"indices: expected ids in [0, {body.num_vertices}), got [{idx.min()}, {idx.max()}]")
        self.register_buffer("indices", torch.as_tensor(idx), persistent=False)
        arrays = self.body_arrays
        reg = subsample_regressor(arrays, idx)
        self.register_buffer("regressor", torch.as_tensor(reg, dtype=body.dtype), persistent=False)
        # Pelvis, left and right hip, and the centroid (a mean is a regression row too): one product.
        reg_c = np.concatenate([reg[:3], np.full((1, len(idx)), 1.0 / len(idx))])
        self.register_buffer("regressor_c", torch.as_tensor(reg_c, dtype=body.dtype), persistent=False)
        # Rest pelvis as a linear function of the betas (the root does not move under rotation about
        # itself): transl = root - (pelvis0 + pelvis_dirs @ betas), no forward kinematics needed.
        J0 = np.asarray(arrays.J_regressor, dtype=np.float64)[0]
        S = net.config.num_betas
        self.register_buffer("pelvis0", torch.as_tensor(J0 @ arrays.v_template, dtype=body.dtype), persistent=False)
        self.register_buffer("pelvis_dirs", torch.as_tensor(np.einsum("v,vks->ks", J0, arrays.shapedirs[:, :, :S]),
                                                            dtype=body.dtype), persistent=False)
        self.surface_fit = SurfaceFit(arrays, idx, dtype=body.dtype) if isinstance(net, FitFusionNet) else None

    @property
    def body_arrays(self) -> BodyArrays:
        """The body model's arrays (reloaded from its source when the model was given without them)."""
        if self._arrays is None:
            src = STANDIN if self.body.kind == "mvfuse-standin" else self.body.source
            arrays = load_body_arrays(src, num_betas=self.body.num_betas)
            if body_fingerprint(arrays) != self.body.fingerprint:
                raise ValueError(f"{self.body.source}: the file changed since the body model was loaded (fingerprint differs)")
            self._arrays = arrays
        return self._arrays

    @property
    def num_points(self) -> int:
        return int(self.indices.numel())

    def subsample(self, points: torch.Tensor) -> torch.Tensor:
        """``[..., P, 3]`` with ``P`` = the body's vertex count (or already the subsample) -> ``[..., N, 3]``."""
        P = points.shape[-2]
        if P == self.body.num_vertices:
            return points.index_select(-2, self.indices)
        if P == self.num_points:
            return points
        raise ValueError(
            f"points: expected {self.body.num_vertices} vertices (the body model's topology) or "
            f"{self.num_points} (the subsample), got {P}; bridge SAM 3D Body's MHR mesh to the body "
            "topology first (multiview.TopologyBridge)")

    def canonical(self, points_world: torch.Tensor, mask: torch.Tensor, cam_R: torch.Tensor,
                  cam_t: torch.Tensor) -> Canonical:
        """The network input for ``[B, V, N, 3]`` world-frame subsampled surfaces."""
        return canonicalize(points_world, mask, self.regressor[1:3], self.frame, cam_R, camera_centres(cam_R, cam_t))

    def rest_pelvis(self, betas: torch.Tensor) -> torch.Tensor:
        """``[B, S]`` betas -> ``[B, 3]`` the pelvis joint of the rest pose (metres, body frame)."""
        return self.pelvis0 + betas @ self.pelvis_dirs.T

    def pelvis(self, points_world: torch.Tensor) -> torch.Tensor:
        """``[..., N, 3]`` subsampled surfaces -> ``[..., 3]`` pelvis regressed from them."""
        # A vector-matrix product per view, not einsum: the same sums, 3.7x faster at batch 1 and
        # 2.6x batched in torch (einsum moved the points), and ONNX Runtime's Einsum took 6 ms.
        return torch.matmul(self.regressor[0], points_world)

    def prepare(self, views: int) -> None:
        """Nothing: eager torch has no graph to build before the first frame (the compiled
        runtimes, :mod:`fusion_model.graph_runtime`, load theirs for ``views`` cameras here)."""

    def fuse_world(
        self,
        points_world: torch.Tensor,
        cam_R: torch.Tensor,
        cam_t: torch.Tensor,
        mask: torch.Tensor | None = None,
        *,
        refine: bool = False,
        return_vertices: bool = False,
    ) -> FusedBody:
        """Fuse world-frame view surfaces.

        Args:
            points_world: ``[B, V, P, 3]`` metres, world frame (z up); ``P`` = the body's vertex
                count or the subsample size.
            cam_R: ``[B, V, 3, 3]`` or ``[V, 3, 3]`` ``R_cam_from_world`` of each view's camera.
            cam_t: ``[B, V, 3]`` or ``[V, 3]`` metres (``x_cam = R x_world + t``).
            mask: ``[B, V]`` bool, available views (default all).
            refine: run the pose-prior denoiser on the fused pose (needs a model with a prior).
            return_vertices: also pose all vertices (else joints only, faster).
        """
        check_shape(points_world, ["B", "V", "P", 3], "points_world")
        return self._fuse(points_world, cam_R, cam_t, mask, in_camera=False, refine=refine,
                          return_vertices=return_vertices)

    def _fuse(self, points: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor, mask: torch.Tensor | None, *,
              in_camera: bool, refine: bool, return_vertices: bool) -> FusedBody:
        """Both entry points: ``points [B, V, P, 3]`` in each view's camera frame or in the world."""
        B, V = points.shape[:2]
        pts = self.subsample(points.to(self.body.dtype))
        cam_R = cam_R.to(pts.dtype).expand(B, V, 3, 3)
        cam_t = cam_t.to(pts.dtype).expand(B, V, 3)
        mask = torch.ones(B, V, dtype=torch.bool, device=pts.device) if mask is None else mask.bool()
        check_shape(mask, [B, V], "mask")
        if B > FUSE_CHUNK and not exporting():
            c = FUSE_CHUNK
            return FusedBody.cat([self._fuse_frames(pts[i:i + c], cam_R[i:i + c], cam_t[i:i + c], mask[i:i + c],
                                                    in_camera=in_camera, refine=refine, return_vertices=return_vertices)
                                  for i in range(0, B, c)])
        return self._fuse_frames(pts, cam_R, cam_t, mask, in_camera=in_camera, refine=refine,
                                 return_vertices=return_vertices)

    def _fuse_frames(self, pts: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor, mask: torch.Tensor, *,
                     in_camera: bool, refine: bool, return_vertices: bool) -> FusedBody:
        """:meth:`_fuse` on one pass: subsampled ``pts [B, V, N, 3]``, cameras and mask batched."""
        if self.surface_fit is not None:
            return self._fuse_fit(pts, cam_R, cam_t, mask, in_camera=in_camera, refine=refine,
                                  return_vertices=return_vertices)
        if self.frame == "world":
            return self._fuse_fast(pts, cam_R, cam_t, mask, in_camera=in_camera, refine=refine,
                                   return_vertices=return_vertices)
        if in_camera:
            pts = torch.einsum("bvji,bvnj->bvni", cam_R, pts - cam_t[:, :, None])     # R^T (x_cam - t)
        can = self.canonical(pts, mask, cam_R, cam_t)
        out = self.net(can.points, mask, can.view_dirs)
        return self.assemble(out, can, pts, cam_R, cam_t, mask, refine=refine, return_vertices=return_vertices)

    def _fuse_fast(self, pts: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor, mask: torch.Tensor, *,
                   in_camera: bool, refine: bool, return_vertices: bool) -> FusedBody:
        """:meth:`canonical` + network + :meth:`assemble` for ``frame="world"`` in fewer, larger ops.

        Same maths (``tests/test_fusion_fastpath.py`` checks it against that composition), in as
        few tensor ops as it takes, since at batch 1 their count, not their arithmetic, sets the
        time: the pelvis, both hips and the centroid are regressed in one product and reused by
        the canonical frame and the root rays; camera-frame surfaces go to the canonical frame
        in one rotation (``R_cam_from_world`` then the yaw, composed on 3 x 3 matrices) without
        a world-frame copy; the rotated surfaces and viewing directions form the network input
        row in place. Inputs are validated by the callers.
        """
        net = self.net
        B, V, N, _ = pts.shape
        m = mask[..., None]                                                  # [B, V, 1]
        regressed = torch.matmul(self.regressor_c, pts)                      # [B, V, 4 (pelvis, l/r hip, centroid), 3]
        if in_camera:
            regressed_world = torch.matmul(regressed - cam_t[:, :, None], cam_R)   # row vectors: R^T (x - t)
        else:
            regressed_world = regressed
        axis = (regressed_world[:, :, 1] - regressed_world[:, :, 2]).masked_fill(~m, 0.0).sum(1)
        canon_from_world = yaw_rotation(-torch.atan2(axis[:, 1], axis[:, 0]))  # [B, 3, 3]
        world_to_canon_t = canon_from_world.transpose(-1, -2)               # row vectors: x @ C^T
        centres = camera_centres(cam_R, cam_t)
        centroids = regressed_world[:, :, 3]
        dirs = torch.bmm(torch.nn.functional.normalize(centroids - centres, dim=-1), world_to_canon_t)
        to_canon = torch.matmul(cam_R, world_to_canon_t[:, None]) if in_camera else world_to_canon_t[:, None].expand(B, V, 3, 3)
        if torch.is_grad_enabled() and pts.requires_grad:
            # In place does not differentiate: autograd takes the plain ops.
            centred = pts - regressed[:, :, 3:]
            x = torch.cat([torch.matmul(centred, to_canon).flatten(2), dirs], dim=-1).masked_fill(~m, 0.0)
            pooled, evidence, weights, _, _ = net.fuse_rows(x, mask)
        else:
            # The network input built in place, extra (ray-fused) row included: one
            # [N, 3] x [3, 3] product per view (rotation first, then the rotated centroid
            # removed), written straight into its row. At large B each pass over the surfaces
            # costs as much as the rotation itself, so there is no centred copy, no concatenation.
            E = net.extra_rows
            x = pts.new_empty(B, V + E, 3 * N + 3)
            centroid_canon = torch.matmul(regressed[:, :, 3:], to_canon)         # [B, V, 1, 3]
            for v in range(V):
                # bmm then subtract: baddbmm with a broadcast offset falls back to a GEMM per frame.
                torch.bmm(pts[:, v], to_canon[:, v], out=x[:, v, :3 * N].view(B, N, 3)).sub_(centroid_canon[:, v])
            x[:, :V, 3 * N:] = dirs
            x[:, :V].masked_fill_(~m, 0.0)
            rows_mask = mask
            if E:
                _, ok = net.ray_row(x[:, :V], mask, out=x[:, V])
                rows_mask = torch.cat([mask, ok[:, None]], dim=1)
            pooled, evidence, weights, _, _ = net.pool_rows(x, rows_mask, V)
        go, body_pose, betas = net.decode(pooled, evidence)
        if refine:
            if self.prior is None:
                raise ValueError("refine=True: this checkpoint has no pose prior (train one with 'mvfuse train --prior-steps 200')")
            body_pose = self.prior(body_pose)
        go_world = world_to_canon_t @ go
        root = intersect_rays(centres, regressed_world[:, :, 0], mask, depth_prior=self.root_depth_prior)
        transl = root - self.rest_pelvis(betas)
        posed = self.body(go_world, body_pose, betas, transl, return_vertices=return_vertices)
        return FusedBody(go_world, body_pose, betas, transl, weights, posed.joints, posed.vertices)

    def view_fits(self, pts_world: torch.Tensor, mask: torch.Tensor, cam_R: torch.Tensor,
                  centres: torch.Tensor) -> ViewFits:
        """Each available view's closed-form fit (:mod:`fusion_model.surface_fit`) and camera, for
        ``[B, V, N, 3]`` world-frame subsampled surfaces (masked views: anything)."""
        clean = pts_world.masked_fill(~mask[..., None, None], 0.0)
        fit = self.surface_fit(clean)
        offsets = (clean.mean(2) - centres).masked_fill(~mask[..., None], 1.0)
        return ViewFits(fit.part_rotations, fit.betas, offsets, cam_R, self.surface_fit.rotation_cov)

    def _fuse_fit(self, pts: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor, mask: torch.Tensor, *,
                  in_camera: bool, refine: bool, return_vertices: bool) -> FusedBody:
        """The fit-input network (:mod:`fusion_model.fit_network`): views fitted, fused, corrected."""
        if in_camera:
            pts = torch.matmul(pts - cam_t[:, :, None], cam_R)                      # row vectors: R^T (x - t)
        centres = camera_centres(cam_R, cam_t)
        rot, betas, weights, _ = self.net(self.view_fits(pts, mask, cam_R, centres), mask, self.body.joints)
        local = local_from_part_rotations(rot)
        go_world, body_pose = local[:, 0], local[:, 1:]
        if refine:
            if self.prior is None:
                raise ValueError("refine=True: this checkpoint has no pose prior (train one with 'mvfuse train --prior-steps 200')")
            body_pose = self.prior(body_pose)
        root = intersect_rays(centres, self.pelvis(pts), mask, depth_prior=self.root_depth_prior)
        transl = root - self.rest_pelvis(betas)
        posed = self.body(go_world, body_pose, betas, transl, return_vertices=return_vertices)
        return FusedBody(go_world, body_pose, betas, transl, weights, posed.joints, posed.vertices)

    def assemble(self, out: NetworkOutput, can: Canonical, pts: torch.Tensor, cam_R: torch.Tensor,
                 cam_t: torch.Tensor, mask: torch.Tensor, *, refine: bool = False,
                 return_vertices: bool = False) -> FusedBody:
        """Network output (canonical frame) -> world-frame :class:`FusedBody`."""
        go_world = can.canon_from_world.transpose(-1, -2) @ out.global_orient
        body_pose, betas = out.body_pose, out.betas
        if refine:
            if self.prior is None:
                raise ValueError("refine=True: this checkpoint has no pose prior (train one with 'mvfuse train --prior-steps 200')")
            body_pose = self.prior(body_pose)
        pelvis_views = self.pelvis(pts)                                   # [B, V, 3]
        root = intersect_rays(camera_centres(cam_R, cam_t), pelvis_views, mask, depth_prior=self.root_depth_prior)
        transl = root - self.rest_pelvis(betas)
        posed = self.body(go_world, body_pose, betas, transl, return_vertices=return_vertices)
        return FusedBody(go_world, body_pose, betas, transl, out.view_weights, posed.joints, posed.vertices)

    def fuse(
        self,
        points_cam: torch.Tensor,
        cam_R: torch.Tensor,
        cam_t: torch.Tensor,
        mask: torch.Tensor | None = None,
        *,
        refine: bool = False,
        return_vertices: bool = False,
    ) -> FusedBody:
        """Fuse camera-frame view surfaces (what SAM 3D Body gives, after the topology bridge).

        Args:
            points_cam: ``[B, V, P, 3]`` (or ``[V, P, 3]`` for one frame) metres, each view in its
                own OpenCV camera frame (``pred_vertices + pred_cam_t``), body-model topology.
            cam_R, cam_t, mask, refine, return_vertices: as in :meth:`fuse_world`.
        """
        if points_cam.dim() == 3:
            points_cam = points_cam[None]
            mask = None if mask is None else mask.reshape(1, -1)
        check_shape(points_cam, ["B", "V", "P", 3], "points_cam")
        points_cam = finite_views(points_cam, mask)
        return self._fuse(points_cam, cam_R, cam_t, mask, in_camera=True, refine=refine,
                          return_vertices=return_vertices)

    def forward(self, points_cam: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
                mask: torch.Tensor | None = None) -> FusedBody:
        """Same as :meth:`fuse` with defaults."""
        return self.fuse(points_cam, cam_R, cam_t, mask)


__all__ = ["FusionModel", "finite_views"]
