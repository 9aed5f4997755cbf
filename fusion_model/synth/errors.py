"""Monocular error model: what a SAM 3D Body-like single-view prediction gets wrong.

Applied per view to the true body parameters, in the view's camera geometry:

* depth along the camera ray (a relative error of the pelvis distance), plus a small image-plane
  offset of the pelvis (2D localisation error);
* global rotation error, anisotropic in the camera frame (tilt toward/away from the camera, the
  hardest direction monocularly, is largest), larger when the person faces away;
* per-joint pose noise, larger for distal joints and for joints on the far side of the body
  from the camera (self-occluded). Most of it is *depth-ambiguous*: each bone turns about the
  axis perpendicular to itself and to the camera ray, so its far end moves along the ray and its
  2D projection barely changes. That is the error a monocular network that fits 2D evidence
  makes (and the one no single-view prior can undo, since both answers are plausible); a second
  camera at another angle sees it as a 2D displacement. The rest is isotropic;
* shape noise on the betas, and a small per-vertex surface noise;
* occasional left/right confusions of the legs (the classic monocular swap) and missed views.

Over time the errors are independent from frame to frame by default. A real per-image estimator's
are not: consecutive images look alike, so its errors drift slowly (per-frame HMR methods on
3DPW show acceleration errors several times below what independent errors of their size would
give). ``correlation_s`` makes every draw of a sequence (frames in time order, the
``frame_rate`` of :func:`apply_errors`) a stationary first-order autoregressive process with
that time constant (:func:`correlated_normal`), and swaps and missed views a two-state Markov
chain whose events last ``correlation_s`` on average: the same marginal levels, the same swap and
miss rates, but errors that persist. Independent samples
(the procedural training and evaluation sets) stay independent.

:data:`DEFAULT_ERRORS` is tuned so that single-view errors land near SAM 3D Body's published
levels (3DPW MPJPE about 55-60 mm, PA-MPJPE 30-34 mm; EMDB about 62-65 / 37-38 mm); the
measured levels are stated in ``docs/fusion_model.md`` and checked by ``tests/test_synth_errors.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from fusion_model.linalg import constant_on
from fusion_model.rotations import axis_angle_to_matrix
from fusion_model.skeleton import MIRROR, NUM_BODY_JOINTS, PARENTS
from fusion_model.surface_fit import part_rotations_from_local

# Relative per-joint noise (joints 1..21): distal joints and limbs are harder than the trunk.
_JOINT_SCALE = np.array([
    1.0, 1.0, 0.5, 1.1, 1.1, 0.5, 1.0, 1.0, 0.5, 0.6, 0.6,     # hips, spine1, knees, spine2, ankles, spine3, feet
    0.7, 0.5, 0.5, 0.8, 1.2, 1.2, 1.4, 1.4, 1.1, 1.1,          # neck, collars, head, shoulders, elbows, wrists
], dtype=np.float32)

_LEG_JOINTS = (1, 2, 4, 5, 7, 8, 10, 11)

# The child whose position each body joint's rotation moves (spine3: the neck); -1 for the leaves
# (feet, head), which have no bone below them to tilt in depth.
_CHILD = tuple(12 if j == 9 else next((c for c, p in enumerate(PARENTS) if p == j), -1)
               for j in range(1, 1 + NUM_BODY_JOINTS))
# As tensors made once (also what lets the view fusion, which calls the functions below, export as
# a graph: arrays converted inside a traced function become untraceable captured values).
_JOINT_SCALE_T = torch.from_numpy(_JOINT_SCALE)
_CHILD_IDX = torch.as_tensor([max(c, 0) for c in _CHILD])
_LEAF = torch.as_tensor([c < 0 for c in _CHILD])


def _mirror_index(joints: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """For body joints ``joints`` (ids 1..21): where each of the 21 rotations comes from when
    mirrored (its mirror joint, or itself), and which of them are mirrored."""
    body = range(1, 1 + NUM_BODY_JOINTS)
    return (torch.as_tensor([MIRROR[j] - 1 if j in joints else j - 1 for j in body]),
            torch.as_tensor([j in joints for j in body]))


_LEG_MIRROR_PERM, _LEG_MASK = _mirror_index(_LEG_JOINTS)
_MIRROR_SIGNS = torch.tensor([[1.0, -1.0, -1.0], [-1.0, 1.0, 1.0], [-1.0, 1.0, 1.0]])   # m_i m_k, m = (-1, 1, 1)


@dataclass(frozen=True)
class ErrorModel:
    """Parameters of the monocular error model (degrees, metres, relative units as named)."""

    depth_rel: float = 0.06          # std of the relative pelvis depth error along the ray
    image_plane_m: float = 0.012     # std of the pelvis offset across the ray, metres
    rot_deg: tuple[float, float, float] = (4.6, 3.4, 2.2)   # std about camera x, y, z
    back_facing_gain: float = 0.4    # extra rotation/pose error when facing away (x (1 + gain))
    pose_deg: float = 1.5            # isotropic per-joint pose noise std at scale 1 (see _JOINT_SCALE)
    depth_pose_deg: float = 3.5      # depth-ambiguous per-joint pose noise std at scale 1
    occlusion_gain: float = 1.0      # extra pose noise for fully self-occluded joints
    betas_std: float = 0.25          # shape noise std per coefficient
    surface_m: float = 0.004         # per-vertex surface noise std, metres
    swap_prob: float = 0.03          # probability of a left/right leg confusion per view
    miss_prob: float = 0.05          # probability that a view has no prediction
    correlation_s: float = 0.0       # time constant of the errors over a sequence's frames, s (0: independent)

    def scaled(self, s: float) -> ErrorModel:
        """All noise levels times ``s`` (probabilities unchanged): harder or easier data."""
        return replace(self, depth_rel=self.depth_rel * s, image_plane_m=self.image_plane_m * s,
                       rot_deg=tuple(r * s for r in self.rot_deg), pose_deg=self.pose_deg * s,
                       depth_pose_deg=self.depth_pose_deg * s,
                       betas_std=self.betas_std * s, surface_m=self.surface_m * s)


DEFAULT_ERRORS = ErrorModel()
"""Tuned to SAM 3D Body's 3DPW level (single view: MPJPE about 57 mm, PA-MPJPE about 32 mm)."""
EMDB_LIKE_ERRORS = replace(DEFAULT_ERRORS.scaled(1.08), pose_deg=DEFAULT_ERRORS.pose_deg * 1.2,
                           depth_pose_deg=DEFAULT_ERRORS.depth_pose_deg * 1.2)
