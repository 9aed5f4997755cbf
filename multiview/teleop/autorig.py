"""``--rig auto``: calibrate the rig from the person during the first seconds of a live run.

:class:`LiveCalibration` is the runtime's :data:`~multiview.teleop.fuse.FuseFn` while no rig is
known. It keeps every frame set's per-camera predictions from the first one with a person on,
and once ``AutoRig.seconds`` of capture time are collected it calibrates the cameras from them on a
background thread (``calib.person.calibrate_from_people``, the same as ``mvfuse calibrate person``
on a recorded capture), writes the rig, and from the next frame set on fuses with it.

Until then it publishes camera 0's bodies alone, flagged ``single_view`` (the stream's own flag for
a body from one camera, docs/stream_schema.md), in a provisional world: camera 0 taken as level
(its image's up is world z), the floor at the first body's lowest surface point, the origin under
that body and x toward camera 0 -- the calibrated world's own construction, so the switch moves the
world by the person calibration's tilt and the first body's offset from the mean position only.
A failed calibration (too little motion, cameras that never see the person together) is counted
as the ``rig_auto_failed`` fault with its reason and collection starts over. Once the rig is in
use, the same thread calibrates the window's two halves apart (``calib.person_check``, the check
of ``mvfuse calibrate person --check``): halves more than :data:`CHECK_WARN_DEG` apart are the
``rig_auto_uncertain`` fault (an estimator whose errors persist leaves 10 s of walking several
degrees off, docs/calibration.md: collect longer, ``--rig auto:30``, or use a board).

Memory: the views of the collection window are kept (MHR meshes: about 0.2 MB per person and
camera frame, 130 MB for 10 s of two cameras at 30 fps), and released after the calibration.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from multiview.predictions import View
from multiview.teleop.config import AutoRig
from multiview.teleop.fuse import FuseFn, FusionEngine
from multiview.teleop.schema import PersonState

if TYPE_CHECKING:
    from calib import Rig
    from calib.person import PersonCalibration
    from calib.person_check import SplitHalfCheck
    from multiview.capture import Capture
    from multiview.person_inputs import ImageSize
    from multiview.teleop.matching import FrameSet
    from multiview.teleop.stats import RuntimeStats

log = logging.getLogger("mvfuse.teleop")

CHECK_WARN_DEG = 3.0
"""Halves of the window whose rigs differ by more (worst relative rotation, degrees) are reported:
with independent errors 10 s of walking gave halves 1.1-2.3 deg apart, with errors persisting
0.5 s 4.0-11.1 deg (``benchmarks/person_calib.py``, docs/calibration.md)."""


@dataclass(frozen=True)
class CalibratedRig:
    """What a live calibration produced.

    Attributes:
        rig: the cameras' ``cam_from_world`` in the person's world (z up, floor at z = 0), metres.
        result: the full :class:`calib.person.PersonCalibration` (per-camera RMS, scale source, ...).
        path: where the rig was written, or ``None``.
        frame_sets: frame sets the calibration read. notes: where the intrinsics came from.
        seconds: wall time of the calibration, seconds.
    """

    rig: Rig
    result: PersonCalibration
    path: Path | None
    frame_sets: int
    notes: tuple[str, ...]
    seconds: float


def provisional_cam_from_world(view: View) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` (``x_cam = R x_world + t``) of a level camera that sees ``view``.

    World: z up along the camera image's up (``-y`` of OpenCV axes), z = 0 at the body's lowest
    surface point, origin under the body's centroid, x from there toward the camera, horizontal.
    """
    v = np.asarray(view.vertices_cam, np.float64)
    up = np.array([0.0, -1.0, 0.0])
    centroid = v.mean(axis=0)
    floor = float((v @ up).min())
    origin = centroid - (centroid @ up - floor) * up
    x = -origin - (-origin @ up) * up  # toward the camera centre (the camera frame's origin)
    n = np.linalg.norm(x)
    x = np.array([0.0, 0.0, -1.0]) if n < 1e-9 else x / n
    R_world_from_cam = np.stack([x, np.cross(up, x), up])
    return R_world_from_cam.T, origin


