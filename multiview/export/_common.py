"""Shared pieces of the exporters: per-person segments, output names, frame changes."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import torch

from fusion_model.body import BodyModel
from fusion_model.frames import WORLD_FROM_SMPL_NP
from fusion_model.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from multiview.result import Result

Frame = Literal["z-up", "y-up"]
FRAMES: tuple[str, ...] = ("z-up", "y-up")
"""``z-up``: mvfuse's world frame (gravity along -z). ``y-up``: SMPL's canonical frame,
``x_yup = WORLD_FROM_SMPL^T @ x_world`` (``fusion_model.frames``), what glTF and most BVH
tools expect."""


def frame_from_world(frame: str) -> np.ndarray:
    """``(3, 3)`` rotation taking world (z up) coordinates to ``frame``."""
    if frame == "z-up":
        return np.eye(3)
    if frame == "y-up":
        return WORLD_FROM_SMPL_NP.T.copy()
    raise ValueError(f"frame must be one of {FRAMES}, got '{frame}'")


def segments(result: Result, person: int) -> list[tuple[int, int]]:
    """``(start, stop)`` frame ranges of the runs of valid frames of person index ``person``."""
    d = np.diff(np.concatenate([[0], result.valid[person].astype(np.int8), [0]]))
    return [(int(a), int(b)) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]


def segment_paths(out: Path, result: Result) -> list[tuple[int, int, int, Path]]:
    """``(person index, start, stop, path)`` for every valid run of every person.

    One person with one run writes ``out`` itself; otherwise the stem gets
    ``_person{id}`` and, for a person with several runs, ``_part{k}``.
    """
    runs = [(p, a, b) for p in range(result.num_people) for a, b in segments(result, p)]
    if len(runs) == 1:
        p, a, b = runs[0]
        return [(p, a, b, out)]
    items = []
    for p in range(result.num_people):
        mine = [(a, b) for q, a, b in runs if q == p]
        pid = int(result.person_ids[p])
        for k, (a, b) in enumerate(mine):
            part = f"_part{k}" if len(mine) > 1 else ""
            items.append((p, a, b, out.with_name(f"{out.stem}_person{pid}{part}{out.suffix}")))
    return items


def reframe_root(global_orient: np.ndarray, transl: np.ndarray, root_rest: np.ndarray,
                 new_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame root ``(global_orient [N,3] axis-angle, transl [N,3] m)`` -> another frame.

    SMPL rotates about the rest root joint ``root_rest`` ``[N, 3]`` (or ``[3]``, canonical frame)
    and adds ``transl`` afterwards, so the root position ``root_rest + transl`` is what moves
    with the frame: ``transl' = M (root_rest + transl) - root_rest`` and ``R' = M R``.
    """
    M = torch.as_tensor(new_from_world, dtype=torch.float64)
    R = axis_angle_to_matrix(torch.as_tensor(np.asarray(global_orient, np.float64)))
    orient = matrix_to_axis_angle(M @ R).numpy()
    root = np.asarray(root_rest, np.float64)
    new_transl = (root + np.asarray(transl, np.float64)) @ np.asarray(new_from_world).T - root
    return orient, new_transl


def rest_joints(body_model: BodyModel, betas: np.ndarray) -> np.ndarray:
    """``[..., 24, 3]`` rest-pose (T-pose) joints of ``betas [..., S]``, metres, canonical frame (y up)."""
    b = torch.as_tensor(np.asarray(betas), dtype=body_model.dtype)
    lead = b.shape[:-1]
    eye = torch.eye(3, dtype=body_model.dtype)
    with torch.no_grad():
        j = body_model.joints(eye.expand(lead + (3, 3)), eye.expand(lead + (21, 3, 3)), b)
    return j.double().numpy()


def person_betas(result: Result, person: int, start: int, stop: int) -> np.ndarray:
    """``[S]`` one shape for a segment: the mean betas over its frames (constant after smoothing)."""
    return result.betas[person, start:stop].astype(np.float64).mean(axis=0)