"""About SAM 3D Body's EMDB level: harder, in-the-wild motion, so everything 8 % larger and the
articulated pose 20 % (EMDB's PA-MPJPE is a larger share of its MPJPE than 3DPW's)."""
NO_ERRORS = ErrorModel(depth_rel=0, image_plane_m=0, rot_deg=(0, 0, 0), pose_deg=0, depth_pose_deg=0, betas_std=0,
                       surface_m=0, swap_prob=0, miss_prob=0)


@dataclass(frozen=True)
class ViewErrors:
    """Per-view perturbed parameters, ``[B, C, ...]`` (C views), world frame.

    Attributes:
        global_orient: ``[B, C, 3, 3]`` world-frame root orientation of each view's prediction.
        body_pose: ``[B, C, 21, 3, 3]``.
        betas: ``[B, C, S]``.
        depth_scale: ``[B, C]``: the predicted pelvis lies at ``centre + depth_scale * (p - centre)``.
        pelvis_offset: ``[B, C, 3]`` metres, world, perpendicular to the ray.
        swapped: ``[B, C]`` bool, legs confused left/right.
        missed: ``[B, C]`` bool, the view has no prediction.
    """

    global_orient: torch.Tensor
    body_pose: torch.Tensor
    betas: torch.Tensor
    depth_scale: torch.Tensor
    pelvis_offset: torch.Tensor
    swapped: torch.Tensor
    missed: torch.Tensor


def mirror_pose(body_pose: torch.Tensor, joints: tuple[int, ...] = _LEG_JOINTS) -> torch.Tensor:
    """Swap left/right rotations of ``joints`` (ids 1..21) in ``(*, 21, 3, 3)``, mirrored in x.

    Mirroring across the body's sagittal plane (x -> -x) maps ``R`` to ``M R M`` with
    ``M = diag(-1, 1, 1)``, i.e. ``R_ik`` times ``m_i m_k``; the mirrored rotation moves to the
    mirror joint. One gather and one select (no per-joint writes: the view fusion calls this
    inside the exported graph).
    """
    perm, chosen = (_LEG_MIRROR_PERM, _LEG_MASK) if joints == _LEG_JOINTS else _mirror_index(joints)
    dev = body_pose.device
    mirrored = body_pose.index_select(-3, constant_on(perm, dev)) * constant_on(_MIRROR_SIGNS, dev)   # float64 stays
    return torch.where(constant_on(chosen, dev)[:, None, None], mirrored, body_pose)


