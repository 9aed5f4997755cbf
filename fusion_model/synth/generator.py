"""Synthetic multi-view batches: true bodies in the world, random rigs, per-view monocular predictions.

One sample = a body (pose from the motion library or AMASS, random shape and yaw, feet on the
floor), a rig of 1-8 cameras looking at it, and per camera a SAM 3D Body-like prediction made
by the error model (:mod:`fusion_model.synth.errors`): its subsampled surface in the world frame
(what the per-frame pipeline gives the network after the topology bridge and the rig) and its
2D keypoints (the projection of its own 3D joints, as SAM 3D Body's ``pred_keypoints_2d`` are).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from fusion_model.frames import WORLD_FROM_SMPL_NP
from fusion_model.rotations import axis_angle_to_matrix
from fusion_model.synth.errors import DEFAULT_ERRORS, NO_ERRORS, ErrorModel, apply_errors
from fusion_model.synth.motions import sample_poses
from fusion_model.synth.posing import SubsetBody
from fusion_model.synth.rigs import RigArrays, random_rig


@dataclass(frozen=True)
class SynthConfig:
    """What a synthetic batch looks like.

    Attributes:
        view_probs: probability of 1, 2, 3, ... cameras per sample (its length is the padded
            view count ``C``).
        errors: the monocular error model.
        betas_std: std of the true shape coefficients (clipped at 2.5 std).
        kinds: motion kinds to draw from (``None``: all).
        distance, height: camera placement ranges, metres.
        turn_prob: share of bodies turned about the pelvis by a uniformly random rotation (bent
            over, lying, upside down), still resting on the floor: real motion (cartwheels, flips,
            falls) leaves the upright poses of the motion library.
        error_scales: each batch's error levels are ``errors`` scaled by one of these, drawn per
            batch (0: error-free views, no swaps); ``(1.0,)`` draws nothing.
    """

    view_probs: tuple[float, ...] = (0.1, 0.4, 0.3, 0.2)
    errors: ErrorModel = DEFAULT_ERRORS
    betas_std: float = 1.0
    kinds: tuple[str, ...] | None = None
    distance: tuple[float, float] = (1.5, 6.0)
    height: tuple[float, float] = (0.5, 2.5)
    turn_prob: float = 0.0
    error_scales: tuple[float, ...] = (1.0,)


@dataclass(frozen=True)
class PoseSource:
    """Poses to draw from instead of the procedural library (e.g. AMASS).

    Attributes:
        global_orient: ``[T, 3, 3]`` world-frame (z up) root orientations; yaw is re-randomised.
        body_pose: ``[T, 21, 3]`` axis-angle.
    """

    global_orient: np.ndarray
    body_pose: np.ndarray


@dataclass
class SynthBatch:
    """A synthetic batch, world frame (z up), metres; ``C`` padded views per sample.

    Attributes:
        points: ``[B, C, N, 3]`` each view's predicted subsampled surface, world frame.
        mask: ``[B, C]`` bool, views with a prediction.
        K, R, t: ``[B, C, 3, 3]``, ``[B, C, 3, 3]`` (``R_cam_from_world``), ``[B, C, 3]``.
        keypoints_2d: ``[B, C, 24, 2]`` pixels, projection of each view's predicted joints.
        view_joints: ``[B, C, 24, 3]`` each view's predicted joints, world frame.
        view_global_orient, view_body_pose, view_betas, view_transl: each view's predicted
            parameters (world frame): ``body(view_global_orient, view_body_pose, view_betas,
            view_transl)`` gives that view's full predicted mesh (without the surface noise).
        global_orient: ``[B, 3, 3]`` true world orientation; ``body_pose [B, 21, 3, 3]``;
            ``betas [B, S]``; ``transl [B, 3]``.
        joints: ``[B, 24, 3]`` true joints; ``gt_points [B, N, 3]`` true subsampled surface.
    """

    points: torch.Tensor
    mask: torch.Tensor
    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    keypoints_2d: torch.Tensor
    view_joints: torch.Tensor
    view_global_orient: torch.Tensor
    view_body_pose: torch.Tensor
    view_betas: torch.Tensor
    view_transl: torch.Tensor
    global_orient: torch.Tensor
    body_pose: torch.Tensor
    betas: torch.Tensor
    transl: torch.Tensor
    joints: torch.Tensor
    gt_points: torch.Tensor
    extras: dict = field(default_factory=dict)

    def to(self, device: torch.device | str) -> SynthBatch:
        kw = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in self.__dict__.items()}
        return SynthBatch(**kw)

    def select_views(self, views: list[int] | torch.Tensor) -> SynthBatch:
        """The same batch restricted to view slots ``views`` (e.g. one view alone)."""
        per_view = {"points", "mask", "K", "R", "t", "keypoints_2d", "view_joints",
                    "view_global_orient", "view_body_pose", "view_betas", "view_transl"}
        kw = {k: (v[:, views] if k in per_view else v) for k, v in self.__dict__.items()}
        return SynthBatch(**kw)


def _yaw(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*angle.shape, 3, 3)


class SynthGenerator:
    """Seeded source of :class:`SynthBatch` es for one body model and vertex subsample."""

    def __init__(self, arrays, indices: np.ndarray, config: SynthConfig = SynthConfig(), seed: int = 0,
                 poses: PoseSource | None = None, dtype: torch.dtype = torch.float32) -> None:
        self.body = SubsetBody(arrays, indices, dtype=dtype)
        self.config = config
        self.poses = poses
        self.dtype = dtype
        self.rng = np.random.default_rng(seed)
        self.gen = torch.Generator().manual_seed(int(seed) + 7919)

    def _true_bodies(self, B: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        rng = self.rng
        if self.poses is None:
            bp, root = sample_poses(B, rng, self.config.kinds)
            go = WORLD_FROM_SMPL_NP @ axis_angle_to_matrix(torch.as_tensor(root, dtype=torch.float64)).numpy()
        else:
            pick = rng.integers(len(self.poses.body_pose), size=B)
            bp, go = self.poses.body_pose[pick], self.poses.global_orient[pick]
        go = _yaw(rng.uniform(0, 2 * np.pi, B)) @ go
        if self.config.turn_prob > 0:
            turned = rng.random(B) < self.config.turn_prob
            go[turned] = Rotation.random(int(turned.sum()), random_state=rng).as_matrix() @ go[turned]
        S = self.body.num_betas
        betas = np.clip(rng.normal(0, self.config.betas_std, (B, min(S, 10))), -2.5, 2.5)
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=self.dtype)  # noqa: E731
        return t(go), axis_angle_to_matrix(t(bp)), t(betas)

    def _rot_mats(self, go: torch.Tensor, bp: torch.Tensor) -> torch.Tensor:
        eye = torch.eye(3, dtype=go.dtype).expand(*go.shape[:-2], 2, 3, 3)
        return torch.cat([go[..., None, :, :], bp, eye], dim=-3)

    def batch(self, batch_size: int, num_views: int | None = None, rig: RigArrays | None = None) -> SynthBatch:
        """``batch_size`` samples; ``num_views`` fixes the camera count (else drawn from
        ``config.view_probs``); ``rig`` fixes the cameras (else a random rig per sample). Bodies
        come from the motion library (or ``poses``), with random shape and yaw, on the floor."""
        B, rng = batch_size, self.rng
        go, bp, betas = self._true_bodies(B)
        pts0, joints0 = self.body(self._rot_mats(go, bp), betas)
        # Feet on the floor, pelvis near the origin of the floor plane (or of the given rig's view).
        centre_xy = rng.normal(0, 0.3, (B, 2))
        if rig is not None:
            centre_xy = centre_xy + _rig_focus(rig)[None]
        transl = torch.zeros(B, 3, dtype=self.dtype)
        transl[:, :2] = torch.as_tensor(centre_xy, dtype=self.dtype) - joints0[:, 0, :2]
        transl[:, 2] = -pts0[..., 2].min(dim=1).values
        return self.observe(go, bp, betas, transl, num_views, rig, posed=(pts0, joints0))

    def observe(self, go: torch.Tensor, bp: torch.Tensor, betas: torch.Tensor, transl: torch.Tensor,
                num_views: int | None = None, rig: RigArrays | None = None,
                posed: tuple[torch.Tensor, torch.Tensor] | None = None,
                frame_rate: float | None = None) -> SynthBatch:
        """Given true bodies (``go [B, 3, 3]`` world, ``bp [B, 21, 3, 3]``, ``betas [B, S]``,
        ``transl [B, 3]`` metres), the cameras (``rig``, else a random rig per body) and each
        camera's monocular prediction. ``posed``: the bodies' points and joints without ``transl``
        when already computed. ``frame_rate``: the bodies are one sequence at that rate, in time
        order (the error model's ``correlation_s`` then applies; ``None``: independent samples)."""
        B, rng, cfg = go.shape[0], self.rng, self.config
        pts0, joints0 = self.body(self._rot_mats(go, bp), betas) if posed is None else posed
        gt_points, joints = pts0 + transl[:, None], joints0 + transl[:, None]

        if rig is not None:
            C = rig.num_cameras
        else:
            C = len(cfg.view_probs) if num_views is None else num_views
        if num_views is None and rig is None:
            counts = rng.choice(np.arange(1, C + 1), size=B, p=np.asarray(cfg.view_probs) / sum(cfg.view_probs))
        else:
            counts = np.full(B, C)
        K = np.tile(np.eye(3), (B, C, 1, 1))
        R = np.tile(np.eye(3), (B, C, 1, 1))
        tt = np.zeros((B, C, 3))
        tt[..., 2] = 3.0
        for b in range(B):
            r = rig if rig is not None else random_rig(
                rng, int(counts[b]), subject=joints[b, 0].double().numpy(), distance=cfg.distance, height=cfg.height)
            n = r.num_cameras
            K[b, :n], R[b, :n], tt[b, :n] = r.K, r.R, r.t
        K, R, tt = (torch.as_tensor(a, dtype=self.dtype) for a in (K, R, tt))
        mask = torch.as_tensor(np.arange(C)[None] < counts[:, None])
        centres = -torch.einsum("bcji,bcj->bci", R, tt)

        errors = cfg.errors
        if len(cfg.error_scales) > 1:
            scale = float(rng.choice(np.asarray(cfg.error_scales)))
            errors = errors.scaled(scale) if scale > 0 else replace(NO_ERRORS, miss_prob=errors.miss_prob)
        err = apply_errors(errors, go, bp, betas, joints, R, centres, self.gen, frame_rate)
        mask = mask & ~err.missed
        mask[:, 0] |= ~mask.any(1)                      # every sample keeps at least one view
        # Pose only the view slots that have a camera (padded slots stay at zero).
        has_cam = torch.as_tensor(np.arange(C)[None] < counts[:, None])
        sel_pts, sel_joints = self.body(self._rot_mats(err.global_orient[has_cam], err.body_pose[has_cam]),
                                        err.betas[has_cam])
        v_pts = sel_pts.new_zeros(B, C, *sel_pts.shape[1:])
        v_joints = sel_joints.new_zeros(B, C, *sel_joints.shape[1:])
        v_pts[has_cam], v_joints[has_cam] = sel_pts, sel_joints
        pelvis = joints[:, None, 0]
        pred_pelvis = centres + err.depth_scale[..., None] * (pelvis - centres) + err.pelvis_offset
        shift = pred_pelvis - v_joints[:, :, 0]
        v_joints = v_joints + shift[:, :, None]
        noise = torch.randn(v_pts.shape, generator=self.gen, dtype=self.dtype) * errors.surface_m
        v_pts = v_pts + shift[:, :, None] + noise
        cam = torch.einsum("bcij,bckj->bcki", R, v_joints) + tt[:, :, None]
        uv = torch.einsum("bcij,bckj->bcki", K, cam)
        kp2d = uv[..., :2] / uv[..., 2:].clamp_min(1e-6)
        return SynthBatch(
            points=v_pts, mask=mask, K=K, R=R, t=tt, keypoints_2d=kp2d, view_joints=v_joints,
            view_global_orient=err.global_orient, view_body_pose=err.body_pose, view_betas=err.betas,
            view_transl=shift,
            global_orient=go, body_pose=bp, betas=betas, transl=transl, joints=joints, gt_points=gt_points,
            extras={"swapped": err.swapped},
        )


def _rig_focus(rig: RigArrays) -> np.ndarray:
    """Floor-plane point nearest to the cameras' optical axes (where a rig looks), ``[2]`` metres."""
    c = rig.centres[:, :2]
    d = rig.R[:, 2, :2]                              # viewing directions in the floor plane
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    P = np.eye(2)[None] - d[:, :, None] * d[:, None, :]
    A = P.sum(0)
    if rig.num_cameras < 2 or np.linalg.cond(A) > 1e6:
        return c.mean(0) + 3.0 * d.mean(0)
    return np.linalg.solve(A, np.einsum("cij,cj->i", P, c))


__all__ = ["SynthConfig", "SynthBatch", "SynthGenerator", "PoseSource"]
