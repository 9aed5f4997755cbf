"""``mvfuse listen ENDPOINT``: print teleop stream messages, their rate and their latency."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable

import numpy as np

from multiview.cli import add_subcommand
from multiview.teleop.publisher import PROTOCOLS
from multiview.teleop.stats import Histogram
from multiview.teleop.subscriber import Received, StreamSubscriber


def listen(endpoint: str, count: int | None = None, timeout_s: float = 10.0, protocol: str = "mvfuse",
           on_message: Callable[[Received], None] | None = None) -> dict[str, object]:
    """Receive until ``count`` messages, or ``timeout_s`` without a message; returns the summary.

    Summary keys: ``received``, ``rate_hz`` (over first..last reception), ``nan_messages``,
    ``stale_messages``, ``single_view_messages``, ``no_person_messages``, ``lost`` (sequence
    gaps, mvfuse only), ``latency_ms`` (``p50``, ``p99``, ``max``, messages with people,
    sender and receiver on one clock).
    """
    hist = Histogram()
    n = nan = stale = single = empty = lost = 0
    first = last = None
    last_seq = None
    with StreamSubscriber(endpoint, protocol) as sub:
        while count is None or n < count:
            got = sub.recv(timeout_s)
            if got is None:
                break
            n += 1
            first = got.recv_time if first is None else first
            last = got.recv_time
            nan += got.has_nan()
            msg = got.message
            if msg is not None:
                stale += msg.stale
                single += msg.single_view
                empty += not msg.people
                if last_seq is not None and msg.seq > last_seq + 1:
                    lost += msg.seq - last_seq - 1
                last_seq = msg.seq
            if got.latency_ms is not None:
                hist.add(got.latency_ms)
            if on_message is not None:
                on_message(got)
    rate = (n - 1) / (last - first) if n > 1 and last > first else 0.0
    lat = hist.summary()
    return {
        "endpoint": endpoint, "protocol": protocol, "received": n, "rate_hz": rate,
        "nan_messages": nan, "stale_messages": stale, "single_view_messages": single,
        "no_person_messages": empty, "lost": lost if protocol == "mvfuse" else None,
        "latency_ms": {"p50": lat["p50"], "p99": lat["p99"], "max": lat["max"], "count": lat["count"]},
    }


def _line(got: Received) -> str:
    if got.message is None:
        fields = got.sonic or {}
        idx = int(np.asarray(fields.get("frame_index", [-1])).ravel()[0])
        q = np.asarray(fields.get("body_quat", np.full(4, np.nan))).ravel()
        return f"frame {idx} body_quat_wxyz [{q[0]:+.3f} {q[1]:+.3f} {q[2]:+.3f} {q[3]:+.3f}]"
    m = got.message
    head = f"seq {m.seq} t {m.timestamp:.3f}s people {len(m.people)}"
    for p in m.people:
        x = p.root_position
        flags = "".join([" single-view" if p.single_view else "", " stale" if p.stale else ""])
        head += f" | id {p.person_id} root [{x[0]:+.3f} {x[1]:+.3f} {x[2]:+.3f}] m{flags}"
    if got.latency_ms is not None:
        head += f" | latency {got.latency_ms:.1f} ms"
    return head


def _run(args: argparse.Namespace) -> int:
    if args.count is not None and args.count < 1:
        raise ValueError(f"--count must be >= 1, got {args.count}")
    if args.timeout <= 0:
        raise ValueError(f"--timeout must be > 0, got {args.timeout}")
    printer = None if args.json else (lambda got: print(_line(got), flush=True))
    t0 = time.monotonic()
    summary = listen(args.endpoint, args.count, args.timeout, args.protocol, printer)
    if args.json:
        print(json.dumps(summary))
    else:
        lat = summary["latency_ms"]
        fmt = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
        print(f"received {summary['received']} in {time.monotonic() - t0:.1f} s, rate {summary['rate_hz']:.1f} Hz, "
              f"latency p50 {fmt(lat['p50'])} ms p99 {fmt(lat['p99'])} ms, nan {summary['nan_messages']}, "
              f"stale {summary['stale_messages']}, single-view {summary['single_view_messages']}, "
              f"no person {summary['no_person_messages']}", file=sys.stderr)
    return 0 if summary["received"] else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "listen", "print a teleop stream's messages, rate and latency",
                       "mvfuse listen tcp://127.0.0.1:5556 --count 250 --json")
    p.add_argument("endpoint", help="ZMQ endpoint to connect to, e.g. tcp://127.0.0.1:5556")
    p.add_argument("--count", type=int, default=None, help="stop after N messages (default: until --timeout)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="stop when no message arrives for this many seconds (default 5)")
    p.add_argument("--protocol", choices=PROTOCOLS, default="mvfuse", help="stream protocol (default mvfuse)")
    p.add_argument("--json", action="store_true",
                   help="print only one JSON summary object (received, rate_hz, nan_messages, stale_messages, latency_ms)")
    p.set_defaults(func=_run)