def depth_ambiguous_axes(global_orient: torch.Tensor, body_pose: torch.Tensor, joints: torch.Tensor,
                         cam_centres: torch.Tensor) -> torch.Tensor:
    """Per view and body joint, the rotation axis that moves the joint's bone along the camera ray.

    The axis is ``bone x ray`` (world), normalised, then expressed in the parent joint's frame,
    where :func:`apply_errors` applies pose noise (``noise @ body_pose``): turning joint ``j`` about
    it moves its child toward or away from the camera, to first order without moving it in the
    image. Leaves (feet, head) get a zero axis.

    Args:
        global_orient: ``[B, 3, 3]`` world root orientation; body_pose: ``[B, 21, 3, 3]``.
        joints: ``[B, 24, 3]`` world joints; cam_centres: ``[B, C, 3]`` world.

    Returns:
        ``[B, C, 21, 3]`` unit axes (zero for leaves), parent frames.
    """
    world_rot = part_rotations_from_local(global_orient, body_pose)     # joint -> world, by id
    parent_rot = world_rot[:, list(PARENTS[1:1 + NUM_BODY_JOINTS])]      # [B, 21, 3, 3]
    child, leaf = constant_on(_CHILD_IDX, joints.device), constant_on(_LEAF, joints.device)
    bone = joints[:, child] - joints[:, 1:1 + NUM_BODY_JOINTS]           # [B, 21, 3]
    ray = joints[:, None, 1:1 + NUM_BODY_JOINTS] - cam_centres[:, :, None]   # [B, C, 21, 3]
    axis = torch.nn.functional.normalize(torch.linalg.cross(bone[:, None].expand_as(ray), ray), dim=-1)
    axis = torch.einsum("bjki,bcjk->bcji", parent_rot, axis)             # world -> parent frame: R^T a
    return axis.masked_fill(leaf[:, None], 0.0)


