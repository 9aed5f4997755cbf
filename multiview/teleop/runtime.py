"""The live runtime: capture -> match -> estimate -> fuse -> filter -> fixed-rate publish.

Threads (each stage that can block gets its own, so one slow stage never stalls another):

* one per camera: reads frames (re-opening a disconnected camera with back-off) into a
  bounded inbox (oldest dropped when full);
* sync: matches frames by timestamp into frame sets (:mod:`multiview.teleop.matching`)
  and hands each to a one-slot queue: the newest set wins, an unprocessed older one is
  dropped and counted, so a slow estimator lags by at most one set;
* work: one estimator call per frame set (all cameras batched), fusion, live filter,
  then into the publisher's :class:`~multiview.teleop.publisher.PoseBuffer`;
* publish: the :class:`~multiview.teleop.publisher.StreamPublisher` at its fixed rate.

Faults are contained where they happen and counted in :class:`RuntimeStats` (each kind
logged once): a camera that stalls or disconnects leaves single-view sets; an estimator
that raises skips that set; NaN predictions drop their view; NaN bodies are dropped.
The publisher then marks held poses stale and, after ``hold_s``, reports no person.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from multiview.predictions import View
from multiview.teleop.estimator import Estimator
from multiview.teleop.filters import BodyFilterParams, LiveFilter
from multiview.teleop.fuse import FuseFn, person_is_finite
from multiview.teleop.matching import FrameMatcher, FrameSet
from multiview.teleop.publisher import FusedSample, PoseBuffer, StreamPublisher
from multiview.teleop.sources import EndOfStream, Frame, FrameSource, SourceDisconnected
from multiview.teleop.stats import RuntimeStats

log = logging.getLogger("mvfuse.teleop")


@dataclass(frozen=True)
class RuntimeConfig:
    """Knobs of :class:`TeleopRuntime` (seconds unless named otherwise).

    Attributes:
        tolerance_s: frames of one set differ by at most this much (default 12 ms, a bit
            under half a 30 fps period).
        max_wait_s: longest wait for a live camera's partner frame before a set goes out
            without it.
        stall_s: a camera silent this long is not waited for.
        jump_s: a timestamp step this much longer than the host step is a jump (repaired).
        stale_after_s, hold_s: see :class:`~multiview.teleop.publisher.PoseBuffer`.
        filter: live One Euro filter parameters; ``None`` disables filtering.
        read_timeout_s: how long a camera thread blocks in one read.
        reconnect_s: back-off between re-open attempts of a disconnected camera (min, max).
        inbox_size: frames buffered between the cameras and the sync stage.
    """

    tolerance_s: float = 0.012
    max_wait_s: float = 0.05
    stall_s: float = 0.25
    jump_s: float = 0.1
    stale_after_s: float = 0.15
    hold_s: float = 0.5
    filter: BodyFilterParams | None = field(default_factory=BodyFilterParams)
    read_timeout_s: float = 0.1
    reconnect_s: tuple[float, float] = (0.1, 1.0)
    inbox_size: int = 64


@dataclass(frozen=True)
class _End:
    """Inbox marker: ``camera`` reached the end of its stream."""

    camera: str


class LatestSlot:
    """A one-item queue where ``put`` replaces what is there (returns True if it dropped one)."""

    def __init__(self) -> None:
        self._item: object | None = None
        self._cv = threading.Condition()

    def put(self, item: object) -> bool:
        with self._cv:
            dropped = self._item is not None
            self._item = item
            self._cv.notify()
            return dropped

    def empty(self) -> bool:
        with self._cv:
            return self._item is None

    def get(self, timeout_s: float) -> object | None:
        with self._cv:
            if self._item is None:
                self._cv.wait(timeout_s)
            item, self._item = self._item, None
            return item


class TeleopRuntime:
    """Runs the live pipeline on ``sources`` and publishes through ``publisher``.

    Args:
        sources: one per camera, in rig order; their ``name`` s are the view order.
        estimator: per-camera predictions for a frame set.
        fuse: predictions of one frame set -> world-frame people (:data:`FuseFn`).
        publisher: the fixed-rate publisher; its buffer receives the fused frames.
        config: timings and filter parameters.
        stats: where every stage records (shared with the publisher).
        on_sample: called with every fused, filtered frame set (e.g. a
            :class:`~multiview.teleop.recorder.SessionRecorder`), from the work thread.
        cam_from_world: per camera name its rotation ``R`` (``x_cam = R x_world + t``); with it,
            frames that carry IMU gravity (RealSense) are checked against the world's -z once per
            camera, and a tilt over ``level_tolerance_deg`` is reported (the rig is not level).
        on_frame_set: called with every frame set before its estimate, from the work thread
            (e.g. :meth:`~multiview.teleop.autorig.LiveCalibration.observe`).
    """

    def __init__(self, sources: Sequence[FrameSource], estimator: Estimator, fuse: FuseFn,
                 publisher: StreamPublisher, config: RuntimeConfig = RuntimeConfig(),
                 stats: RuntimeStats | None = None,
                 on_sample: Callable[[FusedSample], None] | None = None,
                 cam_from_world: dict[str, np.ndarray] | None = None, level_tolerance_deg: float = 5.0,
                 on_frame_set: Callable[[FrameSet], None] | None = None) -> None:
        if not sources:
            raise ValueError("the runtime needs at least one camera source")
        self.sources = list(sources)
        self.cameras = tuple(s.name for s in self.sources)
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"camera names must be unique, got {list(self.cameras)}")
        self.estimator = estimator
        self.fuse = fuse
        self.on_sample = on_sample
        self.on_frame_set = on_frame_set
        self.cam_from_world = dict(cam_from_world or {})
        self.level_tolerance_deg = level_tolerance_deg
        self.gravity_tilt_deg: dict[str, float] = {}
        self.publisher = publisher
        self.config = config
        self.stats = stats or publisher.stats
        publisher.stats = self.stats
        self.buffer: PoseBuffer = publisher.buffer
        self.matcher = FrameMatcher(self.cameras, config.tolerance_s, config.max_wait_s, config.stall_s,
                                    config.jump_s, self.stats)
        self.filter = LiveFilter(config.filter, reset_after_s=config.hold_s)
        self._inbox: queue.Queue[Frame | _End] = queue.Queue(maxsize=config.inbox_size)
        self._slot = LatestSlot()
        self._stop = threading.Event()
        self._ended: set[str] = set()
        self._threads: list[threading.Thread] = []
        self._busy = threading.Event()

    # -- camera threads -------------------------------------------------------------
    def _source_loop(self, src: FrameSource) -> None:
        lo, hi = self.config.reconnect_s
        backoff = lo
        opened = False
        while not self._stop.is_set():
            if not opened:
                try:
                    src.open()
                    opened, backoff = True, lo
                    self.stats.incr(f"camera_opened:{src.name}")
                except Exception as exc:  # noqa: BLE001 - SourceDisconnected, or a driver's own error
                    self.stats.faults.report(f"camera_unavailable:{src.name}", f"{type(exc).__name__}: {exc}")
                    self._stop.wait(backoff)
                    backoff = min(hi, backoff * 2)
                    continue
            try:
                frame = src.read(self.config.read_timeout_s)
            except SourceDisconnected as exc:
                self.stats.faults.report(f"camera_disconnected:{src.name}", str(exc))
                opened = False
                try:
                    src.close()
                except Exception:  # noqa: BLE001 - closing a dead device must not kill the thread
                    pass
                continue
            except EndOfStream:
                # In band, after this camera's last frame, so the matcher still pairs that frame.
                try:
                    self._inbox.put(_End(src.name), timeout=1.0)
                except queue.Full:  # the sync stage is gone (stopping)
                    pass
                return
            except Exception as exc:  # noqa: BLE001 - a driver error is handled like a disconnect
                self.stats.faults.report(f"camera_error:{src.name}", f"{type(exc).__name__}: {exc}")
                opened = False
                try:
                    src.close()
                except Exception:  # noqa: BLE001
                    pass
                self._stop.wait(backoff)
                continue
            if frame is None:
                continue
            try:
                self._inbox.put_nowait(frame)
            except queue.Full:
                try:
                    self._inbox.get_nowait()
                except queue.Empty:
                    pass
                self.stats.incr("dropped_frames")
                self._inbox.put_nowait(frame)

    def check_gravity(self, frame: Frame) -> float | None:
        """Angle (deg) between a frame's IMU gravity, in the world, and the world's -z; checked
        once per camera (see ``cam_from_world``). ``None`` when it cannot be checked."""
        R = self.cam_from_world.get(frame.camera)
        if frame.gravity is None or R is None or frame.camera in self.gravity_tilt_deg:
            return None
        g_world = R.T @ np.asarray(frame.gravity, float)
        angle = float(np.degrees(np.arccos(np.clip(-g_world[2] / np.linalg.norm(g_world), -1.0, 1.0))))
        self.gravity_tilt_deg[frame.camera] = angle
        if angle > self.level_tolerance_deg:
            self.stats.faults.report(f"gravity_tilt:{frame.camera}", f"IMU gravity is {angle:.1f} deg off the rig "
                                     "world's -z: the world frame is not level (calib.world_from_gravity fixes it)")
        return angle

    def world_changed(self, cam_from_world: dict[str, np.ndarray]) -> None:
        """The rig's world frame changed (a live calibration): re-check IMU gravity against it and
        restart the live filter, which would otherwise glide from the old world's poses to the new.
        Call from the work thread (e.g. from the fuse step), between two frame sets."""
        self.cam_from_world = dict(cam_from_world)
        self.gravity_tilt_deg = {}
        self.filter = LiveFilter(self.config.filter, reset_after_s=self.config.hold_s)

    # -- sync thread --------------------------------------------------------------
    def _emit(self, sets: list[FrameSet]) -> None:
        now = time.monotonic()
        for fs in sets:
            self.stats.record("sync_wait", (now - fs.arrival) * 1e3)
            if self._slot.put((fs, now)):
                self.stats.incr("dropped_sets")

    def _sync_loop(self) -> None:
        poll = min(0.005, self.config.max_wait_s / 4 or 0.005)
        while not self._stop.is_set():
            try:
                frame = self._inbox.get(timeout=poll)
            except queue.Empty:
                frame = None
            try:
                if isinstance(frame, _End):
                    self.matcher.mark_ended(frame.camera)
                    self._ended.add(frame.camera)
                elif frame is not None:
                    if frame.gravity is not None:
                        self.check_gravity(frame)
                    self._emit(self.matcher.add(frame))
                self._emit(self.matcher.poll(time.monotonic()))
            except Exception as exc:  # noqa: BLE001 - the stream must outlive any one bad frame
                self.stats.faults.report("sync_error", f"{type(exc).__name__}: {exc}")

    # -- work thread ----------------------------------------------------------------
    def _valid_views(self, predictions: Sequence[Sequence[View] | None] | None) -> list[list[View]] | None:
        n = len(self.cameras)
        if predictions is None or len(predictions) != n:
            got = "None" if predictions is None else f"{len(predictions)} entries"
            self.stats.faults.report("estimator_bad_output", f"expected {n} per-camera entries, got {got}")
            return None
        out: list[list[View]] = []
        for cam, views in zip(self.cameras, predictions):
            keep = []
            for v in views or ():
                if np.all(np.isfinite(v.vertices)) and np.all(np.isfinite(v.cam_t)):
                    keep.append(v)
                else:
                    self.stats.faults.report(f"nan_prediction:{cam}", f"a view from {v.source or cam} holds NaN/inf, dropped")
            out.append(keep)
        return out

    def process(self, fs: FrameSet) -> FusedSample | None:
        """Estimate, fuse and filter one frame set into the buffer (the work thread's step)."""
        if self.on_frame_set is not None:
            self.on_frame_set(fs)
        t0 = time.perf_counter()
        try:
            predictions = self.estimator.estimate(fs.frames)
        except Exception as exc:  # noqa: BLE001 - any estimator failure skips this frame set only
            self.stats.faults.report("estimator_error", f"{type(exc).__name__}: {exc}")
            return None
        t1 = time.perf_counter()
        views = self._valid_views(predictions)
        if views is None:
            return None
        try:
            people = list(self.fuse(views, fs.timestamp))
        except Exception as exc:  # noqa: BLE001 - a fusion failure skips this frame set only
            self.stats.faults.report("fuse_error", f"{type(exc).__name__}: {exc}")
            return None
        t2 = time.perf_counter()
        finite = [p for p in people if person_is_finite(p)]
        if len(finite) < len(people):
            self.stats.faults.report("nan_fused", "a fused body held NaN/inf, dropped")
        filtered = self.filter(tuple(finite), fs.timestamp)
        t3 = time.perf_counter()
        sample = FusedSample(t_host=fs.t_host, timestamp=fs.timestamp, source_time=fs.source_time, people=filtered)
        if not self.buffer.push(sample):
            self.stats.incr("out_of_order_sets")
            return None
        self.stats.incr("fused_frames")
        if self.on_sample is not None:
            self.on_sample(sample)
        self.stats.record("estimate", (t1 - t0) * 1e3)
        self.stats.record("fuse", (t2 - t1) * 1e3)
        self.stats.record("filter", (t3 - t2) * 1e3)
        return sample

    def _work_loop(self) -> None:
        while not self._stop.is_set():
            got = self._slot.get(0.05)
            if got is None:
                continue
            fs, emitted = got
            self._busy.set()
            start = time.monotonic()
            self.stats.record("queue_wait", (start - emitted) * 1e3)
            try:
                sample = self.process(fs)
            except Exception as exc:  # noqa: BLE001 - e.g. a filter or buffer error: skip the set, keep running
                self.stats.faults.report("work_error", f"{type(exc).__name__}: {exc}")
                sample = None
            if sample is not None:
                sync_ms = (emitted - fs.arrival) * 1e3
                fuse_filter_ms = (time.monotonic() - start) * 1e3 - self._last("estimate")
                self.stats.record("added", sync_ms + fuse_filter_ms + self._last("publish"))
            self._busy.clear()

    def _last(self, stage: str) -> float:
        h = self.stats.histograms.get(stage)
        return 0.0 if h is None or h.n == 0 else h.last

    # -- control ------------------------------------------------------------------------
    def start(self) -> None:
        if self._threads:
            raise RuntimeError("runtime already started")
        start_at = time.monotonic() + 0.05
        for src in self.sources:
            # Replay sources of one recording start in step.
            if getattr(src, "start_at", "absent") is None:
                src.start_at = start_at  # type: ignore[attr-defined]
        self._threads = [threading.Thread(target=self._source_loop, args=(s,), name=f"mvfuse-cam-{s.name}", daemon=True)
                         for s in self.sources]
        self._threads += [threading.Thread(target=self._sync_loop, name="mvfuse-sync", daemon=True),
                          threading.Thread(target=self._work_loop, name="mvfuse-work", daemon=True)]
        for t in self._threads:
            t.start()
        self.publisher.start()

    @property
    def finished(self) -> bool:
        """Every source reached its end and the last frame set was processed."""
        return (len(self._ended) == len(self.sources) and self._inbox.empty() and self._slot.empty()
                and not self._busy.is_set())

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.publisher.close()
        for s in self.sources:
            try:
                s.close()
            except Exception:  # noqa: BLE001
                pass

    def run(self, duration_s: float | None = None, on_second: Callable[[RuntimeStats], None] | None = None) -> dict:
        """Start, run for ``duration_s`` (None: until every source ends or Ctrl-C), stop; returns the summary.

        ``on_second`` is called about once a second (``--stats`` prints a line there). Ctrl-C
        ends the run like the end of its duration (the summary then has ``"interrupted": True``),
        so statistics and recordings of a live session are still written.
        """
        interrupted = False
        self.start()
        t_end = None if duration_s is None else time.monotonic() + duration_s
        next_report = time.monotonic() + 1.0
        try:
            while t_end is None or time.monotonic() < t_end:
                if self.finished:
                    # Let the publisher hold the last pose out before stopping.
                    time.sleep(self.config.hold_s)
                    break
                time.sleep(0.02)
                if on_second is not None and time.monotonic() >= next_report:
                    on_second(self.stats)
                    next_report += 1.0
        except KeyboardInterrupt:
            interrupted = True
        finally:
            self.stop()
        faults = self.stats.faults.summary_lines()
        if faults:
            log.warning("faults during the run: %s", "; ".join(faults))
        return {**self.stats.summary(), "interrupted": interrupted}
