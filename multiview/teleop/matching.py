"""Live frame matching: group the cameras' frames by timestamp into frame sets.

Two jobs, both causal and cheap:

* :class:`CameraClock` per camera repairs timestamp jumps and maps timestamps onto
  the host clock. A jump is a change of the timestamp step that the host clock did not
  see: ``(ts - ts_prev) - (host - host_prev) > jump_s`` (forward), or a timestamp that
  does not increase (backward). A stall makes *both* steps long, so it is not a jump;
  frames delivered late after a stall are late, not jumped. Each jump is added to a
  correction so the camera keeps matching the others; the host mapping is
  ``ts_corrected + offset`` with ``offset`` the smallest ``host - ts`` over a sliding
  window (the least-delayed frame), which removes delivery jitter.
* :class:`FrameMatcher` pairs frames whose corrected timestamps lie within
  ``tolerance_s`` and emits a :class:`FrameSet` as soon as every live camera has one.
  A camera silent for ``stall_s`` is not waited for (single-view sets); a frame whose
  partner does not come within ``max_wait_s`` goes out alone. Frames older than the
  last emitted set are late and dropped.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from multiview.teleop.sources import Frame
from multiview.teleop.stats import RuntimeStats


@dataclass(frozen=True)
class FrameSet:
    """The frames of one instant, one slot per camera in rig order (``None``: no frame)."""

    timestamp: float  # s, capture clock (mean of the members' corrected timestamps)
    t_host: float  # s, host monotonic clock onto which that instant maps
    frames: tuple[Frame | None, ...]
    source_time: float  # s, wall clock: arrival of the newest member
    arrival: float  # s, host monotonic: arrival of the newest member

    @property
    def num_views(self) -> int:
        return sum(f is not None for f in self.frames)


class CameraClock:
    """Timestamp-jump repair and host mapping for one camera (see module doc)."""

    def __init__(self, jump_s: float = 0.1, window_s: float = 2.0) -> None:
        self.jump_s = jump_s
        self.window_s = window_s
        self.correction = 0.0
        self._prev: tuple[float, float] | None = None  # (raw ts, host)
        self._delays: deque[tuple[float, float]] = deque()  # (host, host - ts_corrected), sliding min

    def update(self, ts: float, host: float) -> tuple[float, float, float]:
        """Returns ``(ts_corrected, t_host, jump)``; ``jump`` is 0.0 unless one was repaired now."""
        jump = 0.0
        if self._prev is not None:
            step = (ts - self._prev[0]) - (host - self._prev[1])
            if step > self.jump_s or ts <= self._prev[0]:
                jump = step
                self.correction += step
                self._delays.clear()
        self._prev = (ts, host)
        tc = ts - self.correction
        d = host - tc
        while self._delays and self._delays[-1][1] >= d:
            self._delays.pop()
        self._delays.append((host, d))
        while self._delays[0][0] < host - self.window_s:
            self._delays.popleft()
        return tc, tc + self._delays[0][1], jump


@dataclass
class _Pending:
    frame: Frame
    ts: float  # corrected
    t_host: float


class FrameMatcher:
    """Groups frames of ``cameras`` (rig order) into :class:`FrameSet` s (see module doc)."""

    def __init__(self, cameras: Sequence[str], tolerance_s: float = 0.012, max_wait_s: float = 0.05,
                 stall_s: float = 0.25, jump_s: float = 0.1, stats: RuntimeStats | None = None) -> None:
        if tolerance_s <= 0 or max_wait_s < 0 or stall_s <= 0:
            raise ValueError(f"need tolerance_s > 0, max_wait_s >= 0, stall_s > 0; got {tolerance_s}, {max_wait_s}, {stall_s}")
        self.cameras = tuple(cameras)
        self._index = {c: i for i, c in enumerate(self.cameras)}
        self.tolerance_s = tolerance_s
        self.max_wait_s = max_wait_s
        self.stall_s = stall_s
        self.stats = stats or RuntimeStats()
        self.clocks = [CameraClock(jump_s) for _ in self.cameras]
        self._pending: list[deque[_Pending]] = [deque(maxlen=8) for _ in self.cameras]
        self._last_arrival = [float("-inf")] * len(self.cameras)
        self._stalled = [False] * len(self.cameras)
        self._last_emitted_ts = float("-inf")
        self._started: float | None = None
        self._ended: set[str] = set()

    def add(self, frame: Frame) -> list[FrameSet]:
        """Take one frame; returns the sets it completes (usually zero or one)."""
        i = self._index.get(frame.camera)
        if i is None:
            raise ValueError(f"frame from unknown camera '{frame.camera}', expected one of {list(self.cameras)}")
        if self._started is None:
            self._started = frame.host_time
        ts, t_host, jump = self.clocks[i].update(frame.timestamp, frame.host_time)
        if jump:
            self.stats.faults.report(f"timestamp_jump:{frame.camera}", f"{jump * 1e3:+.0f} ms at t={frame.timestamp:.3f}s, repaired")
            self.stats.incr("timestamp_jumps")
        self._last_arrival[i] = frame.host_time
        if self._stalled[i]:
            self._stalled[i] = False
            self.stats.incr(f"camera_recovered:{frame.camera}")
        if ts <= self._last_emitted_ts - self.tolerance_s:
            self.stats.incr("late_frames")
            return []
        q = self._pending[i]
        if len(q) == q.maxlen:
            self.stats.incr("dropped_frames")
        q.append(_Pending(frame, ts, t_host))
        return self._match(frame.host_time)

    def mark_ended(self, camera: str) -> None:
        """``camera`` reached the end of its stream: no more waiting for it, and no stall fault."""
        self._ended.add(camera)

    def poll(self, now: float) -> list[FrameSet]:
        """Emit what waited long enough (call a few times per frame period)."""
        return self._match(now)

    def _live(self, now: float) -> list[bool]:
        live = []
        # A camera not heard from yet gets stall_s from the first frame of any camera to show up.
        since = self._started if self._started is not None else now
        for i, c in enumerate(self.cameras):
            ok = now - max(self._last_arrival[i], since) <= self.stall_s and c not in self._ended
            if not ok and not self._stalled[i] and self._last_arrival[i] > float("-inf") and c not in self._ended:
                self._stalled[i] = True
                self.stats.faults.report(f"camera_stalled:{c}", f"no frame for {self.stall_s * 1e3:.0f} ms")
            live.append(ok)
        return live

    def _match(self, now: float) -> list[FrameSet]:
        out: list[FrameSet] = []
        live = self._live(now)
        while True:
            heads = [(q[0], i) for i, q in enumerate(self._pending) if q]
            if not heads:
                return out
            anchor, ai = min(heads, key=lambda h: h[0].ts)  # oldest pending frame
            members: list[_Pending | None] = [None] * len(self.cameras)
            members[ai] = anchor
            for i, q in enumerate(self._pending):
                if i == ai:
                    continue
                best = min(q, key=lambda p: abs(p.ts - anchor.ts), default=None)
                if best is not None and abs(best.ts - anchor.ts) <= self.tolerance_s:
                    members[i] = best
            missing_live = [i for i, m in enumerate(members) if m is None and live[i]]
            waited = now - anchor.frame.host_time
            if missing_live:
                # A live camera may still deliver the partner unless one of its newer frames
                # already passed the anchor (then the partner was lost) or we waited enough.
                passed = all(self._pending[i] and self._pending[i][-1].ts > anchor.ts + self.tolerance_s
                             for i in missing_live)
                if not passed and waited < self.max_wait_s:
                    return out
            used = [m for m in members if m is not None]
            for i, m in enumerate(members):
                q = self._pending[i]
                if m is None:
                    # Frames of this camera older than the set can no longer be matched.
                    while q and q[0].ts < anchor.ts - self.tolerance_s:
                        q.popleft()
                        self.stats.incr("late_frames")
                    continue
                while q and q[0] is not m:
                    q.popleft()
                    self.stats.incr("late_frames")
                q.popleft()
            ts = sum(m.ts for m in used) / len(used)
            self._last_emitted_ts = max(self._last_emitted_ts, ts)
            fs = FrameSet(
                timestamp=ts,
                t_host=sum(m.t_host for m in used) / len(used),
                frames=tuple(None if m is None else m.frame for m in members),
                source_time=max(m.frame.wall_time for m in used),
                arrival=max(m.frame.host_time for m in used),
            )
            self.stats.incr("frame_sets")
            if len(used) < len(self.cameras):
                self.stats.incr("single_view_sets" if len(used) == 1 else "partial_sets")
            out.append(fs)