class LiveCalibration:
    """A :data:`FuseFn` that calibrates the rig from the person, then fuses (see module doc).

    Args:
        engine: the loaded fusion; ``engine.fuse_fn(rig)`` is called for the provisional one-camera
            rig and for the calibrated rig.
        camera_names: the sources' cameras, in view order (camera 0 gives the provisional bodies).
        topology: the predictions' topology (``"mhr"`` or ``"body"``).
        auto: window length, ``height_m``, intrinsics file and output path.
        intrinsics: cameras whose intrinsics to use (``auto.intrinsics`` loaded), or ``None``: the
            predictions' focal length and the image centre.
        image_sizes: per camera ``(width, height)`` known up front (a replay capture's rig); frames
            carrying images override it (:meth:`observe`).
        stats: where the ``rig_auto_failed`` fault and counters go.
        on_switch: called from the work thread with the :class:`CalibratedRig`, right before the
            first frame set fused with it.
    """

    def __init__(self, engine: FusionEngine, camera_names: Sequence[str], topology: str, auto: AutoRig, *,
                 intrinsics: Rig | None = None, image_sizes: Mapping[str, ImageSize] | None = None,
                 stats: RuntimeStats | None = None,
                 on_switch: Callable[[CalibratedRig], None] | None = None) -> None:
        if len(camera_names) < 2:
            raise ValueError(f"--rig auto needs 2+ cameras, got {list(camera_names)}")
        if intrinsics is not None:
            missing = [n for n in camera_names if n not in intrinsics.names]
            if missing:
                raise ValueError(f"the intrinsics rig has no camera {missing} (it has {intrinsics.names})")
        prepare = getattr(engine, "prepare", None)
        if prepare is not None:
            # Both rigs' single-frame graphs before the live loop: the provisional one and the
            # calibrated one (AOTInductor's torch.export, on the calibration thread, would set a
            # process-wide flag under the live fusion, and first compiles take minutes).
            prepare(1)
            prepare(len(camera_names))
        self.engine = engine
        self.cameras = tuple(camera_names)
        self.topology = topology
        self.auto = auto
        self.intrinsics = intrinsics
        self.image_sizes: dict[str, ImageSize] = dict(image_sizes or {})
        self.stats = stats
        self.on_switch = on_switch
        self._collected: list[tuple[float, list[list[View]]]] = []
        self._provisional: FuseFn | None = None
        self._fused: FuseFn | None = None
        self._ready: tuple[CalibratedRig, FuseFn] | None = None
        self._thread: threading.Thread | None = None
        self.calibrated: CalibratedRig | None = None
        self.check: SplitHalfCheck | None = None
        """The window's split-half check, once done (after the rig is ready)."""
        self.last_fused = False
        """Whether the latest call fused with the calibrated rig (else: provisional single-view bodies)."""

    # -- the runtime's hooks -------------------------------------------------------------------
    def observe(self, frame_set: FrameSet) -> None:
        """Image sizes from the frames' images (the principal point is taken at the image centre)."""
        for f in frame_set.frames:
            if f is not None and f.image is not None and f.camera not in self.image_sizes:
                self.image_sizes[f.camera] = (int(f.image.shape[1]), int(f.image.shape[0]))

    def __call__(self, views: Sequence[Sequence[View]], timestamp: float) -> list[PersonState]:
        if self._fused is None and self._ready is not None:
            self.calibrated, self._fused = self._ready
            if self.on_switch is not None:
                self.on_switch(self.calibrated)
        self.last_fused = self._fused is not None
        if self._fused is not None:
            return list(self._fused(views, timestamp))
        self._collect(views, timestamp)
        return self._single_view(views, timestamp)

    @property
    def done(self) -> CalibratedRig | None:
        """The finished calibration, fused with or not yet (:attr:`calibrated` once fused with)."""
        return self.calibrated or (None if self._ready is None else self._ready[0])

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until a started calibration finishes (for tests and scripts); True if one is ready."""
        th = self._thread
        if th is not None:
            th.join(timeout_s)
        return self._ready is not None

    # -- collection and calibration ------------------------------------------------------------------
    def _collect(self, views: Sequence[Sequence[View]], timestamp: float) -> None:
        if self._thread is not None:
            return  # a calibration is running on the window already collected
        if not self._collected and not any(views):
            return
        self._collected.append((float(timestamp), [list(v) for v in views]))
        if timestamp - self._collected[0][0] >= self.auto.seconds:
            window, self._collected = self._collected, []
            self._thread = threading.Thread(target=self._calibrate, args=(window,), name="mvfuse-rig-auto", daemon=True)
            self._thread.start()

    def _calibrate(self, window: list[tuple[float, list[list[View]]]]) -> None:
        try:
            cal, inputs = self._calibrate_window(window)
            ready = (cal, self.engine.fuse_fn(cal.rig))
        except Exception as exc:  # noqa: BLE001 - any failure: report it and collect a new window
            if self.stats is not None:
                self.stats.faults.report("rig_auto_failed", f"{type(exc).__name__}: {exc}")
            self._thread = None
            return
        self._ready = ready
        self._check(*inputs)

    def _check(self, cams, dets) -> None:  # noqa: ANN001 - calib cameras and PersonDetections
        """The split-half check of a calibrated window (module doc), after the rig is in use."""
        from calib.person_check import split_half_check

        try:
            self.check = split_half_check(cams, dets, **self._settings)[0]
        except Exception as exc:  # noqa: BLE001 - the rig stands; only the check could not be made
            log.warning("rig auto: split-half check not possible: %s", exc)
            return
        if self.check.rotation_deg > CHECK_WARN_DEG and self.stats is not None:
            self.stats.faults.report(
                "rig_auto_uncertain", f"the window's halves give rigs {self.check.rotation_deg:.1f} deg and "
                f"{100 * self.check.centre_m:.0f} cm apart: the rig may be off by degrees; collect longer "
                f"(--rig auto:30) or calibrate with a board")

    @property
    def _settings(self) -> dict[str, object]:
        """``calibrate_from_people``'s settings, the same for the rig and its check."""
        return {"height_m": self.auto.height_m, "require_all": True}

    def _calibrate_window(self, window: Sequence[tuple[float, Sequence[Sequence[View]]]]
                          ) -> tuple[CalibratedRig, tuple[list, dict]]:
        """Calibrate from a window of frame sets (``(timestamp, views per camera)``) and write the
        rig; returns it and the calibration's inputs (cameras, detections) for the check.

        Raises:
            calib.person.PersonCalibrationError: the person cannot calibrate the cameras (the reason
                says why); ValueError: the inputs lack what the calibration needs (image size, ...).
        """
        from calib.io import save_rig
        from calib.person import calibrate_from_people
        from calib.rig import Rig
        from multiview.person_inputs import person_inputs

        t0 = time.perf_counter()
        cap = window_capture(self.cameras, self.topology, window)
        cams, dets, notes, _ = person_inputs(cap, intrinsics=self.intrinsics, image_sizes=self.image_sizes)
        res = calibrate_from_people(cams, dets, **self._settings)
        for w in res.warnings:
            log.warning("rig auto: %s", w)
        span = window[-1][0] - window[0][0]
        meta = {**res.rig.metadata, "capture": f"mvfuse teleop --rig auto ({len(window)} frame sets, {span:.1f} s)"}
        rig = Rig(res.rig.cameras, res.rig.world_origin, meta)
        path = None
        if self.auto.output is not None:
            path = Path(self.auto.output)
            path.parent.mkdir(parents=True, exist_ok=True)
            save_rig(rig, path)
        return CalibratedRig(rig, res, path, len(window), tuple(notes), time.perf_counter() - t0), (cams, dets)

    def _single_view(self, views: Sequence[Sequence[View]], timestamp: float) -> list[PersonState]:
        v0 = list(views[0]) if views else []
        if not v0:
            return []
        if self._provisional is None:
            from calib import Camera, Rig

            R, t = provisional_cam_from_world(v0[0])
            w, h = self.image_sizes.get(self.cameras[0], (640, 480))
            f = v0[0].focal_length or float(max(w, h))
            # Only the pose enters the fusion (rays and the view's rotation into the world), not K.
            K = self.intrinsics[self.cameras[0]].K if self.intrinsics is not None else np.array(
                [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
            self._provisional = self.engine.fuse_fn(Rig((Camera(self.cameras[0], w, h, K, np.zeros(0), R, t),),
                                                         "unknown"))
        pad = np.zeros(len(self.cameras) - 1)
        return [replace(p, view_weights=np.concatenate([p.view_weights, pad]), single_view=True)
                for p in self._provisional([v0], timestamp)]


def window_capture(cameras: Sequence[str], topology: str,
                   window: Sequence[tuple[float, Sequence[Sequence[View]]]]) -> Capture:
    """An in-memory :class:`~multiview.capture.Capture` of frame sets (one timeline, shared timestamps)."""
    from multiview.capture import CameraTrack, Capture
    from multiview.capture.layout import CameraEntry, CaptureMeta

    ts = np.array([t for t, _ in window], np.float64)
    ids = np.arange(len(window))
    tracks, bad = {}, []
    for c, name in enumerate(cameras):
        track, b = CameraTrack.from_views(name, ids, ts, [list(v[c]) for _, v in window])
        if not track.valid.any():
            raise ValueError(f"camera '{name}' saw nobody in the {ts[-1] - ts[0]:.1f} s collected")
        tracks[name] = track
        bad += b
    meta = CaptureMeta(tuple(CameraEntry(n) for n in cameras), topology=topology)
    return Capture(None, meta, tracks, tuple(bad))
