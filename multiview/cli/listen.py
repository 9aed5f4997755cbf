"""``mvfuse listen [ENDPOINT]``: print and check teleop stream messages, their rate and their latency."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable

import numpy as np

from multiview.cli import add_subcommand
from multiview.teleop.publisher import SONIC_DEFAULT_ENDPOINT, SONIC_PROTOCOLS
from multiview.teleop.schema import StreamFormatError
from multiview.teleop.sonic import SonicFormatError
from multiview.teleop.sonic_check import SonicStreamCheck
from multiview.teleop.stats import Histogram
from multiview.teleop.subscriber import LISTEN_PROTOCOLS, Received, StreamSubscriber


def _lat(h: Histogram) -> dict[str, float | int | None]:
    lat = h.summary()
    return {"p50": lat["p50"], "p99": lat["p99"], "max": lat["max"], "count": lat["count"]}


def listen(endpoint: str, count: int | None = None, timeout_s: float = 10.0, protocol: str = "mvfuse",
           on_message: Callable[[Received], None] | None = None,
           on_problem: Callable[[str, str], None] | None = None) -> dict[str, object]:
    """Receive until ``count`` good messages, or ``timeout_s`` without one; returns the summary.

    Malformed messages never end listening: they are counted by reason and skipped.

    Summary keys: ``received`` (good messages), ``rate_hz`` (over first..last reception),
    ``end`` (``count``: reached ``count``; ``no_message``: nothing good within ``timeout_s``
    of the start; ``stopped``: the stream went silent for ``timeout_s`` after ``received``
    messages), ``nan_messages``, ``stale_messages``, ``single_view_messages``,
    ``blending_messages`` (a jump being limited), ``no_person_messages``, ``lost`` (sequence
    gaps for mvfuse, ``frame_index`` gaps for SONIC), ``bad_messages`` (refused: never fatal)
    and ``bad_reasons`` (``{reason: count}``, see ``schema.REASONS``), ``latency_ms``
    (``p50``, ``p99``, ``max``, ``count``: fresh messages with people only, sender and
    receiver on one clock), ``stale_age_ms`` (the same for stale, held poses, e.g. after a
    source ended: they age by the hold, apart from the live latency), ``after_last_fresh``
    (``stale`` and ``no_person`` messages after the last fresh one), ``publishers`` (each
    publisher identity seen, in order), ``problems`` (``{kind: count}``, empty for a good
    stream: ``bad_message``, ``seq_not_increasing``, ``publisher_changed``, ``stopped_early``,
    SONIC's checks) and ``problem_details`` (the first detail of each kind). SONIC protocols
    (``sonic`` = any version, ``sonic-v2``, ``sonic-v3`` = that version only) add
    ``versions`` (``{version: messages}``) and check each message by SONIC's rules
    (:mod:`multiview.teleop.sonic_check`); they carry no stale, single-view, publisher or
    time fields (those counts are ``None``). ``on_problem(kind, detail)`` sees the first
    problem of each kind (for bad messages: of each reason).
    """
    live, stale_age = Histogram(), Histogram()
    n = nan = stale = single = blending = empty = lost = tail_stale = tail_empty = 0
    first = last = None
    last_seq = None
    publisher: object = None
    publishers: list[str] = []
    is_sonic = protocol != "mvfuse"
    check = SonicStreamCheck(SONIC_PROTOCOLS.get(protocol))
    told: set[str] = set()

    def tell(kind: str, detail: str, key: str | None = None) -> None:
        key = key or kind
        if on_problem is not None and key not in told:
            told.add(key)
            on_problem(kind, detail)

    def problem(kind: str, detail: str, key: str | None = None) -> None:
        check.report(kind, detail)
        tell(kind, detail, key)

    end = "count"
    with StreamSubscriber(endpoint, protocol, log_bad=False) as sub:
        seen_bad: dict[str, int] = {}

        def count_bad() -> None:
            for reason, c in sub.rejected.counts.items():
                for _ in range(c - seen_bad.get(reason, 0)):
                    problem("bad_message", f"{reason}: {sub.rejected.first_detail[reason]}", f"bad:{reason}")
                seen_bad[reason] = c

        while count is None or n < count:
            got = sub.recv(timeout_s)
            count_bad()
            if got is None:
                end = "stopped" if n else "no_message"
                break
            n += 1
            first = got.recv_time if first is None else first
            last = got.recv_time
            msg = got.message
            if msg is not None:
                if n > 1 and msg.publisher != publisher:
                    problem("publisher_changed", f"{_who(publisher)} -> {_who(msg.publisher)}")
                    last_seq = None  # a new publisher numbers from its own start
                if n == 1 or msg.publisher != publisher:
                    publishers.append(_who(msg.publisher))
                publisher = msg.publisher
                single += msg.single_view
                blending += msg.blending
                if last_seq is not None and msg.seq <= last_seq:
                    problem("seq_not_increasing", f"{last_seq} then {msg.seq}")
                elif last_seq is not None and msg.seq > last_seq + 1:
                    lost += msg.seq - last_seq - 1
                last_seq = msg.seq
                if not msg.people:
                    empty += 1
                    tail_empty += 1
                elif msg.stale:
                    stale += 1
                    tail_stale += 1
                    stale_age.add(got.latency_ms)
                else:
                    tail_stale = tail_empty = 0
                    live.add(got.latency_ms)
            else:
                if got.has_nan():
                    nan += 1
                for kind, detail in check.add(got.sonic_version, got.sonic):  # counted by the check itself
                    tell(kind, detail)
            if on_message is not None:
                on_message(got)
    if end == "stopped" and count is not None:
        problem("stopped_early", f"no message for {timeout_s:g} s after {n} of {count}")
    rate = (n - 1) / (last - first) if n > 1 and last > first else 0.0
    bad = dict(sorted(sub.rejected.counts.items()))
    out = {
        "endpoint": endpoint, "protocol": protocol, "received": n, "rate_hz": rate, "end": end,
        "nan_messages": nan if is_sonic else bad.get("non_finite", 0) + bad.get("time", 0),
        "stale_messages": None if is_sonic else stale,
        "single_view_messages": None if is_sonic else single,
        "blending_messages": None if is_sonic else blending,
        "no_person_messages": None if is_sonic else empty,
        "lost": check.lost if is_sonic else lost, "bad_messages": sum(bad.values()), "bad_reasons": bad,
        "latency_ms": _lat(live), "stale_age_ms": _lat(stale_age),
        "after_last_fresh": None if is_sonic else {"stale": tail_stale, "no_person": tail_empty},
        "publishers": None if is_sonic else publishers,
        "problems": dict(check.problems), "problem_details": dict(check.first_detail),
    }
    if is_sonic:
        out["versions"] = {str(v): c for v, c in sorted(check.versions.items())}
    return out


def _who(p: object) -> str:
    return "an unnamed publisher" if p is None else p.describe()  # type: ignore[attr-defined]


def _line(got: Received) -> str:
    if got.message is None:
        fields = got.sonic or {}
        idx = np.asarray(fields.get("frame_index", [-1])).ravel()
        q = np.asarray(fields.get("body_quat", np.full(4, np.nan)), dtype=np.float64).reshape(-1)
        q = np.r_[q, np.full(4, np.nan)][:4]
        line = (f"v{got.sonic_version} frame {int(idx[0]) if idx.size else -1} "
                f"body_quat_wxyz [{q[0]:+.3f} {q[1]:+.3f} {q[2]:+.3f} {q[3]:+.3f}]")
        j = fields.get("smpl_joints")
        if j is not None and j.ndim == 3 and j.shape[0] and j.shape[1:] == (24, 3):
            j = j[0].astype(np.float64)
            line += f" pelvis {np.abs(j[0]).max() * 1e3:.3f} mm head [{j[15, 0]:+.3f} {j[15, 1]:+.3f} {j[15, 2]:+.3f}] m"
        wrists = fields.get("joint_pos")
        if wrists is not None and wrists.ndim == 2 and wrists.shape[0] and wrists.shape[1] == 29:
            line += f" wrists max {np.abs(wrists[0, 23:29].astype(np.float64)).max():.3f} rad"
        return line
    m = got.message
    head = f"seq {m.seq} t {m.timestamp:.3f}s people {len(m.people)}"
    for p in m.people:
        x = p.root_position
        flags = "".join([" single-view" if p.single_view else "", " stale" if p.stale else "",
                         " blending" if p.blending else ""])
        head += f" | id {p.person_id} root [{x[0]:+.3f} {x[1]:+.3f} {x[2]:+.3f}] m{flags}"
    if got.latency_ms is not None:
        head += f" | latency {got.latency_ms:.1f} ms"
    return head


def _ending(summary: dict, timeout_s: float, elapsed_s: float) -> str:
    """The closing lines of ``mvfuse listen``: why it stopped, then the counts."""
    fmt = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
    why = {"count": "reached --count",
           "no_message": f"nothing received within {timeout_s:g} s (is a publisher running at "
                         f"{summary['endpoint']}?)",
           "stopped": f"the stream stopped: no message for {timeout_s:g} s after {summary['received']}"}[summary["end"]]
    lat, old = summary["latency_ms"], summary["stale_age_ms"]
    line = (f"received {summary['received']} in {elapsed_s:.1f} s ({why}), rate {summary['rate_hz']:.1f} Hz, "
            f"latency p50 {fmt(lat['p50'])} ms p99 {fmt(lat['p99'])} ms, nan {summary['nan_messages']}, ")
    if "versions" in summary:
        line += f"versions {summary['versions']}, lost {summary['lost']}"
    else:
        tail = summary["after_last_fresh"]
        line += (f"stale {summary['stale_messages']} (age p50 {fmt(old['p50'])} ms; {tail['stale']} stale and "
                 f"{tail['no_person']} no-person after the last fresh one), single-view "
                 f"{summary['single_view_messages']}, blending {summary['blending_messages']}, "
                 f"no person {summary['no_person_messages']}, lost {summary['lost']}, "
                 f"publishers {summary['publishers'] or '-'}")
    bad = f"; bad messages {summary['bad_reasons']}" if summary["bad_messages"] else ""
    return line + bad + f"; problems {summary['problems'] or 'none'}"


def _run(args: argparse.Namespace) -> int:
    if args.count is not None and args.count < 1:
        raise ValueError(f"--count must be >= 1, got {args.count}")
    if args.timeout <= 0:
        raise ValueError(f"--timeout must be > 0, got {args.timeout}")
    printer = None if args.json else (lambda got: print(_line(got), flush=True))
    warn = None if args.json else (lambda kind, detail: print(f"problem: {kind}: {detail}", file=sys.stderr, flush=True))
    endpoint = args.endpoint
    if endpoint is None:
        if args.protocol == "mvfuse":
            raise ValueError("give the ENDPOINT to connect to, e.g. tcp://127.0.0.1:5556")
        endpoint = SONIC_DEFAULT_ENDPOINT
    t0 = time.monotonic()
    summary = listen(endpoint, args.count, args.timeout, args.protocol, printer, warn)
    if args.json:
        print(json.dumps(summary))
    else:
        print(_ending(summary, args.timeout, time.monotonic() - t0), file=sys.stderr)
    if not summary["received"]:
        return 1
    return 2 if summary["problems"] else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "listen", "print and check a teleop stream's messages, rate and latency",
                       "mvfuse listen tcp://127.0.0.1:5556 --count 250 --json   "
                       "(a SONIC stream, as the robot receives it: mvfuse listen --protocol sonic --count 250)")
    p.add_argument("endpoint", nargs="?", default=None,
                   help=f"ZMQ endpoint to connect to, e.g. tcp://127.0.0.1:5556 (SONIC protocols: default "
                        f"{SONIC_DEFAULT_ENDPOINT}, SONIC's deployment port)")
    p.add_argument("--count", type=int, default=None, help="stop after N messages (default: until --timeout)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="stop when no good message arrives for this many seconds (default 5); the summary's 'end' "
                        "says which: 'no_message' (nothing since the start: exit 1) or 'stopped' (the stream went "
                        "silent)")
    p.add_argument("--protocol", choices=LISTEN_PROTOCOLS, default="mvfuse",
                   help="stream protocol (default mvfuse); sonic: a SONIC stream of any version, decoded by its "
                        "header and checked by SONIC's rules (sonic-v2 / sonic-v3: that version only)")
    p.add_argument("--json", action="store_true",
                   help="print only one JSON summary object (received, end, rate_hz, bad_reasons, latency_ms, "
                        "stale_age_ms, publishers, problems, ...); exit code 1: nothing received, 2: problems found "
                        "(bad messages, a publisher change, sequence errors, stopped before --count)")
    p.set_defaults(func=_run)