def view_difficulty(model: ErrorModel, global_orient: torch.Tensor, joints: torch.Tensor,
                    cam_centres: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """How hard each camera's view of the true body is, as :func:`apply_errors` scales its noise.

    Args:
        global_orient: ``[B, 3, 3]`` true world-frame root orientation.
        joints: ``[B, 24, 3]`` true world joints, metres.
        cam_centres: ``[B, C, 3]`` world, metres.

    Returns:
        ``boost [B, C]``: ``1 + back_facing_gain * facing_away`` (1 when the person faces the
        camera), which multiplies the rotation and pose noise; ``pose_scale [B, C, 21]``: each
        body joint's pose-noise multiplier (its ``_JOINT_SCALE``, times ``1 + occlusion_gain``
        when it lies behind the torso for that camera, times ``boost``); ``to_cam [B, C, 3]``:
        unit vectors from the pelvis to each camera.
    """
    # Facing: the body's forward axis is the world image of SMPL's +z.
    forward = global_orient[:, :, 2]                                     # [B, 3]
    to_cam = torch.nn.functional.normalize(cam_centres - joints[:, None, 0], dim=-1)
    facing_away = (-(forward[:, None] * to_cam).sum(-1)).clamp(0, 1)     # [B, C], 1 = back view
    boost = 1 + model.back_facing_gain * facing_away
    # Self-occluded joints are those farther from the camera than the torso.
    torso = joints[:, [0, 3, 6, 9]].mean(1)                              # [B, 3]
    rel = joints[:, 1:1 + NUM_BODY_JOINTS] - torso[:, None]              # [B, 21, 3]
    behind = (-(rel[:, None] * to_cam[:, :, None]).sum(-1) / 0.15).clamp(0, 1)   # [B, C, 21]
    scale = _JOINT_SCALE_T.to(dtype=joints.dtype, device=joints.device)
    return boost, scale * (1 + model.occlusion_gain * behind) * boost[..., None], to_cam


def correlated_normal(shape: tuple[int, ...], generator: torch.Generator, rho: float, dtype: torch.dtype,
                      device: torch.device | None = None) -> torch.Tensor:
    """Standard normal draws ``shape``, each series along dim 0 the stationary AR(1) process
    ``z_t = rho z_(t-1) + sqrt(1 - rho^2) e_t`` (unit variance at every step, lag-k correlation
    ``rho^k``); ``rho = 0`` gives the generator's plain draws, bit for bit."""
    e = torch.randn(*shape, generator=generator, dtype=dtype, device=device)
    if rho <= 0 or shape[0] < 2:
        return e
    from scipy.signal import lfilter

    x = e.double().cpu().numpy()
    # z_0 = e_0 (stationary start); then the recursion, its first step seeded with rho z_0.
    rest = lfilter([np.sqrt(1 - rho * rho)], [1.0, -rho], x[1:], axis=0, zi=rho * x[:1])[0]
    return torch.as_tensor(np.concatenate([x[:1], rest]), dtype=dtype, device=device)


def apply_errors(
    model: ErrorModel,
    global_orient: torch.Tensor,
    body_pose: torch.Tensor,
    betas: torch.Tensor,
    joints: torch.Tensor,
    cam_R: torch.Tensor,
    cam_centres: torch.Tensor,
    generator: torch.Generator,
    frame_rate: float | None = None,
) -> ViewErrors:
    """Perturb the true body once per camera.

    Args:
        global_orient: ``[B, 3, 3]`` true world-frame root orientation.
        body_pose: ``[B, 21, 3, 3]`` true joint rotations.
        betas: ``[B, S]``.
        joints: ``[B, 24, 3]`` true world joints (for facing and self-occlusion).
        cam_R: ``[B, C, 3, 3]`` ``R_cam_from_world``.
        cam_centres: ``[B, C, 3]`` world.
        generator: torch random generator (seeded by the caller).
        frame_rate: frames per second when the ``B`` bodies are one sequence in time order: then
            ``model.correlation_s`` applies (module doc). ``None``: independent samples.
    """
    B, C = cam_R.shape[:2]
    dt, dev = global_orient.dtype, global_orient.device
    rho = float(np.exp(-1.0 / (frame_rate * model.correlation_s))) if frame_rate and model.correlation_s > 0 else 0.0

    def randn(*shape: int) -> torch.Tensor:
        return correlated_normal(shape, generator, rho, dt, dev)

    def events(prob: float, *shape: int) -> torch.Tensor:
        u = torch.rand(*shape, generator=generator, dtype=dt, device=dev)
        if rho == 0:
            return u < prob
        # A two-state Markov chain over the frames: the rate stays ``prob``, each event lasts
        # ``correlation_s`` on average (leaving it has probability 1 / that many frames).
        leave = min(1.0, 1.0 / (frame_rate * model.correlation_s))
        enter = min(1.0, prob * leave / max(1.0 - prob, 1e-9))
        state = [u[0] < prob]
        for t in range(1, shape[0]):
            state.append(torch.where(state[-1], u[t] >= leave, u[t] < enter))
        return torch.stack(state)

    boost, pose_scale, to_cam = view_difficulty(model, global_orient, joints, cam_centres)

    # Global rotation error, drawn in camera axes.
    rot_std = torch.tensor(np.deg2rad(model.rot_deg), dtype=dt, device=dev)
    omega = randn(B, C, 3) * rot_std * boost[..., None]
    err_cam = axis_angle_to_matrix(omega)
    err_world = cam_R.transpose(-1, -2) @ err_cam @ cam_R
    go = err_world @ global_orient[:, None]

    # Per-joint pose noise, scaled by the view's difficulty.
    omega = randn(B, C, NUM_BODY_JOINTS, 3) * (np.deg2rad(model.pose_deg) / np.sqrt(3))
    if model.depth_pose_deg:
        omega = omega + randn(B, C, NUM_BODY_JOINTS, 1) * np.deg2rad(model.depth_pose_deg) * \
            depth_ambiguous_axes(global_orient, body_pose, joints, cam_centres)
    noise = axis_angle_to_matrix(omega * pose_scale[..., None])
    bp = noise @ body_pose[:, None]

    swapped = events(model.swap_prob, B, C)
    if bool(swapped.any()):
        bp = torch.where(swapped[..., None, None, None], mirror_pose(bp), bp)

    bt = betas[:, None] + randn(B, C, betas.shape[-1]) * model.betas_std
    depth = 1 + randn(B, C) * model.depth_rel
    offset = randn(B, C, 3) * model.image_plane_m
    offset = offset - (offset * to_cam).sum(-1, keepdim=True) * to_cam  # across the ray only
    missed = events(model.miss_prob, B, C)
    return ViewErrors(go, bp, bt, depth, offset, swapped, missed)
