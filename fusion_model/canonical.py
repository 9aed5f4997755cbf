"""The canonical frame the fusion network sees its input in.

Calibrated mode (``frame="world"``): every view's surface is first taken to the rig's world
frame (z up, gravity along -z), then all views of one frame share one rotation about the world
z axis that puts the body's hip axis (right hip -> left hip, averaged over the available views,
projected on the floor plane) along +x. The rule uses only the surfaces, never the cameras, so
moving or adding cameras does not change what the network sees. Each view's own centroid is
removed last: the network never sees depth errors, and the root translation comes from the
calibrated rays instead (:mod:`fusion_model.root`).

A body whose hip axis lies along +x stands like the stand-in/SMPL body placed in the world with
identity orientation (left along +x, facing -y, see ``docs/conventions.md``), so the network
predicts orientations near a fixed reference and only the residual yaw, tilt and pose.

Uncalibrated mode (``frame="camera"``): each view stays in its own camera frame (OpenCV axes),
centroid removed, as the original Fast SAM 3D Body network does; the orientation it predicts is
then relative to the main camera (the first available view).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from fusion_model._checks import check_shape

Frame = Literal["world", "camera"]
FRAMES: tuple[str, ...] = ("world", "camera")

LEFT_HIP, RIGHT_HIP = 1, 2


@dataclass(frozen=True)
class Canonical:
    """Network input and the rotation that relates it to the world.

    Attributes:
        points: ``[B, V, N, 3]`` metres, canonical frame, each view's centroid at the origin;
            masked views are zero.
        canon_from_world: ``[B, 3, 3]``: ``x_canon = canon_from_world @ (x_world - centroid)``.
            In camera mode it is the main (first available) camera's ``R_cam_from_world``.
        centroids: ``[B, V, 3]`` metres, world frame: each view's surface centroid.
        view_dirs: ``[B, V, 3]`` unit viewing directions (camera centre -> surface centroid) in the
            canonical frame, zero for masked views (or all zero when no cameras were given).
    """

    points: torch.Tensor
    canon_from_world: torch.Tensor
    centroids: torch.Tensor
    view_dirs: torch.Tensor


def yaw_rotation(angle: torch.Tensor) -> torch.Tensor:
    """``(*)`` radians -> ``(*, 3, 3)`` rotation by ``angle`` about world +z."""
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).reshape(*angle.shape, 3, 3)


def hip_yaw(points_world: torch.Tensor, mask: torch.Tensor, hip_regressor: torch.Tensor) -> torch.Tensor:
    """Yaw (radians, about world z) of the views' mean hip axis, ``[B]``.

    Args:
        points_world: ``[B, V, N, 3]`` metres, world frame.
        mask: ``[B, V]`` bool, available views (at least one per row).
        hip_regressor: ``[2, N]`` rows regressing the left and right hip from the surface.
    """
    hips = torch.einsum("jn,bvnc->bvjc", hip_regressor.to(points_world.dtype), points_world)
    axis = hips[:, :, 0] - hips[:, :, 1]                             # right -> left hip, [B, V, 3]
    axis = torch.where(mask[..., None], axis, torch.zeros_like(axis)).sum(1)
    return torch.atan2(axis[:, 1], axis[:, 0])


def canonicalize(
    points_world: torch.Tensor,
    mask: torch.Tensor,
    hip_regressor: torch.Tensor,
    frame: Frame = "world",
    cam_R: torch.Tensor | None = None,
    cam_centres: torch.Tensor | None = None,
) -> Canonical:
    """World-frame view surfaces -> the network's canonical input.

    Args:
        points_world: ``[B, V, N, 3]`` metres, world frame (z up): each view's subsampled
            surface in the body model's topology.
        mask: ``[B, V]`` bool; views marked False are ignored (and zeroed in the output).
        hip_regressor: ``[2, N]``: left-hip and right-hip rows of the subsample regressor.
        frame: ``"world"`` (calibrated, see module doc) or ``"camera"`` (uncalibrated).
        cam_R: ``[B, V, 3, 3]`` ``R_cam_from_world``; needed for ``frame="camera"`` only.
        cam_centres: ``[B, V, 3]`` camera centres, world frame, for the viewing directions.
    """
    check_shape(points_world, ["B", "V", "N", 3], "points_world")
    check_shape(mask, ["B", "V"], "mask")
    if frame not in FRAMES:
        raise ValueError(f"frame: expected one of {FRAMES}, got {frame!r}")
    mask = mask.bool()
    centroids = points_world.mean(dim=2)
    centred = points_world - centroids[:, :, None]
    if frame == "world":
        canon_from_world = yaw_rotation(-hip_yaw(points_world, mask, hip_regressor))
        points = torch.einsum("bij,bvnj->bvni", canon_from_world, centred)
    else:
        if cam_R is None:
            raise ValueError("canonicalize: frame='camera' needs cam_R [B, V, 3, 3]")
        check_shape(cam_R, [points_world.shape[0], points_world.shape[1], 3, 3], "cam_R")
        cam_R = cam_R.to(points_world.dtype)
        main = mask.int().argmax(dim=1)                              # first available view
        canon_from_world = cam_R[torch.arange(cam_R.shape[0], device=cam_R.device), main]
        points = torch.einsum("bvij,bvnj->bvni", cam_R, centred)
    points = torch.where(mask[:, :, None, None], points, torch.zeros_like(points))
    if cam_centres is None:
        dirs = torch.zeros_like(centroids)
    else:
        world_dirs = torch.nn.functional.normalize(centroids - cam_centres.to(centroids.dtype), dim=-1)
        if frame == "world":
            dirs = torch.einsum("bij,bvj->bvi", canon_from_world, world_dirs)
        else:
            dirs = torch.einsum("bvij,bvj->bvi", cam_R, world_dirs)
        dirs = torch.where(mask[..., None], dirs, torch.zeros_like(dirs))
    return Canonical(points=points, canon_from_world=canon_from_world, centroids=centroids, view_dirs=dirs)
