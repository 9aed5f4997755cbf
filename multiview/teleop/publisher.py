"""Fixed-rate ZMQ publisher: samples the fused, filtered bodies at its own clock.

Cameras deliver fused frames at their rate (e.g. 30 fps, irregular under load); the
robot wants a steady stream (default 50 Hz). The publisher keeps the last fused frames
in a :class:`PoseBuffer` and, every tick, sends one of two things (``mode``):

* ``predict`` (``mvfuse teleop``'s default): the newest fused pose carried forward to the
  send time at constant linear and angular velocity (taken over the last
  ``velocity_frames`` frame intervals), at most ``horizon_s`` past that frame. With
  ``send_on_fresh`` (the default for the mvfuse protocol) a fresh fused frame also goes out
  at once, so it never waits for a tick (:func:`next_send`).
* ``interpolate`` (this class's default): the pose at ``now - lag``, interpolated between
  two fused frames (linear for positions, slerp for rotations). Ticks should fall between
  two fused frames, so the lag must cover the pipeline's delay (capture to fused frame,
  mostly the estimator) plus one camera period; a later tick holds the newest pose. With
  ``lag_s=None`` (``--lag auto``) the publisher sets it itself, like a jitter buffer: the
  90th percentile of the recent delays plus the median period, approached slowly (5 ms
  per second at most) so the stream's clock never visibly jumps.

docs/stream_schema.md compares the two, measured. Either way a per-tick bound
(:class:`~multiview.teleop.motion.StepLimiter`) keeps a view change from jumping the body.

Freshness, per person: no new fused frame for ``stale_after_s`` marks the held pose
``stale``; after ``hold_s`` the person is dropped (a message with no people means
"no person"). The publisher never sends NaN and never waits on the pipeline.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import zmq

from multiview.teleop import schema
from multiview.teleop.motion import StepLimit, StepLimiter, interpolate_person
from multiview.teleop.schema import PersonState, PublisherId, StreamMessage
from multiview.teleop.sonic import SonicEncoder
from multiview.teleop.stats import RuntimeStats

PROTOCOLS = ("mvfuse", "sonic-v2", "sonic-v3")
SONIC_PROTOCOLS = {"sonic-v2": 2, "sonic-v3": 3}  # protocol name -> SONIC protocol version
DEFAULT_ENDPOINT = "tcp://127.0.0.1:5556"
# SONIC's deployment connects to port 5556, topic "pose" by default (deploy.sh --input-type zmq);
# mvfuse binds it on loopback unless told otherwise (--publish tcp://0.0.0.0:5556 for a robot on the LAN).
SONIC_DEFAULT_ENDPOINT = "tcp://127.0.0.1:5556"


@dataclass(frozen=True)
class FusedSample:
    """One fused, filtered frame set as the publisher sees it."""

    t_host: float  # s, host monotonic clock: the capture time mapped onto the host
    timestamp: float  # s, capture clock
    source_time: float  # s, wall clock: arrival of the newest camera frame behind it
    people: tuple[PersonState, ...]


class PoseBuffer:
    """Thread-safe store of recent :class:`FusedSample` s, queried at arbitrary host times."""

    def __init__(self, stale_after_s: float = 0.15, hold_s: float = 0.5, max_samples: int = 64) -> None:
        if not 0 < stale_after_s <= hold_s:
            raise ValueError(f"need 0 < stale_after_s <= hold_s, got {stale_after_s} and {hold_s}")
        self.stale_after_s = stale_after_s
        self.hold_s = hold_s
        self._samples: deque[tuple[FusedSample, float]] = deque(maxlen=max_samples)  # (sample, arrival)
        self._delays: deque[float] = deque(maxlen=128)  # arrival - t_host of recent samples, s
        self._last_seen: dict[int, tuple[PersonState, float, float]] = {}  # id -> (state, t_host, arrival)
        self._lock = threading.Lock()
        self.fresh = threading.Event()  # set by every accepted push (a publisher that sends on fresh frames waits on it)

    def push(self, sample: FusedSample, arrival: float | None = None) -> bool:
        """Add a sample (``arrival``: host monotonic s, default now). Returns False, and keeps
        the buffer unchanged, if it is not newer than the newest sample (out of order)."""
        arrival = time.monotonic() if arrival is None else arrival
        with self._lock:
            if self._samples and sample.t_host <= self._samples[-1][0].t_host:
                return False
            self._samples.append((sample, arrival))
            self._delays.append(arrival - sample.t_host)
            for p in sample.people:
                self._last_seen[p.person_id] = (p, sample.t_host, arrival)
        self.fresh.set()
        return True

    def clear(self) -> None:
        with self._lock:
            self._samples.clear()
            self._last_seen.clear()
            self._delays.clear()

    def suggested_lag(self) -> float | None:
        """Seconds of lag that keep ticks between fused frames: the 90th percentile of the recent
        delays (host arrival minus host-mapped capture time) plus the median frame period;
        ``None`` before two samples."""
        with self._lock:
            if len(self._samples) < 2:
                return None
            delays = np.array(self._delays)
            times = np.array([s.t_host for s, _ in self._samples])
        return float(np.percentile(delays, 90) + np.median(np.diff(times)))

    def newest_t_host(self) -> float | None:
        """Host-mapped capture time (s) of the newest sample; ``None`` before any."""
        with self._lock:
            return self._samples[-1][0].t_host if self._samples else None

    def query(self, t_host: float, now: float | None = None, horizon_s: float = 0.0,
              velocity_frames: int = 4) -> tuple[float, float, tuple[PersonState, ...]] | None:
        """``(timestamp, source_time, people)`` at host time ``t_host``; ``None`` before any sample.

        ``now`` (host monotonic s, default now) decides staleness from sample arrivals.
        Between two samples the pose is interpolated. Past the newest sample it is held, or,
        with ``horizon_s > 0``, extrapolated at constant linear and angular velocity up to
        ``horizon_s`` past the newest (then held there). The velocity is the mean over the last
        ``velocity_frames`` frame intervals (newest sample and the one that many back: exact for
        constant velocity; a longer span averages the per-frame noise out of the velocity); samples
        more than ``stale_after_s`` per interval apart give no velocity (held).
        """
        now = time.monotonic() if now is None else now
        with self._lock:
            if not self._samples:
                return None
            samples = list(self._samples)
            last_seen = dict(self._last_seen)
        # Drop people not refreshed for hold_s (bounded memory, and "no person" after the hold).
        gone = [pid for pid, (_, _, arr) in last_seen.items() if now - arr > self.hold_s]
        if gone:
            with self._lock:
                for pid in gone:
                    if pid in self._last_seen and now - self._last_seen[pid][2] > self.hold_s:
                        del self._last_seen[pid]
        times = np.array([s.t_host for s, _ in samples])
        j = int(np.searchsorted(times, t_host, side="right"))  # samples[j-1].t <= t < samples[j].t
        if j == 0:
            s0 = s1 = samples[0][0]
            a = 0.0
        elif j == len(samples):
            s0 = s1 = samples[-1][0]
            a = 0.0
            span = min(velocity_frames, len(samples) - 1)  # frame intervals the velocity is taken over
            back = samples[-1 - span][0]
            if horizon_s > 0 and span > 0 and 0 < s1.t_host - back.t_host <= self.stale_after_s * span:
                s0 = back
                target = min(t_host, s1.t_host + horizon_s)
                a = float((target - s0.t_host) / (s1.t_host - s0.t_host))
        else:
            s0, s1 = samples[j - 1][0], samples[j][0]
            a = float((t_host - s0.t_host) / (s1.t_host - s0.t_host))
        timestamp = (1 - a) * s0.timestamp + a * s1.timestamp
        source_time = max(s0.source_time, s1.source_time) if a > 0 else s0.source_time
        by0 = {p.person_id: p for p in s0.people}
        by1 = {p.person_id: p for p in s1.people}
        people = []
        for pid, (held, _, arrival) in sorted(last_seen.items()):
            if now - arrival > self.hold_s:
                continue
            if pid in by0 and pid in by1:
                p = interpolate_person(by0[pid], by1[pid], a) if s0 is not s1 else by0[pid]
            elif pid in by0:
                p = by0[pid]
            elif pid in by1:
                p = by1[pid]
            else:
                p = held  # not in the bracketing frames: hold the person's newest pose
            stale = now - arrival > self.stale_after_s or (pid not in by0 and pid not in by1)
            people.append(replace(p, stale=stale))
        return timestamp, source_time, tuple(people)


MODES = ("interpolate", "predict")
# A fresh fused frame goes out no sooner than this share of a period after the previous message:
# it waits at most 5 ms at 50 Hz, and the stream never sends more than 4 messages a period.
FRESH_MIN_GAP = 0.25


def next_send(next_tick: float, last_send: float | None, fresh_at: float | None, min_gap_s: float) -> float:
    """When the publisher sends next (host monotonic s).

    ``next_tick``: the fixed-rate clock's next tick. ``fresh_at``: when a fused frame not yet
    sent arrived (``None``: none waiting, or the publisher does not send on fresh frames):
    it goes out at once, but no sooner than ``min_gap_s`` after the last message, if that
    comes before the tick. After a send at ``t`` the clock's next tick is ``t + period``.
    """
    if fresh_at is None:
        return next_tick
    soonest = fresh_at if last_send is None else max(fresh_at, last_send + min_gap_s)
    return min(next_tick, soonest)


Encoder = Callable[[StreamMessage], "list[bytes] | None"]


def default_endpoint(protocol: str) -> str:
    """Where ``protocol`` is published when ``--publish`` is not given."""
    return SONIC_DEFAULT_ENDPOINT if protocol in SONIC_PROTOCOLS else DEFAULT_ENDPOINT


def make_encoder(protocol: str, person: int | None = None) -> Encoder:
    """Message -> ZMQ frames for ``protocol`` (one of :data:`PROTOCOLS`); ``None`` = send nothing."""
    if protocol == "mvfuse":
        return schema.encode
    if protocol in SONIC_PROTOCOLS:
        enc = SonicEncoder(SONIC_PROTOCOLS[protocol], person)

        def sonic(msg: StreamMessage) -> list[bytes] | None:
            data = enc.encode(msg.people)
            return None if data is None else [data]

        return sonic
    raise ValueError(f"unknown protocol '{protocol}', expected one of {PROTOCOLS}")


class StreamPublisher:
    """A ZMQ PUB socket sending the buffer's pose at a fixed rate from its own thread.

    Args:
        buffer: where the runtime puts fused frames.
        endpoint: ZMQ endpoint to bind (default ``tcp://127.0.0.1:5556``, loopback only;
            ``tcp://127.0.0.1:*`` picks a free port, then read :attr:`endpoint`).
        rate_hz: publish rate, independent of the cameras.
        mode: ``interpolate``: the pose at ``t - lag_s``, between two fused frames; ``predict``:
            the newest fused pose carried forward to the send time ``t`` at constant velocity,
            at most ``horizon_s`` past that frame (see module doc).
        lag_s: interpolate mode: the pose sent at host time ``t`` is the one at ``t - lag_s``;
            ``None``: automatic (see module doc), within ``[lag_min_s, lag_max_s]``.
        horizon_s: predict mode: the longest prediction past the newest fused frame.
        velocity_frames: predict mode: frame intervals the velocity is taken over (see
            :meth:`PoseBuffer.query`).
        send_on_fresh: also send as soon as a fused frame arrives (no sooner than
            :data:`FRESH_MIN_GAP` of a period after the previous message; the fixed-rate clock restarts from it), so a
            frame waits for no tick. Default: on in predict mode for the mvfuse protocol, off
            otherwise (SONIC counts one ``frame_index`` per 50 Hz policy step).
        protocol: ``mvfuse`` (docs/stream_schema.md), ``sonic-v2`` or ``sonic-v3``
            (multiview.teleop.sonic); fixed for the publisher's life (:attr:`protocol` is
            read-only: SONIC leaves streaming mode if the version changes mid-session).
        camera_names: view order of ``view_weights``.
        stats: where send timings and counts go.
        step_limit: the most the published root moves and turns, and the joints move relative
            to the root, per tick (:class:`~multiview.teleop.motion.StepLimit`, default 5 cm,
            10 degrees and 25 cm, each bounded apart); ``None``: unbounded.
    """

    def __init__(self, buffer: PoseBuffer, endpoint: str = DEFAULT_ENDPOINT, rate_hz: float = 50.0,
                 lag_s: float | None = None, protocol: str = "mvfuse", camera_names: tuple[str, ...] = (),
                 stats: RuntimeStats | None = None, person: int | None = None,
                 context: zmq.Context | None = None, lag_min_s: float = 0.02, lag_max_s: float = 0.5,
                 step_limit: StepLimit | None = StepLimit(), mode: str = "interpolate", horizon_s: float = 0.1,
                 velocity_frames: int = 4, send_on_fresh: bool | None = None) -> None:
        if rate_hz <= 0 or rate_hz > 2000:
            raise ValueError(f"rate_hz must be in (0, 2000], got {rate_hz}")
        if mode not in MODES:
            raise ValueError(f"unknown mode '{mode}', expected one of {MODES}")
        if mode == "predict" and lag_s is not None:
            raise ValueError("lag_s is the interpolating mode's; the predicting mode sends the pose at the send time")
        if not 0 <= horizon_s <= 1.0:
            raise ValueError(f"horizon_s must be in [0, 1] s, got {horizon_s}")
        if velocity_frames < 1:
            raise ValueError(f"velocity_frames must be >= 1, got {velocity_frames}")
        if lag_s is not None and lag_s < 0:
            raise ValueError(f"lag_s must be >= 0 (or None for automatic), got {lag_s}")
        if not 0 <= lag_min_s <= lag_max_s:
            raise ValueError(f"need 0 <= lag_min_s <= lag_max_s, got {lag_min_s}, {lag_max_s}")
        self.buffer = buffer
        self.endpoint = endpoint
        self.rate_hz = rate_hz
        self.auto_lag = lag_s is None
        self.lag_min_s, self.lag_max_s = lag_min_s, lag_max_s
        self.lag_s = lag_min_s if lag_s is None else lag_s
        self._lag_set = not self.auto_lag
        self._last_now: float | None = None
        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol '{protocol}', expected one of {PROTOCOLS}")
        self._protocol = protocol
        self.mode = mode
        self.horizon_s = horizon_s
        self.velocity_frames = velocity_frames
        self.send_on_fresh = (mode == "predict" and protocol == "mvfuse") if send_on_fresh is None else send_on_fresh
        self.camera_names = tuple(camera_names)
        self.limiter = None if step_limit is None else StepLimiter(step_limit)
        self.stats = stats or RuntimeStats()
        self._encode = make_encoder(protocol, person)
        self._ctx = context or zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.PUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.SNDHWM, 200)
        try:
            self._sock.bind(endpoint)
        except zmq.ZMQError as exc:
            self._sock.close()
            raise ValueError(f"cannot bind {endpoint!r}: {exc}") from None
        # The bound address, with the port filled in when asked for ``tcp://127.0.0.1:*``.
        self.endpoint = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.seq = 0
        self.identity = PublisherId.new()  # in every mvfuse header: listeners tell restarts and other processes apart
        self._wall_offset = time.time() - time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def protocol(self) -> str:
        """The stream protocol, fixed at construction."""
        return self._protocol

    def _update_lag(self, now: float) -> None:
        target = self.buffer.suggested_lag()
        if target is None:
            return
        target = min(max(target, self.lag_min_s), self.lag_max_s)
        if not self._lag_set:  # first estimate: take it at once, nothing was streamed yet
            self.lag_s, self._lag_set = target, True
        else:
            step = 0.005 * max(0.0, now - (self._last_now or now))  # 5 ms of lag per second at most
            self.lag_s += min(max(target - self.lag_s, -step), step)
        self._last_now = now

    def message_at(self, now: float) -> StreamMessage:
        """The message for host monotonic time ``now`` (exposed for tests and the benchmark)."""
        if self.mode == "predict":
            got = self.buffer.query(now, now, self.horizon_s, self.velocity_frames)
        else:
            if self.auto_lag:
                self._update_lag(now)
            got = self.buffer.query(now - self.lag_s, now)
        wall = now + self._wall_offset
        if got is None:
            timestamp, source_time, people = 0.0, wall, ()
        else:
            timestamp, source_time, people = got
        if self.limiter is not None:
            people = self.limiter(people)
        return StreamMessage(seq=self.seq, timestamp=timestamp, publish_time=wall, source_time=source_time,
                             camera_names=self.camera_names, people=people, publisher=self.identity)

    def publish_once(self, now: float | None = None) -> StreamMessage:
        """Build and send one message now; returns it."""
        now = time.monotonic() if now is None else now
        t0 = time.perf_counter()
        msg = self.message_at(now)
        try:
            frames = self._encode(msg)
        except ValueError as exc:  # a malformed body must not stop the stream
            self.stats.faults.report("encode_error", str(exc))
            msg = replace(msg, people=())
            frames = self._encode(msg)
        if frames is not None:
            try:
                self._sock.send_multipart(frames, flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:  # no peer ready: PUB drops rather than waits
                self.stats.incr("send_dropped")
        self.seq += 1
        self.stats.record("publish", (time.perf_counter() - t0) * 1e3)
        self.stats.incr("published")
        if not msg.people:
            self.stats.incr("no_person_messages")
        elif msg.stale:
            self.stats.incr("stale_messages")
        if msg.blending:
            self.stats.incr("blending_messages")
        if msg.people:
            self.stats.record("age_at_publish", (msg.publish_time - msg.source_time) * 1e3)
        if self.mode == "interpolate":
            self.stats.record("lag", self.lag_s * 1e3)
        else:
            newest = self.buffer.newest_t_host()
            if newest is not None:
                self.stats.record("horizon", min(max(now - newest, 0.0), self.horizon_s) * 1e3)
        return msg

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        last_send: float | None = None
        fresh_at: float | None = None
        while not self._stop.is_set():
            now = time.monotonic()
            if self.send_on_fresh and fresh_at is None and self.buffer.fresh.is_set():
                fresh_at = now
            send_at = next_send(next_t, last_send, fresh_at, FRESH_MIN_GAP * period)
            if now < send_at:
                # Wake for a fresh frame too (when sending on them), else only for the tick or a stop.
                wait = self.buffer.fresh if self.send_on_fresh and fresh_at is None else self._stop
                wait.wait(send_at - now)
                if self._stop.is_set():
                    break
                continue
            self.buffer.fresh.clear()
            self.publish_once(now)
            last_send, fresh_at = now, None
            next_t = now + period if send_at < next_t else next_t + period
            if now - next_t > 5 * period:  # fell far behind (machine suspended?): resync
                self.stats.faults.report("publish_overrun", f"{(now - next_t) * 1e3:.0f} ms behind schedule")
                next_t = now + period

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("publisher already started")
        self._thread = threading.Thread(target=self._run, name="mvfuse-publish", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> "StreamPublisher":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
