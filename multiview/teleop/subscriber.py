"""A client for the teleop stream: ``StreamSubscriber`` connects a ZMQ SUB socket and decodes.

Example:
    >>> from multiview.teleop.subscriber import StreamSubscriber
    >>> with StreamSubscriber("tcp://127.0.0.1:5556") as sub:  # doctest: +SKIP
    ...     got = sub.recv(timeout_s=1.0)
    ...     if got is not None and got.message.people:
    ...         print(got.message.people[0].root_position)
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import zmq

from multiview.teleop import schema, sonic
from multiview.teleop.publisher import PROTOCOLS, SONIC_PROTOCOLS
from multiview.teleop.schema import StreamFormatError, StreamMessage
from multiview.teleop.stats import FaultLog

# What a subscriber reads: the published protocols, and "sonic" for a SONIC stream of any version.
LISTEN_PROTOCOLS = (*PROTOCOLS, "sonic")


@dataclass(frozen=True)
class Received:
    """One received message. ``recv_time``: host wall clock (s) at reception.

    ``message`` is set for the ``mvfuse`` protocol; ``sonic`` (``{field: array}``) and
    ``sonic_version`` (the header's ``"v"``) for the SONIC protocols, whose messages carry
    no times (``latency_ms`` is then ``None``).
    """

    recv_time: float
    message: StreamMessage | None = None
    sonic: dict[str, np.ndarray] | None = None
    sonic_version: int | None = None

    @property
    def latency_ms(self) -> float | None:
        """Age of the newest camera data behind a message with people (same host clock)."""
        if self.message is None or not self.message.people:
            return None
        return (self.recv_time - self.message.source_time) * 1e3

    def has_nan(self) -> bool:
        if self.message is not None:
            return self.message.has_nan()
        return any(a.dtype.kind == "f" and not np.all(np.isfinite(a)) for a in (self.sonic or {}).values())


class StreamSubscriber:
    """Subscribe to a teleop stream at ``endpoint`` (e.g. ``tcp://127.0.0.1:5556``).

    ``protocol``: ``mvfuse``, ``sonic-v2``, ``sonic-v3`` or ``sonic`` (any SONIC version:
    the subscriber decodes by the header alone and never checks the version; see
    :class:`~multiview.teleop.sonic_check.SonicStreamCheck` for that).
    ``conflate=True`` keeps only the newest SONIC message (single-frame messages only; a
    robot controller that wants the latest pose).

    A malformed message never ends the stream: it is skipped, counted in :attr:`rejected`
    by reason (:data:`~multiview.teleop.schema.REASONS` for mvfuse, ``undecodable`` for
    SONIC) and logged once per reason (logger ``mvfuse.teleop``); ``recv`` goes on waiting
    for a good one within its timeout (``log_bad=False``: count only, the caller reports).
    """

    def __init__(self, endpoint: str, protocol: str = "mvfuse", conflate: bool = False,
                 context: zmq.Context | None = None, log_bad: bool = True) -> None:
        if protocol not in LISTEN_PROTOCOLS:
            raise ValueError(f"unknown protocol '{protocol}', expected one of {LISTEN_PROTOCOLS}")
        if conflate and protocol == "mvfuse":
            raise ValueError(f"conflate works only with single-frame messages (protocols {(*SONIC_PROTOCOLS, 'sonic')})")
        self.endpoint = endpoint
        self.protocol = protocol
        self.rejected = FaultLog("bad message", log_first=log_bad)
        self._ctx = context or zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.SUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.RCVHWM, 1000)
        if conflate:
            self._sock.setsockopt(zmq.CONFLATE, 1)
        self._sock.setsockopt(zmq.SUBSCRIBE, schema.TOPIC if protocol == "mvfuse" else sonic.TOPIC)
        try:
            self._sock.connect(endpoint)
        except zmq.ZMQError as exc:
            self._sock.close()
            raise ValueError(f"cannot connect to {endpoint!r}: {exc}") from None

    def recv(self, timeout_s: float | None = None) -> Received | None:
        """The next good message, or ``None`` if none arrives within ``timeout_s`` (None: wait).
        Malformed messages in between are counted (:attr:`rejected`) and skipped."""
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        while True:
            timeout_ms = None if deadline is None else max(0, int((deadline - time.monotonic()) * 1e3))
            if not self._sock.poll(timeout_ms):
                return None
            frames = self._sock.recv_multipart()
            now = time.time()
            try:
                return self._decode(frames, now)
            except StreamFormatError as exc:
                self.rejected.report(exc.reason, str(exc))
            except sonic.SonicFormatError as exc:
                self.rejected.report("undecodable", str(exc))

    def _decode(self, frames: list[bytes], now: float) -> Received:
        if self.protocol == "mvfuse":
            return Received(now, message=schema.decode(frames))
        if len(frames) != 1:
            raise sonic.SonicFormatError(f"expected one frame per SONIC message, got {len(frames)}")
        version, fields = sonic.decode_sonic(frames[0])
        return Received(now, sonic=fields, sonic_version=version)

    def latest(self, timeout_s: float | None = None) -> Received | None:
        """The newest message, dropping older queued ones (what a control loop wants): waits up
        to ``timeout_s`` for the first, then drains what is already there."""
        got = self.recv(timeout_s)
        while got is not None:
            newer = self.recv(0.0)
            if newer is None:
                break
            got = newer
        return got

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> "StreamSubscriber":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
