"""The per-frame fusion pipeline, shared by offline reconstruction and the live teleop runtime.

One frame: every camera's detections (SAM 3D Body predictions, camera frame) ->
topology bridge (only the vertices the fusion network reads) -> cross-view association
(:mod:`multiview.association`) -> one batch of people x camera slots -> the fusion model
(world-frame orientation, pose, shape; root from the calibrated rays) -> identities over
time (:class:`~multiview.association.Tracker`).

Everything heavy is loaded once in :class:`FusionPipeline`; frames go through either

* :meth:`FusionPipeline.fuse_frame`: one frame of :class:`~multiview.predictions.View` s,
  tracked, for live use (the teleop runtime), or
* :meth:`FusionPipeline.fuse_batch`: many frames of dense arrays at once (one network call
  per ``batch_size`` people), for offline reconstruction, returning columnar :class:`FusedRows`
  (identities then by :meth:`FusionPipeline.track` over the whole timeline).

Camera slots are the rig's cameras in rig order: ``view_weights[c]`` and
``detections[c]`` refer to ``rig.cameras[c]``.

Example:
    >>> pipe = FusionPipeline(rig, body, fusion, TopologyBridge.identity(body.num_vertices))  # doctest: +SKIP
    >>> people = pipe.fuse_frame([views_cam0, views_cam1], timestamp=0.033)  # doctest: +SKIP
    >>> people[0].joints.shape  # doctest: +SKIP
    (24, 3)
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from calib.rig import Rig
from fusion_model.fusion import FusionModel
from fusion_model.rotations import matrix_to_axis_angle
from multiview.association import (
    DEFAULT_MAX_COST,
    DEFAULT_MONO_WEIGHT,
    Rays,
    Tracker,
    associate,
    ray_distance,
    rays_from_anchors,
)
from multiview.bridge import TopologyBridge
from multiview.predictions import View

ANCHOR_JOINTS = (0, 1, 2, 3, 4, 5, 6, 9, 12, 15, 16, 17)
"""Joints (regressed from each detection's surface) whose rays associate detections across
views: pelvis, hips, spine, knees, neck, head, shoulders. The trunk's joints move least under
a monocular pose error; wrists and feet would add noise, not evidence."""

@dataclass(frozen=True)
class FusedPerson:
    """One fused person in one frame, world frame (z up), metres.

    Attributes:
        person_id: identity, stable over time (-1 when the caller did not track).
        timestamp: seconds.
        global_orient: ``[3]`` axis-angle, world-from-body root rotation.
        body_pose: ``[21, 3]`` axis-angle, joints 1..21 relative to their parents.
        betas: ``[S]`` shape coefficients of the fusion model's body model.
        transl: ``[3]`` metres, world; root joint = ``J_pelvis(betas) + transl``.
        joints: ``[24, 3]`` metres, world frame, SMPL's order.
        view_weights: ``[C]`` fusion weight per rig camera (0 where it did not see the person).
        detections: ``[C]`` int, the detection index within each camera's list, -1 if none.
    """

    person_id: int
    timestamp: float
    global_orient: np.ndarray
    body_pose: np.ndarray
    betas: np.ndarray
    transl: np.ndarray
    joints: np.ndarray
    view_weights: np.ndarray
    detections: np.ndarray

    @property
    def num_views(self) -> int:
        return int((self.detections >= 0).sum())

    @property
    def single_view(self) -> bool:
        """Only one camera saw this person (orientation and depth are then monocular)."""
        return self.num_views == 1


@dataclass
class FusedRows:
    """Fused people of many frames, one row per (frame, person), columnar; world frame, metres.

    Attributes:
        frame: ``[R]`` int64 index of the row's frame in the batch given.
        person_id: ``[R]`` int64 identity (-1 until tracked, see :meth:`FusionPipeline.track`).
        global_orient: ``[R, 3]`` axis-angle, world. body_pose: ``[R, 21, 3]`` axis-angle.
        betas: ``[R, S]``. transl: ``[R, 3]`` metres, world. joints: ``[R, 24, 3]`` metres, world.
        view_weights: ``[R, C]``. detections: ``[R, C]`` int64 detection index per camera, -1 none.
    """

    frame: np.ndarray
    person_id: np.ndarray
    global_orient: np.ndarray
    body_pose: np.ndarray
    betas: np.ndarray
    transl: np.ndarray
    joints: np.ndarray
    view_weights: np.ndarray
    detections: np.ndarray

    FIELDS = ("frame", "person_id", "global_orient", "body_pose", "betas", "transl", "joints",
              "view_weights", "detections")

    @property
    def num_rows(self) -> int:
        return int(self.frame.shape[0])

    @classmethod
    def empty(cls, num_cameras: int, num_betas: int) -> FusedRows:
        z = np.zeros
        return cls(z(0, np.int64), z(0, np.int64), z((0, 3), np.float32), z((0, 21, 3), np.float32),
                   z((0, num_betas), np.float32), z((0, 3), np.float32), z((0, 24, 3), np.float32),
                   z((0, num_cameras), np.float32), z((0, num_cameras), np.int64))

    @classmethod
    def concat(cls, parts: Sequence[FusedRows], frame_offsets: Sequence[int] | None = None) -> FusedRows:
        """Rows of several batches; ``frame_offsets[i]`` is added to part ``i``'s frame indices."""
        offs = list(frame_offsets) if frame_offsets is not None else [0] * len(parts)
        kw = {f: np.concatenate([getattr(p, f) for p in parts]) for f in cls.FIELDS}
        kw["frame"] = np.concatenate([p.frame + o for p, o in zip(parts, offs)])
        return cls(**kw)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {f: getattr(self, f) for f in self.FIELDS}

    def person(self, row: int, timestamp: float) -> FusedPerson:
        return FusedPerson(int(self.person_id[row]), float(timestamp), self.global_orient[row], self.body_pose[row],
                           self.betas[row], self.transl[row], self.joints[row], self.view_weights[row],
                           self.detections[row])


@dataclass
class FrameArrays:
    """Detections of F frames as dense per-camera arrays (what a capture track holds).

    Attributes:
        points_cam: per rig camera, ``[F, D_c, N, 3]`` float32 metres, camera frame (OpenCV),
            the source topology of the bridge (``pred_vertices + pred_cam_t``): all its
            vertices, or only :attr:`FusionPipeline.source_ids` (what the network reads).
        valid: per rig camera, ``[F, D_c]`` bool, a detection is present in that slot.
    """

    points_cam: list[np.ndarray]
    valid: list[np.ndarray]


@dataclass
class PipelineCounts:
    """Problems the pipeline met, counted (reported once each by the caller)."""

    counts: Counter = field(default_factory=Counter)

    def add(self, what: str, n: int = 1) -> None:
        if n:
            self.counts[what] += int(n)

    def problems(self) -> list[str]:
        return [f"{what}: {n}" for what, n in sorted(self.counts.items())]


class FusionPipeline:
    """Views of a frame in, fused world-frame bodies out (see module doc).

    Args:
        rig: the calibrated cameras; their order is the view-slot order.
        fusion_model: a trained :class:`~fusion_model.fusion.FusionModel` (it holds its body model).
        bridge: source topology -> the body model's (``TopologyBridge.from_mhr(...)`` for SAM 3D
            Body's MHR meshes, ``TopologyBridge.identity(V)`` for body-topology input).
        max_cost: metres, association threshold (see :mod:`multiview.association`).
        batch_size: people per network call offline.
        tracker: identity tracker for :meth:`fuse_frame` (default :class:`Tracker()`).
    """

    def __init__(self, rig: Rig, fusion_model: FusionModel, bridge: TopologyBridge, *,
                 max_cost: float = DEFAULT_MAX_COST, batch_size: int = 4096, tracker: Tracker | None = None) -> None:
        if bridge.num_target != fusion_model.body.num_vertices:
            raise ValueError(
                f"bridge '{bridge.name}' maps to {bridge.num_target} vertices but the fusion model's body "
                f"({fusion_model.body.kind}) has {fusion_model.body.num_vertices}")
        self.rig, self.fusion = rig, fusion_model.eval()
        self.body = fusion_model.body
        self.bridge = bridge
        indices = fusion_model.indices.cpu().numpy()
        sub = bridge.subset(indices)
        single = sub.index[:, 0]
        one_to_one = sub.index.shape[1] == 1 and np.all(sub.weights == 1) and len(np.unique(single)) == len(single)
        # Body-topology input (a one-to-one bridge): read the network's vertices in its own order,
        # so that bridging is a plain copy; otherwise every source vertex any target needs, sorted.
        self.source_ids = single.copy() if one_to_one else np.unique(sub.index)
        """Source vertices the network reads (through the bridge): a reader may give only these."""
        self._sub_bridge = sub
        where = np.full(bridge.num_source, -1, dtype=np.int64)
        where[self.source_ids] = np.arange(len(self.source_ids))
        self._compact_bridge = TopologyBridge(where[sub.index], sub.weights, len(self.source_ids),
                                              name=f"{bridge.name}[compact]")
        self._compact_identity = self._compact_bridge.is_identity  # body-topology input: a plain copy
        self._anchor_regressor = fusion_model.regressor[list(ANCHOR_JOINTS)].double().cpu().numpy()  # [K, n]
        self.max_cost, self.batch_size = float(max_cost), int(batch_size)
        self.tracker = tracker or Tracker()
        dt = self.body.dtype
        self._R = torch.as_tensor(rig.R_cam_from_world, dtype=dt)
        self._t = torch.as_tensor(rig.t_cam_from_world, dtype=dt)
        self.report = PipelineCounts()

    @property
    def num_cameras(self) -> int:
        return len(self.rig)

    @property
    def num_source_vertices(self) -> int:
        return int(self.bridge.num_source)

    # ------------------------------------------------------------------ live
    def fuse_frame(self, views_per_camera: Sequence[Sequence[View]], timestamp: float) -> list[FusedPerson]:
        """Fuse one frame and track identities (live use).

        Args:
            views_per_camera: per rig camera (rig order), its detections of this frame.
            timestamp: seconds, increasing from call to call.

        Returns:
            one :class:`FusedPerson` per person seen by at least one camera, with stable ids.
        """
        frame = self.views_to_arrays([views_per_camera])
        rows = self.fuse_batch(frame)
        self.track(rows, np.array([timestamp], dtype=np.float64), self.tracker, self.rig)
        return [rows.person(r, timestamp) for r in range(rows.num_rows)]

    def views_to_arrays(self, frames: Sequence[Sequence[Sequence[View]]]) -> FrameArrays:
        """F frames of per-camera :class:`View` lists -> :class:`FrameArrays` (camera-frame points).

        Only the :attr:`source_ids` vertices are copied (what the network reads through the bridge).
        """
        C, N = self.num_cameras, self.num_source_vertices
        for k, f in enumerate(frames):
            if len(f) != C:
                raise ValueError(f"frame {k}: expected detections for {C} cameras {self.rig.names}, got {len(f)}")
        ids = self.source_ids
        pts, valid = [], []
        for c in range(C):
            D = max((len(f[c]) for f in frames), default=0)
            p = np.zeros((len(frames), D, len(ids), 3), np.float32)
            v = np.zeros((len(frames), D), bool)
            for k, f in enumerate(frames):
                for d, view in enumerate(f[c]):
                    if view.num_vertices != N:
                        raise ValueError(f"{view.source or 'view'}: {view.num_vertices} vertices, the bridge "
                                         f"'{self.bridge.name}' expects {N}")
                    p[k, d] = view.vertices[ids] + view.cam_t
                    v[k, d] = True
            pts.append(p)
            valid.append(v)
        return FrameArrays(pts, valid)

    # --------------------------------------------------------------- offline
    def fuse_batch(self, frames: FrameArrays) -> FusedRows:
        """Fuse F frames at once (untracked: ``person_id`` -1; see :meth:`track`).

        Detections holding NaN or inf are dropped and counted in :attr:`report`.
        """
        C = self.num_cameras
        if len(frames.points_cam) != C:
            raise ValueError(f"expected arrays for {C} cameras {self.rig.names}, got {len(frames.points_cam)}")
        F = frames.valid[0].shape[0] if C else 0
        sub, valid = [], []
        for c in range(C):
            s_c, v_c = self.subsample(c, frames.points_cam[c], frames.valid[c])
            sub.append(s_c)
            valid.append(v_c)
        groups = self._associate(sub, valid, F)
        rows = [(f, g) for f in range(F) for g in groups[f]]
        if not rows:
            return FusedRows.empty(C, self.body.num_betas)
        n = self._sub_bridge.num_target
        out = []
        for a in range(0, len(rows), self.batch_size):
            chunk = rows[a:a + self.batch_size]
            B = len(chunk)
            pts = np.zeros((B, C, n, 3), np.float32)
            det = np.full((B, C), -1, np.int64)
            for b, (f, g) in enumerate(chunk):
                for c, d in g:
                    pts[b, c] = sub[c][f, d]
                    det[b, c] = d
            mask = torch.as_tensor(det >= 0)
            # inference_mode, not no_grad: no version counters, about 10 % less per-op overhead at
            # live batch sizes (the outputs leave as numpy).
            with torch.inference_mode():
                fused = self.fusion.fuse(torch.as_tensor(pts), self._R, self._t, mask)
                # One conversion call for all 22 rotations: at live batch sizes the call overhead dominates.
                aa = matrix_to_axis_angle(torch.cat([fused.global_orient[:, None], fused.body_pose], dim=1)).float().numpy()
            go, bp = aa[:, 0], aa[:, 1:]
            o = fused.numpy()
            out.append(FusedRows(np.array([f for f, _ in chunk], np.int64), np.full(B, -1, np.int64), go, bp,
                                 o["betas"], o["transl"], o["joints"], o["view_weights"], det))
        return FusedRows.concat(out)

    def subsample(self, camera: int, points_cam: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bridge one camera's detections to the network's vertex subsample.

        Args:
            camera: rig index.
            points_cam: ``[F, D, Ns, 3]`` metres, camera frame, source topology: all
                ``num_source_vertices`` or only :attr:`source_ids` (cheaper to read).
            valid: ``[F, D]`` bool.

        Returns:
            ``[F, D, n, 3]`` float32 (zeros where invalid) and the updated ``valid``: detections
            holding NaN or inf are dropped and counted in :attr:`report`.
        """
        p, v = points_cam, np.array(valid, dtype=bool)
        sizes = (self.num_source_vertices, len(self.source_ids))
        if p.shape[:2] != v.shape or p.ndim != 4 or p.shape[2] not in sizes:
            raise ValueError(f"camera '{self.rig[camera].name}': points {list(p.shape)} and valid {list(v.shape)} "
                             f"do not match [F, D, {self.num_source_vertices} (or {sizes[1]}), 3] / [F, D]")
        bridge = self._sub_bridge if p.shape[2] == sizes[0] else self._compact_bridge
        s = np.zeros(v.shape + (self._sub_bridge.num_target, 3), np.float32)
        if v.any() and bridge is self._compact_bridge and self._compact_identity:
            s[v] = p[v]
        elif v.any():
            x = torch.from_numpy(np.ascontiguousarray(p[v], dtype=np.float32))
            s[v] = bridge(x).numpy()
        bad = v & ~np.isfinite(s.reshape(*v.shape, s.shape[-2] * 3)).all(axis=-1)  # explicit size: D may be 0
        self.report.add(f"camera '{self.rig[camera].name}': detections with NaN/inf points (dropped)", int(bad.sum()))
        v &= ~bad
        s[~v] = 0.0
        return s, v

    def anchor_rays(self, camera: int, sub: np.ndarray, valid: np.ndarray) -> list[Rays]:
        """Per frame, the anchor :class:`Rays` of one camera's valid detections (``sub`` from :meth:`subsample`)."""
        F, D, n, _ = sub.shape
        A = self._anchor_regressor.shape[0]
        a = (self._anchor_regressor.astype(np.float32) @ sub.reshape(F * D, n, 3)).reshape(F, D, A, 3)  # camera frame
        return [rays_from_anchors(self.rig, camera, a[f][valid[f]]) for f in range(sub.shape[0])]

    def _anchors_world(self, camera: int, sub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``[F, n, 3]`` one detection per frame -> anchor ray directions ``[F, K, 3]`` and centroids ``[F, 3]``, world."""
        cam = self.rig[camera]
        a = self._anchor_regressor.astype(np.float32) @ sub  # [F, K, 3] camera frame
        d = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-9)
        return d @ cam.R, cam.to_world(a.mean(axis=1))

    def _associate(self, sub: list[np.ndarray], valid: list[np.ndarray], F: int) -> list[list[list[tuple[int, int]]]]:
        """Per frame, the people as lists of ``(camera, detection)``.

        Frames where every camera has at most one detection (one person in view: the common
        case) take a vectorised path with the same rule as :func:`associate`: each camera's
        detection joins the person with the lowest mean cost to its members, if within
        ``max_cost``.
        """
        C = self.num_cameras
        # A camera with no detection slots at all (D = 0) takes one empty slot, so the vectorised
        # path below can index "its one detection" like any other camera's.
        sub = [x if x.shape[1] else np.zeros((F, 1) + x.shape[2:], x.dtype) for x in sub]
        valid = [v if v.shape[1] else np.zeros((F, 1), bool) for v in valid]
        counts = np.stack([v.sum(axis=1) for v in valid], axis=1) if C else np.zeros((F, 0), int)
        out: list[list[list[tuple[int, int]]]] = [[] for _ in range(F)]
        simple = np.flatnonzero((counts <= 1).all(axis=1)) if C else np.arange(F)
        if simple.size:
            first = [np.argmax(valid[c][simple], axis=1) for c in range(C)]  # the slot of the one detection
            seen = np.stack([counts[simple, c] == 1 for c in range(C)], axis=1)  # [F', C]
            if C > 1:
                dirs, cents = zip(*(self._anchors_world(c, sub[c][simple, first[c]]) for c in range(C)))
                d = np.stack(dirs, 1)  # [F', C, K, 3]
                m = np.stack(cents, 1)  # [F', C, 3]
                o = self.rig.centers  # [C, 3]
                ray = ray_distance(o[None, :, None, None], d[:, :, None], o[None, None, :, None], d[:, None, :]).mean(-1)
                cost = ray + DEFAULT_MONO_WEIGHT * np.linalg.norm(m[:, :, None] - m[:, None, :], axis=-1)
            for k, f in enumerate(simple):
                people: list[list[tuple[int, int]]] = []
                for c in np.flatnonzero(seen[k]):
                    best, best_cost = -1, self.max_cost
                    for p, members in enumerate(people):
                        mc = float(np.mean([cost[k, c, mcam] for mcam, _ in members]))
                        if mc <= best_cost:
                            best, best_cost = p, mc
                    if best >= 0:
                        people[best].append((int(c), int(first[c][k])))
                    else:
                        people.append([(int(c), int(first[c][k]))])
                out[f] = people
        many = np.setdiff1d(np.arange(F), simple)
        if many.size:
            rays = [self.anchor_rays(c, sub[c][many], valid[c][many]) for c in range(C)]
            for k, f in enumerate(many):
                local = associate([rays[c][k] for c in range(C)], self.max_cost)
                slots = [np.flatnonzero(valid[c][f]) for c in range(C)]
                # Indices among the frame's valid detections -> slot indices.
                out[f] = [[(c, int(slots[c][d])) for c, d in g] for g in local]
        return out

    @staticmethod
    def track(rows: FusedRows, timestamps: np.ndarray, tracker: Tracker, rig: Rig) -> None:
        """Assign stable ids to ``rows`` in place, frame by frame in time order, with ``tracker``.

        ``timestamps[k]`` is the time of batch frame ``k``; the pelvis joint is tracked. A person
        seen by one camera is compared mostly across that camera's ray (its root's depth is
        monocular): ``rig`` gives the camera centres.
        """
        origins = FusionPipeline.ray_origins(rows, rig)
        order = np.argsort(rows.frame, kind="stable")
        frames = rows.frame[order]
        starts = np.flatnonzero(np.r_[True, frames[1:] != frames[:-1]]) if len(frames) else np.zeros(0, np.int64)
        for a, b in zip(starts, np.r_[starts[1:], len(frames)]):
            idx = order[a:b]
            rows.person_id[idx] = tracker.update(rows.joints[idx, 0], float(timestamps[frames[a]]), origins[idx])

    @staticmethod
    def ray_origins(rows: FusedRows, rig: Rig) -> np.ndarray:
        """``[N, 3]`` per row: the centre of the one camera that saw it (world, metres), NaN when
        several did (a single-view root lies on that camera's ray at a monocular depth)."""
        seen = rows.detections >= 0
        origins = np.full((len(seen), 3), np.nan)
        single = seen.sum(axis=1) == 1
        origins[single] = rig.centers[np.argmax(seen[single], axis=1)]
        return origins
