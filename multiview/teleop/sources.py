"""Camera frame sources for the live runtime: OpenCV, RealSense, and replay of a recording.

Every source yields :class:`Frame` s with a ``timestamp`` on a clock shared by all
cameras of the rig (that is what frame matching compares) and the host arrival times.

* :class:`OpenCVSource`: a device index (``0``), a video file or an RTSP/HTTP URL.
  Devices and streams are stamped with the host clock at grab; files with their own
  position, played at their native rate.
* :class:`RealSenseSource`: an Intel RealSense by serial number (``pyrealsense2``,
  imported only when used: ``pip install mvfuse[realsense]``); global-time-domain
  timestamps (host-synchronised, so two cameras share a clock) and the gravity
  direction from its IMU in the colour camera's frame.
* :class:`ReplaySource`: the frames of a recorded capture at their real pace, with
  optional jitter, random drops and scripted faults (:class:`ReplayFaults`) -- the
  way to test the runtime, and the synthetic demo's camera.

Faults surface the same way for all: :meth:`FrameSource.read` returns ``None`` when no
frame came within the timeout (a stall), raises :class:`SourceDisconnected` when the
camera is gone (the runtime then re-opens it with back-off) and :class:`EndOfStream`
at the end of a file or recording.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from multiview.capture import Capture


class SourceDisconnected(ConnectionError):
    """The camera went away (unplugged, stream lost); it may come back after ``open()``."""


class EndOfStream(Exception):
    """A file or recording has no more frames."""


@dataclass(frozen=True)
class Frame:
    """One camera frame as it reached the host."""

    camera: str
    index: int  # frame number within the source (replay: the recording's frame index)
    timestamp: float  # s, the rig's shared capture clock
    host_time: float  # s, time.monotonic() at arrival
    wall_time: float  # s, time.time() at arrival
    image: np.ndarray | None = None  # [H, W, 3] uint8 RGB; None when replaying predictions only
    gravity: np.ndarray | None = None  # [3] unit vector of gravity, this camera's frame (IMU), if known


class FrameSource(Protocol):
    """What the runtime needs from a camera."""

    name: str

    def open(self) -> None:
        """(Re)connect; raises :class:`SourceDisconnected` if the camera is not there."""

    def read(self, timeout_s: float) -> Frame | None:
        """The next frame, ``None`` if none within ``timeout_s``; may raise
        :class:`SourceDisconnected` or :class:`EndOfStream`."""

    def close(self) -> None:
        """Release the device."""


def _now() -> tuple[float, float]:
    return time.monotonic(), time.time()


class OpenCVSource:
    """``cv2.VideoCapture`` on a device index, a video file or a stream URL (RTSP, HTTP).

    Frames are returned RGB. Device and stream frames are stamped with the host
    monotonic clock right after the grab (cameras on one host then share a clock);
    files with ``CAP_PROP_POS_MSEC`` and paced at their frame rate (``realtime``).
    """

    def __init__(self, name: str, spec: int | str, realtime: bool = True) -> None:
        self.name = name
        self.spec = spec
        self.realtime = realtime
        self._cap: Any = None
        self._index = 0
        self._is_file = isinstance(spec, str) and "://" not in spec
        self._t0: float | None = None

    def open(self) -> None:
        import cv2

        cap = cv2.VideoCapture(self.spec)
        if not cap.isOpened():
            cap.release()
            kind = "video file" if self._is_file else "camera/stream"
            raise SourceDisconnected(f"camera '{self.name}': cannot open {kind} {self.spec!r}")
        self._cap = cap
        self._t0 = None

    def read(self, timeout_s: float) -> Frame | None:
        import cv2

        if self._cap is None:
            raise SourceDisconnected(f"camera '{self.name}' is not open")
        # VideoCapture.read blocks; OpenCV offers no portable timeout. Stalls show up
        # to the runtime as a camera that stops delivering (its sync stage notices).
        ok, bgr = self._cap.read()
        host, wall = _now()
        if not ok:
            if self._is_file:
                raise EndOfStream(f"camera '{self.name}': end of {self.spec!r}")
            self.close()
            raise SourceDisconnected(f"camera '{self.name}': read from {self.spec!r} failed")
        if self._is_file:
            ts = float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) / 1e3
            if self.realtime:
                if self._t0 is None:
                    self._t0 = host - ts
                delay = self._t0 + ts - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                host, wall = _now()
        else:
            ts = host
        frame = Frame(self.name, self._index, ts, host, wall, image=bgr[..., ::-1].copy())
        self._index += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class RealSenseSource:
    """An Intel RealSense colour stream plus IMU gravity, by serial number.

    Uses ``pyrealsense2`` (imported here, not at package import). Timestamps come from
    the global time domain (``global_time_enabled``), which librealsense keeps
    synchronised with the host clock, so frames of two devices can be matched.
    Gravity: the accelerometer's mean reading, as a unit vector pointing down, rotated
    into the colour camera frame with the device's motion-to-colour extrinsics.
    """

    def __init__(self, serial: str, width: int = 640, height: int = 480, fps: int = 30,
                 with_imu: bool = True, name: str | None = None) -> None:
        self.serial = str(serial)
        self.name = name or f"rs{self.serial}"
        self.width, self.height, self.fps = width, height, fps
        self.with_imu = with_imu
        self._pipe: Any = None
        self._R_color_from_accel: np.ndarray | None = None
        self._gravity: np.ndarray | None = None
        self._index = 0

    def open(self) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise SourceDisconnected(
                "RealSense sources need pyrealsense2: pip install 'mvfuse[realsense]' (or pyrealsense2)") from None
        cfg = rs.config()
        cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        if self.with_imu:
            cfg.enable_stream(rs.stream.accel)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            raise SourceDisconnected(f"RealSense {self.serial}: cannot start ({exc})") from None
        for sensor in profile.get_device().query_sensors():
            if sensor.supports(rs.option.global_time_enabled):
                sensor.set_option(rs.option.global_time_enabled, 1)
        if self.with_imu:
            color = profile.get_stream(rs.stream.color)
            accel = profile.get_stream(rs.stream.accel)
            ext = accel.get_extrinsics_to(color)
            self._R_color_from_accel = np.asarray(ext.rotation, float).reshape(3, 3).T  # column-major
        self._pipe = pipe

    def read(self, timeout_s: float) -> Frame | None:
        if self._pipe is None:
            raise SourceDisconnected(f"RealSense {self.serial} is not open")
        ok, frames = self._pipe.try_wait_for_frames(int(max(timeout_s, 0.001) * 1e3))
        if not ok:
            return None
        host, wall = _now()
        color = frames.get_color_frame()
        if not color:
            return None
        if self.with_imu:
            for f in frames:
                if f.is_motion_frame():
                    d = f.as_motion_frame().get_motion_data()
                    a = np.array([d.x, d.y, d.z], float)
                    if np.linalg.norm(a) > 1.0:
                        # At rest the accelerometer reads +g upwards; gravity points the other way.
                        g = -(self._R_color_from_accel @ a) / np.linalg.norm(a)
                        self._gravity = g if self._gravity is None else 0.9 * self._gravity + 0.1 * g
        frame = Frame(self.name, self._index, color.get_timestamp() / 1e3, host, wall,
                      image=np.asanyarray(color.get_data()).copy(),
                      gravity=None if self._gravity is None else self._gravity / np.linalg.norm(self._gravity))
        self._index += 1
        return frame

    def close(self) -> None:
        if self._pipe is not None:
            try:
                self._pipe.stop()
            finally:
                self._pipe = None


@dataclass(frozen=True)
class ReplayFaults:
    """Faults injected into a :class:`ReplaySource`; windows are ``(start_s, duration_s)``
    measured in replay time from the first frame.

    Attributes:
        jitter_s: each frame reaches the host up to this late (uniform), timestamps unchanged.
        drop_prob: each frame is lost with this probability.
        stalls: windows without frames (``read`` returns ``None``; those frames are lost).
        disconnects: windows where the camera is gone (``read``/``open`` raise
            :class:`SourceDisconnected`), then it comes back.
        timestamp_jumps: ``(at_s, jump_s)``: from ``at_s`` on, timestamps are off by ``jump_s``.
        seed: random seed for jitter and drops.
    """

    jitter_s: float = 0.0
    drop_prob: float = 0.0
    stalls: tuple[tuple[float, float], ...] = ()
    disconnects: tuple[tuple[float, float], ...] = ()
    timestamp_jumps: tuple[tuple[float, float], ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        if self.jitter_s < 0 or not 0 <= self.drop_prob < 1:
            raise ValueError(f"need jitter_s >= 0 and 0 <= drop_prob < 1, got {self.jitter_s}, {self.drop_prob}")


def _in(windows: Sequence[tuple[float, float]], t: float) -> bool:
    return any(s <= t < s + d for s, d in windows)


@dataclass
class ReplaySource:
    """Plays a recorded camera at its real pace (``speed`` times faster if asked).

    Args:
        name: camera name (as in the rig).
        timestamps: ``[T]`` s, the recording's capture times (shared rig clock), increasing.
        indices: ``[T]`` frame numbers reported in :attr:`Frame.index` (default ``0..T-1``).
        load_image: optional ``index -> image`` (RGB uint8); frames carry no image otherwise.
        loop: start over at the end (timestamps keep increasing by the recording's length).
        faults: injected faults.
        start_at: host monotonic time of the first frame (share it between cameras so they
            replay in step; default: when first opened).
    """

    name: str
    timestamps: np.ndarray
    indices: np.ndarray | None = None
    load_image: Callable[[int], np.ndarray] | None = None
    speed: float = 1.0
    loop: bool = False
    faults: ReplayFaults = field(default_factory=ReplayFaults)
    start_at: float | None = None

    def __post_init__(self) -> None:
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
        if self.timestamps.ndim != 1 or len(self.timestamps) < 2 or np.any(np.diff(self.timestamps) <= 0):
            raise ValueError(f"camera '{self.name}': timestamps must be [T >= 2] and increasing")
        self.indices = np.arange(len(self.timestamps)) if self.indices is None else np.asarray(self.indices)
        if len(self.indices) != len(self.timestamps):
            raise ValueError(f"camera '{self.name}': {len(self.indices)} indices for {len(self.timestamps)} timestamps")
        if self.speed <= 0:
            raise ValueError(f"camera '{self.name}': speed must be > 0, got {self.speed}")
        self._rng = np.random.default_rng(self.faults.seed)
        self._k = 0  # frames consumed, counting loops
        step = float(np.median(np.diff(self.timestamps)))
        self._length = float(self.timestamps[-1] - self.timestamps[0]) + step
        self._opened = False

    def _replay_time(self, k: int) -> float:
        n = len(self.timestamps)
        loops, i = divmod(k, n)
        return float(self.timestamps[i] - self.timestamps[0]) + loops * self._length

    def open(self) -> None:
        now = time.monotonic()
        if self.start_at is None:
            self.start_at = now
        if _in(self.faults.disconnects, (now - self.start_at) * self.speed):
            raise SourceDisconnected(f"camera '{self.name}' is disconnected (injected)")
        self._opened = True

    def read(self, timeout_s: float) -> Frame | None:
        if not self._opened:
            raise SourceDisconnected(f"camera '{self.name}' is not open")
        n = len(self.timestamps)
        deadline = time.monotonic() + timeout_s
        f = self.faults
        while True:
            if not self.loop and self._k >= n:
                raise EndOfStream(f"camera '{self.name}': end of recording")
            rt = self._replay_time(self._k)
            due = self.start_at + rt / self.speed
            now = time.monotonic()
            rel = (now - self.start_at) * self.speed
            if _in(f.disconnects, rel):
                self._opened = False
                raise SourceDisconnected(f"camera '{self.name}' disconnected (injected)")
            if due < now - 0.5 / self.speed:
                # Behind schedule by more than half a second (stall, disconnect, slow
                # consumer): a real camera would have lost those frames too.
                self._k += 1
                continue
            jitter = float(self._rng.uniform(0.0, f.jitter_s)) if f.jitter_s else 0.0
            dropped = bool(f.drop_prob) and self._rng.random() < f.drop_prob
            if _in(f.stalls, rt) or dropped:
                self._k += 1
                if due > deadline:
                    self._sleep_until(deadline)
                    return None
                continue
            arrive = due + jitter / self.speed
            if arrive > deadline:
                self._sleep_until(deadline)
                return None
            self._sleep_until(arrive)
            host, wall = _now()
            i = self._k % n
            ts = float(self.timestamps[0]) + rt + sum(j for at, j in f.timestamp_jumps if rt >= at)
            idx = int(self.indices[i])
            self._k += 1
            image = self.load_image(idx) if self.load_image is not None else None
            return Frame(self.name, idx, ts, host, wall, image=image)

    @staticmethod
    def _sleep_until(t: float) -> None:
        d = t - time.monotonic()
        if d > 0:
            time.sleep(d)

    def close(self) -> None:
        self._opened = False


def capture_sources(capture: "Capture", speed: float = 1.0, loop: bool = False,
                    faults: dict[str, ReplayFaults] | None = None) -> list[ReplaySource]:
    """One :class:`ReplaySource` per camera of a :class:`~multiview.capture.Capture`, in view order.

    Frames report their position in the camera's track as :attr:`Frame.index` (what
    :meth:`ReplayEstimator.from_capture` looks up) and carry the recorded image when the
    capture names an ``images`` folder (``<frame:06d>.jpg|.png``).
    """
    faults = faults or {}
    out = []
    for name in capture.camera_names:
        track = capture.tracks[name]
        folder = capture.media_path(name, "images")
        out.append(ReplaySource(name, np.asarray(track.timestamps, float), np.arange(track.num_frames),
                                load_image=None if folder is None else _image_loader(folder, track.frame_ids),
                                speed=speed, loop=loop, faults=faults.get(name, ReplayFaults())))
    return out


def _image_loader(folder: Path, frame_ids: np.ndarray) -> Callable[[int], np.ndarray]:
    import cv2

    def load(t: int) -> np.ndarray:
        for ext in (".jpg", ".png", ".jpeg"):
            path = folder / f"{int(frame_ids[t]):06d}{ext}"
            if path.is_file():
                bgr = cv2.imread(str(path))
                if bgr is None:
                    raise SourceDisconnected(f"{path}: unreadable image")
                return bgr[..., ::-1].copy()
        raise SourceDisconnected(f"{folder}: no image for frame {int(frame_ids[t])}")

    return load


def parse_source_spec(spec: str) -> tuple[str, list[str]]:
    """``"camera:0,1"`` -> ``("camera", ["0", "1"])``.

    Kinds: ``replay:DIR``, ``camera:IDX|URL,...`` (device indices or RTSP/HTTP URLs),
    ``video:FILE,...``, ``realsense:SERIAL,...``, ``synthetic[:SECONDS]`` (a simulated
    two-camera capture, default 10 s).
    """
    if spec == "synthetic":
        spec = "synthetic:10"
    kind, sep, rest = spec.partition(":")
    kinds = ("replay", "camera", "video", "realsense", "synthetic")
    if not sep or kind not in kinds:
        raise ValueError(f"--source {spec!r}: expected KIND:ARGS with KIND in {kinds}, e.g. camera:0,1")
    if kind == "synthetic":
        try:
            seconds = float(rest)
        except ValueError:
            raise ValueError(f"--source {spec!r}: synthetic:SECONDS needs a number of seconds") from None
        if not 0.2 <= seconds <= 3600:
            raise ValueError(f"--source {spec!r}: seconds must be in [0.2, 3600]")
        return kind, [rest]
    items = [rest] if kind == "replay" else [s for s in rest.split(",") if s]
    if not items or not items[0]:
        raise ValueError(f"--source {spec!r}: nothing given after '{kind}:'")
    return kind, items


def live_sources(kind: str, items: Sequence[str], names: Sequence[str]) -> list[FrameSource]:
    """Sources for ``camera``/``video``/``realsense`` specs, one per rig camera name (same order)."""
    if len(items) != len(names):
        raise ValueError(f"--source lists {len(items)} cameras but the rig has {len(names)} ({list(names)})")
    if kind == "camera":
        return [OpenCVSource(n, int(s) if s.isdigit() else s) for n, s in zip(names, items)]
    if kind == "video":
        return [OpenCVSource(n, s) for n, s in zip(names, items)]
    if kind == "realsense":
        import importlib.util

        if importlib.util.find_spec("pyrealsense2") is None:
            raise ValueError("realsense sources need pyrealsense2: pip install 'mvfuse[realsense]' (or pyrealsense2)")
        return [RealSenseSource(s, name=n) for n, s in zip(names, items)]
    raise ValueError(f"not a live source kind: {kind!r}")


def frame_period(timestamps: np.ndarray) -> float:
    """Median frame period (s) of a ``[T]`` timestamp array."""
    d = np.diff(np.asarray(timestamps, float))
    return float(np.median(d)) if len(d) else math.nan
