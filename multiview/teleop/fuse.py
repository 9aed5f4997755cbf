"""The runtime's fusion step as a small protocol, so any per-frame fuser plugs in.

A :data:`FuseFn` takes the predictions of one frame set -- per camera, in rig order,
the list of :class:`~multiview.predictions.View` s that camera's estimator returned
(empty when it saw nobody, or when the camera had no frame) -- plus the set's capture
timestamp, and returns the fused people as world-frame :class:`PersonState` s.
:func:`person_state` builds one from the usual SMPL-format arrays.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from multiview.predictions import View
from multiview.teleop.schema import PersonState

if TYPE_CHECKING:
    from calib import Rig
    from fusion_model.body import BodyModel
    from fusion_model.fusion import FusionModel
    from multiview.bridge import TopologyBridge
    from multiview.pipeline import FusionPipeline
    from multiview.teleop.config import FusionConfig

FuseFn = Callable[[Sequence[Sequence[View]], float], Sequence[PersonState]]
"""``fuse(views_per_camera, timestamp_s) -> people`` (see module doc)."""


def person_state(person_id: int, global_orient: np.ndarray, body_pose: np.ndarray, betas: np.ndarray,
                 transl: np.ndarray, joints: np.ndarray, view_weights: np.ndarray,
                 single_view: bool | None = None) -> PersonState:
    """A :class:`PersonState` from SMPL-format arrays.

    Args:
        global_orient: ``[3]`` axis-angle, root rotation in the world frame (z up).
        body_pose: ``[21, 3]`` (or ``[63]``) axis-angle, joints 1..21 relative to their parents.
        betas: ``[S]`` shape coefficients.
        transl: ``[3]`` m, SMPL translation in the world (root = J0(betas) + transl).
        joints: ``[24, 3]`` m, world-frame SMPL joints.
        view_weights: ``[C]`` fusion weight of each camera.
        single_view: default: exactly one weight is positive.
    """
    w = np.asarray(view_weights, dtype=np.float64).reshape(-1)
    joints = np.asarray(joints, dtype=np.float64).reshape(24, 3)
    q = Rotation.from_rotvec(np.asarray(global_orient, dtype=np.float64).reshape(3)).as_quat(scalar_first=True)
    return PersonState(
        person_id=int(person_id),
        root_position=joints[0].copy(),
        root_quat_wxyz=q if q[0] >= 0 else -q,
        transl=np.asarray(transl, dtype=np.float64).reshape(3),
        joints=joints,
        body_pose=np.asarray(body_pose, dtype=np.float64).reshape(21, 3),
        betas=np.asarray(betas, dtype=np.float64).reshape(-1),
        view_weights=w,
        single_view=bool(np.count_nonzero(w > 0) == 1) if single_view is None else bool(single_view),
    )


def person_is_finite(p: PersonState) -> bool:
    """True when every array of ``p`` is finite (the runtime drops the others)."""
    return all(np.all(np.isfinite(a)) for a in p.arrays().values())


def pipeline_fuse(pipeline: "FusionPipeline") -> FuseFn:
    """The shared per-frame :class:`~multiview.pipeline.FusionPipeline` as a :data:`FuseFn`.

    The pipeline tracks identities across calls (its tracker), so ``person_id`` is stable.
    """

    def fuse(views: Sequence[Sequence[View]], timestamp: float) -> list[PersonState]:
        return [person_state(p.person_id, p.global_orient, p.body_pose, p.betas, p.transl, p.joints,
                             p.view_weights, single_view=p.single_view)
                for p in pipeline.fuse_frame(views, timestamp)]

    return fuse


class FusionEngine(Protocol):
    """A loaded fusion (weights, body model, topology bridge) that fuses for any rig.

    ``fuse_fn(rig)`` is called once per rig: at start with a rig file, and again when the rig is
    calibrated live (``--rig auto``); it must be cheap next to loading the weights.
    """

    @property
    def body(self) -> "BodyModel":
        """The body model the fused poses are for (its ``kind`` and ``fingerprint`` go into recordings)."""

    def fuse_fn(self, rig: "Rig") -> FuseFn:
        """A fresh per-frame fuser (with its own identity tracker) for the cameras of ``rig``, in its order."""


@dataclass(frozen=True)
class PipelineEngine:
    """The :class:`~multiview.pipeline.FusionPipeline`, its fusion on any runtime (``fusion_model.runtimes``)."""

    fusion: "FusionModel"
    bridge: "TopologyBridge"

    @classmethod
    def load(cls, config: "FusionConfig", topology: str) -> "PipelineEngine":
        """Weights and body model from ``config`` (on ``config.runtime``, one thread: the live
        path fuses one frame at a time); the bridge for ``topology`` (``"body"``: identity;
        ``"mhr"``: the given MHR map, else ``$MVFUSE_MHR_ASSETS`` for a non-stand-in body, else the
        shipped MHR -> stand-in map; a clear error says what to pass when none fits)."""
        from fusion_model.checkpoint import load_fusion_model
        from fusion_model.graph_runtime import with_runtime
        from multiview.bridge import TopologyBridge, mhr_bridge_for

        fusion = with_runtime(load_fusion_model(config.model, config.body), config.runtime, threads=1)
        if topology == "body":
            bridge = TopologyBridge.identity(fusion.body.num_vertices)
        else:
            bridge = mhr_bridge_for(fusion.body, config.mhr_mapping, config.mhr_mesh)
        return cls(fusion, bridge)

    @property
    def body(self) -> "BodyModel":
        return self.fusion.body

    def prepare(self, views: int) -> None:
        """Build or load now what single frames of ``views`` cameras run on (a compiled runtime's
        graph; nothing for torch), so that the first live frame does not wait for it."""
        self.fusion.prepare(views)

    def fuse_fn(self, rig: "Rig") -> FuseFn:
        from multiview.pipeline import FusionPipeline

        self.prepare(len(rig.names))
        return pipeline_fuse(FusionPipeline(rig, self.fusion, self.bridge))
