"""What the viewer shows for one frame, computed from a result, a rig and a capture.

Kept apart from viser so it can be tested without a server. All positions are
world frame (z up), metres.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from calib import Rig
from multiview.result import Result

# Stable, distinguishable colours (Okabe-Ito), RGB 0-255: people use them in order,
# cameras start from the other end so that camera 0 and person 0 differ.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (0, 114, 178), (230, 159, 0), (0, 158, 115), (204, 121, 167),
    (86, 180, 233), (213, 94, 0), (240, 228, 66), (120, 120, 120),
)


def person_color(i: int) -> tuple[int, int, int]:
    return PALETTE[i % len(PALETTE)]


def camera_color(i: int) -> tuple[int, int, int]:
    return PALETTE[(len(PALETTE) - 1 - i) % len(PALETTE)]


@dataclass(frozen=True)
class PersonFrame:
    """One fused person in one frame."""

    person_id: int
    valid: bool
    single_view: bool
    joints: np.ndarray  # (24, 3) world, m
    vertices: np.ndarray | None  # (V, 3) world, m; None without a body model
    view_weights: np.ndarray  # (C,) fusion weight per camera
    error_mm: float | None  # MPJPE against ground truth, root-aligned, mm; None without truth


@dataclass(frozen=True)
class FrameContent:
    """Everything drawn for frame ``index``."""

    index: int
    timestamp: float
    people: tuple[PersonFrame, ...]
    view_points: dict[str, tuple[np.ndarray, ...]] = field(default_factory=dict)  # camera -> per-person (N, 3)
    truth_joints: tuple[np.ndarray, ...] = ()  # per true person (24, 3)
    truth_vertices: tuple[np.ndarray, ...] = ()  # per true person (V, 3)


BodyFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""(global_orient (P,3) aa world, body_pose (P,21,3) aa, betas (P,S), transl (P,3)) -> vertices (P,V,3)."""

ViewsFn = Callable[[int], dict[str, tuple[np.ndarray, ...]]]
"""frame index -> camera name -> per-person world-frame input surface points (N, 3)."""

TruthFn = Callable[[int], tuple[np.ndarray, np.ndarray | None]]
"""frame index -> (true joints (P, 24, 3), true vertices (P, V, 3) or None), world frame."""


def body_fn_from_model(model: torch.nn.Module) -> BodyFn:
    """Wrap a ``fusion_model`` body model as a :data:`BodyFn` (axis-angle, float32, no grad)."""

    def fn(go: np.ndarray, bp: np.ndarray, betas: np.ndarray, transl: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = model(
                torch.as_tensor(go, dtype=torch.float32), torch.as_tensor(bp, dtype=torch.float32),
                torch.as_tensor(betas, dtype=torch.float32), torch.as_tensor(transl, dtype=torch.float32),
                rotation="axis_angle",
            )
        return out.vertices.numpy()

    return fn


def root_aligned_mpjpe_mm(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean per-joint error in mm after aligning the pelvis (joint 0); ``(24, 3)`` each."""
    return float(np.linalg.norm((pred - pred[0]) - (true - true[0]), axis=-1).mean() * 1e3)


class SceneContent:
    """Per-frame content of a result, its rig and (optionally) its capture and truth."""

    def __init__(
        self,
        result: Result | None,
        rig: Rig | None,
        *,
        body_fn: BodyFn | None = None,
        faces: np.ndarray | None = None,
        views_fn: ViewsFn | None = None,
        truth_fn: TruthFn | None = None,
    ) -> None:
        if result is None and rig is None:
            raise ValueError("the viewer needs a result, a capture or a rig to show")
        if result is not None and rig is not None:
            missing = [n for n in result.camera_names if n not in rig.names]
            if missing:
                raise ValueError(f"result cameras {missing} are not in the rig (it has {rig.names})")
        self.result, self.rig = result, rig
        self.body_fn, self.faces = body_fn, faces
        self.views_fn, self.truth_fn = views_fn, truth_fn
        self._errors: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return self.result.num_frames if self.result is not None else 1

    @property
    def camera_names(self) -> list[str]:
        if self.rig is not None:
            return self.rig.names
        return list(self.result.camera_names) if self.result is not None else []

    def frame(self, k: int) -> FrameContent:
        """Content of frame ``k`` (clamped to the valid range)."""
        k = int(np.clip(k, 0, self.num_frames - 1))
        people: list[PersonFrame] = []
        truth_j: np.ndarray | None = None
        truth_v: np.ndarray | None = None
        if self.truth_fn is not None:
            truth_j, truth_v = self.truth_fn(k)
        r = self.result
        if r is not None:
            verts = None
            if self.body_fn is not None and r.num_people:
                verts = self.body_fn(r.global_orient[:, k], r.body_pose[:, k], r.betas[:, k], r.transl[:, k])
            # Weights are re-ordered from the result's camera order to the viewer's (the rig's).
            order = [r.camera_names.index(n) if n in r.camera_names else -1 for n in self.camera_names]
            for p in range(r.num_people):
                w = np.array([r.view_weights[p, k, c] if c >= 0 else 0.0 for c in order], np.float32)
                err = None
                if truth_j is not None and bool(r.valid[p, k]) and p < len(truth_j):
                    err = root_aligned_mpjpe_mm(r.joints[p, k], truth_j[p])
                people.append(PersonFrame(
                    int(r.person_ids[p]), bool(r.valid[p, k]), bool(r.single_view[p, k]),
                    np.asarray(r.joints[p, k]), None if verts is None else verts[p], w, err,
                ))
        return FrameContent(
            index=k,
            timestamp=float(r.timestamps[k]) if r is not None else 0.0,
            people=tuple(people),
            view_points=self.views_fn(k) if self.views_fn is not None else {},
            truth_joints=tuple(truth_j) if truth_j is not None else (),
            truth_vertices=tuple(truth_v) if truth_v is not None else (),
        )

    def per_frame_error_mm(self) -> np.ndarray:
        """``(T,)`` mean over valid people of the root-aligned MPJPE vs truth (NaN where none)."""
        if self._errors is None:
            T = self.num_frames
            errs = np.full(T, np.nan)
            if self.result is not None and self.truth_fn is not None:
                r = self.result
                for k in range(T):
                    tj, _ = self.truth_fn(k)
                    e = [root_aligned_mpjpe_mm(r.joints[p, k], tj[p])
                         for p in range(min(r.num_people, len(tj))) if r.valid[p, k]]
                    if e:
                        errs[k] = float(np.mean(e))
            self._errors = errs
        return self._errors

    def worst_frame(self) -> int | None:
        """Frame with the largest error against truth; without truth, the lowest max view weight."""
        errs = self.per_frame_error_mm()
        if np.isfinite(errs).any():
            return int(np.nanargmax(errs))
        if self.result is not None and self.result.num_people:
            conf = np.where(self.result.valid, self.result.view_weights.max(axis=-1), np.inf).min(axis=0)
            return int(np.argmin(conf)) if np.isfinite(conf).any() else None
        return None

    def root_trajectory(self, person_index: int) -> np.ndarray:
        """``(T', 3)`` pelvis positions of a person over the frames where it is valid."""
        r = self.result
        if r is None:
            return np.zeros((0, 3))
        return r.joints[person_index, r.valid[person_index], 0]

