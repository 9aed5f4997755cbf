"""``mvfuse bench publish``: the interpolating and the predicting publisher side by side, against the truth.

A synthetic two-camera 30 fps capture with ground truth (or ``--capture DIR``, any capture
with a ``[ground_truth]``) goes through the real per-frame fusion and the live filter once,
each frame set timed. The publisher is then replayed on a simulated host clock, for each
mode and each estimator delay (a constant plus uniform jitter): fused frames reach the
publisher at ``capture + delay + (measured fusion time)``, and the publisher's own schedule
(:func:`~multiview.teleop.publisher.next_send`, the same code its thread runs) decides when
messages go out at ``--rate``. The simulated clock makes the comparison exact and free of
this machine's scheduling noise; fusion and filter times are measured per frame set
and delay each fused frame (``--fusion-ms`` replaces them by a constant: on a loaded
machine they swamp everything else); building and encoding a message is measured and
reported apart (``build_ms_p99``), not added.

Per mode and delay:

* **added latency**: a camera frame's capture to the first message that reflects it (uses
  that fused frame), minus the estimator's delay: fusion/filter time, then the lag or the
  wait for a tick (``publisher_latency_ms``: that publisher's part alone); and
  ``reached_latency_ms``: to the first message that uses the frame and whose pose is at or
  past the frame's instant (interpolation uses a frame with a small weight long before it
  reaches it), and
  ``pose_age_at_send_ms``: how far the published pose's instant trails its send time;
* **error at send**: mean per-joint position error (world, mm) of each message against the
  truth at the message's send time (what a robot following the stream is off by), and the
  root's; and **error at timestamp**: against the truth at the instant the message claims;
* **robot error** and **jerk**: what a robot sampling the newest message at its own fixed
  50 Hz control ticks follows: its mean per-joint error against the truth at each control
  tick, and the third time derivative of that root and those joints (finite differences), RMS
  and p99, m/s^3;
* the message rate, the lag or horizon used, and the messages the per-tick bound blended
  (``blending_share``; ``limited_by``: ticks each bound tripped, root translation, root turn,
  pose). ``--max-step``, ``--max-turn``, ``--max-joint-step`` set the bound as for ``mvfuse
  teleop`` (all 0: unbounded).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from multiview.bench import percentiles
from multiview.cli import add_subcommand
from multiview.cli.teleop import add_step_limit_arguments
from multiview.teleop.motion import StepLimit, step_limit_or_none

if TYPE_CHECKING:
    from multiview.teleop.filters import LiveFilter
    from multiview.teleop.fuse import FuseFn

TARGET_ADDED_P99_MS = 10.0
TARGET_ERROR_RATIO = 1.2
ROBOT_HZ = 50.0  # the control rate of the robot that samples the stream (SONIC's policy)


@dataclass(frozen=True)
class FusedRun:
    """The fused, filtered frames of a capture and what each cost (frame sets that fused nobody
    are left out: they reach no publisher)."""

    times: np.ndarray  # [K] s, capture clock of each fused frame set
    people: list  # [K] tuples of PersonState
    compute_s: np.ndarray  # [K] s, fusion + filter of each fused frame set
    truth_t: np.ndarray  # [T] s
    truth_joints: np.ndarray  # [T, 24, 3] m, world, person 0


def fuse_capture(capture, model: str, body: str | None) -> FusedRun:  # noqa: ANN001 - multiview.capture.Capture
    """Every frame set of ``capture`` through the per-frame fusion and the live filter (timed)."""
    from multiview.bench.teleop import _pipeline
    from multiview.result import load_result
    from multiview.teleop.filters import LiveFilter
    from multiview.teleop.fuse import pipeline_fuse

    gt = capture.ground_truth_path
    if gt is None:
        raise ValueError("the capture has no [ground_truth]; the benchmark scores against it "
                         "(mvfuse synth capture writes one)")
    truth = load_result(gt)
    tracks = [capture.tracks[n] for n in capture.camera_names]
    times, people, cost = fuse_timed(tracks, pipeline_fuse(_pipeline(capture, model, body)), LiveFilter())
    return FusedRun(times, people, cost, truth.timestamps.astype(np.float64), truth.joints[0].astype(np.float64))


def fuse_timed(tracks: list, fuse: FuseFn, filt: LiveFilter) -> tuple[np.ndarray, list, np.ndarray]:
    """Frame set ``k`` of ``tracks`` (``multiview.capture`` tracks, in rig order; ``k`` up to the
    shortest) through ``fuse`` and ``filt``, at the tracks' mean timestamp.

    Returns ``(times [K] s, people [K] tuples of PersonState, compute [K] s)`` for the ``K`` frame
    sets where somebody was fused, each with its own fusion + filter wall time.
    """
    times, people, cost = [], [], []
    for k in range(min(t.num_frames for t in tracks)):
        t = float(np.mean([tr.timestamps[k] for tr in tracks]))
        views = [tr.views(k) for tr in tracks]
        t0 = time.perf_counter()
        fused = filt(tuple(fuse(views, t)), t)
        spent = time.perf_counter() - t0
        if fused:
            times.append(t)
            people.append(fused)
            cost.append(spent)
    return np.array(times, dtype=np.float64), people, np.array(cost, dtype=np.float64)


def _truth_at(run: FusedRun, t: np.ndarray) -> np.ndarray:
    """Truth joints ``[N, 24, 3]`` at capture times ``t`` (linear between the 30 fps truth frames)."""
    flat = run.truth_joints.reshape(len(run.truth_t), -1)
    return np.stack([np.interp(t, run.truth_t, flat[:, i]) for i in range(flat.shape[1])], -1).reshape(-1, 24, 3)


def _jerk(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """|third divided difference| of ``x [N, ..., 3]`` at times ``t [N]`` (m/s^3), per interior point."""
    d = x
    for order in range(1, 4):
        span = (t[order:] - t[:-order]).reshape(-1, *([1] * (x.ndim - 1)))
        d = (d[1:] - d[:-1]) / span
    return np.linalg.norm(d * 6.0, axis=-1)  # 3! x divided difference = third derivative


def simulate(run: FusedRun, mode: str, delay_s: float, jitter_s: float, rate_hz: float, seed: int,
             horizon_s: float, send_on_fresh: bool | None, velocity_frames: int = 4,
             step_limit: StepLimit | None = StepLimit()) -> dict[str, object]:
    """The publisher on a simulated clock (see module doc); host time = capture time here.

    ``step_limit``: the publisher's per-tick bound (``None``: unbounded).
    """
    from multiview.teleop import schema
    from multiview.teleop.publisher import FRESH_MIN_GAP, FusedSample, PoseBuffer, StreamPublisher, next_send

    rng = np.random.default_rng(seed)
    delays = delay_s + rng.uniform(0.0, jitter_s, len(run.times))
    arrivals = run.times + delays + run.compute_s
    order = np.argsort(arrivals, kind="stable")
    buf = PoseBuffer()
    pub = StreamPublisher(buf, "tcp://127.0.0.1:*", rate_hz=rate_hz, mode=mode, horizon_s=horizon_s,
                          velocity_frames=velocity_frames, send_on_fresh=send_on_fresh, camera_names=("cam0", "cam1"),
                          step_limit=step_limit)
    period = 1.0 / rate_hz
    sends, build_s, msgs = [], [], []
    try:
        next_t, last, fresh_at, i = float(run.times[0]), None, None, 0
        end = float(arrivals.max()) + 0.1
        while next_t < end or i < len(order):
            send_at = next_send(next_t, last, fresh_at if pub.send_on_fresh else None, FRESH_MIN_GAP * period)
            if i < len(order) and arrivals[order[i]] <= send_at:
                k = int(order[i])
                # source_time names the fused frame: the first message carrying it is where it is reflected.
                if buf.push(FusedSample(float(run.times[k]), float(run.times[k]), float(run.times[k]),
                                        run.people[k]), arrival=float(arrivals[k])) and fresh_at is None:
                    fresh_at = float(arrivals[k])
                i += 1
                continue
            t0 = time.perf_counter()
            msg = pub.message_at(send_at)
            schema.encode(msg)
            build_s.append(time.perf_counter() - t0)  # reported apart: on a loaded machine it is noise
            sends.append(send_at)
            msgs.append(msg)
            last, fresh_at = send_at, None
            next_t = send_at + period if send_at < next_t else next_t + period
    finally:
        pub.close()
    sends_a = np.array(sends)
    src = np.array([m.source_time if m.people else -np.inf for m in msgs])
    # Added latency per fused frame: the first message reflecting it, less the estimator's delay.
    first = np.searchsorted(np.maximum.accumulate(src), run.times, side="left")
    ok = first < len(msgs)
    added = (sends_a[first[ok]] - run.times[ok] - delays[ok]) * 1e3
    # The publisher's own part: the fused frame at the buffer .. the first message carrying it.
    own = (sends_a[first[ok]] - arrivals[ok]) * 1e3
    # The first message whose pose is at or past the frame's instant (interpolation starts to use
    # a frame with a small weight well before it reaches it).
    stamp_all = np.array([m.timestamp if m.people else -np.inf for m in msgs])
    reach = np.maximum(np.searchsorted(np.maximum.accumulate(stamp_all), run.times - 1e-9, side="left"), first)
    ok_r = reach < len(msgs)
    reached = (sends_a[reach[ok_r]] - run.times[ok_r] - delays[ok_r]) * 1e3
    # Scored while the source runs: from the third fused frame's arrival (a velocity exists, and the
    # start-up hold is blended off) to the last's, within the truth's time span.
    running = (sends_a >= np.sort(arrivals)[2]) & (sends_a <= min(arrivals.max(), run.truth_t[-1]))
    live = np.array([bool(m.people) and not m.stale for m in msgs]) & running
    t_live = sends_a[live]
    joints = np.stack([m.people[0].joints for m, keep in zip(msgs, live) if keep])
    stamps = np.array([m.timestamp for m, keep in zip(msgs, live) if keep])
    err_send = np.linalg.norm(joints - _truth_at(run, t_live), axis=-1) * 1e3  # [N, 24] mm
    err_stamp = np.linalg.norm(joints - _truth_at(run, stamps), axis=-1) * 1e3
    # What a robot sampling the newest message at its own fixed 50 Hz control ticks follows.
    ticks = np.arange(t_live[0] + 0.01, t_live[-1], 1.0 / ROBOT_HZ)
    held = joints[np.searchsorted(t_live, ticks, side="right") - 1]
    err_robot = np.linalg.norm(held - _truth_at(run, ticks), axis=-1) * 1e3
    jerk = _jerk(ticks, held)
    span = sends_a[-1] - sends_a[0]
    out: dict[str, object] = {
        "mode": mode, "send_on_fresh": pub.send_on_fresh, "messages": len(msgs),
        "rate_hz": round((len(msgs) - 1) / span, 2) if span > 0 else None,
        "added_latency_ms": percentiles(added), "publisher_latency_ms": percentiles(own),
        "reached_latency_ms": percentiles(reached),
        "pose_age_at_send_ms": percentiles((t_live - stamps) * 1e3),
        "error_at_send_mm": {"joints_mean": round(float(err_send.mean()), 2), "root_mean": round(float(err_send[:, 0].mean()), 2),
                             "joints_p99": round(float(np.percentile(err_send, 99)), 2)},
        "error_at_timestamp_mm": {"joints_mean": round(float(err_stamp.mean()), 2),
                                  "root_mean": round(float(err_stamp[:, 0].mean()), 2)},
        "robot_error_mm": {"joints_mean": round(float(err_robot.mean()), 2),
                           "root_mean": round(float(err_robot[:, 0].mean()), 2)},
        "robot_jerk_m_s3": {"root_rms": round(float(np.sqrt(np.mean(jerk[:, 0] ** 2))), 1),
                            "root_p99": round(float(np.percentile(jerk[:, 0], 99)), 1),
                            "joints_rms": round(float(np.sqrt(np.mean(jerk ** 2))), 1)},
        "blending_messages": int(sum(m.blending for m in msgs)),
        "blending_share": round(float(np.mean([m.blending for m in msgs])), 3),
        # Which bound limited a tick (a tick may trip several): root translation, root turn, pose.
        "limited_by": dict(pub.limiter.trips) if pub.limiter is not None else {},
        "build_ms_p99": round(float(np.percentile(np.array(build_s) * 1e3, 99)), 3),
    }
    if mode == "interpolate":
        out["lag_ms_end"] = round(pub.lag_s * 1e3, 1)
    return out


def run(capture_dir: str | None, model: str, body: str | None, frames: int, rate_hz: float,
        delays: list[tuple[float, float]], horizon_s: float, seed: int, velocity_frames: int = 4,
        fusion_ms: float | None = None, step_limit: StepLimit | None = StepLimit()) -> dict[str, object]:
    """The report of ``mvfuse bench publish`` (module doc): ``capture_dir`` (``None``: a synthetic
    two-camera capture of ``frames`` frames at 30 fps, generated here) fused once, then the
    publisher simulated per mode for each ``(delay_s, jitter_s)`` of ``delays``."""
    from multiview.capture import read_capture

    generated = capture_dir is None
    with tempfile.TemporaryDirectory(prefix="mvfuse_bench_publish_") as tmp:
        if capture_dir is None:
            from multiview.synth_capture import SynthCaptureConfig, synth_capture

            capture_dir = str(Path(tmp) / "capture")
            synth_capture(capture_dir, SynthCaptureConfig(cameras=2, people=1, frames=frames, fps=30.0, seed=seed))
        capture = read_capture(capture_dir, progress=False)
        fused = fuse_capture(capture, model, body)
    if len(fused.times) < 3:
        raise ValueError(f"{capture_dir}: {len(fused.times)} frame sets fused somebody; the benchmark needs at least 3")
    compute = fused.compute_s * 1e3
    if fusion_ms is not None:
        fused = replace(fused, compute_s=np.full_like(fused.compute_s, fusion_ms / 1e3))
    rows = []
    for delay, jitter in delays:
        modes = {name: simulate(fused, mode, delay, jitter, rate_hz, seed, horizon_s, fresh, velocity_frames,
                                step_limit)
                 for name, mode, fresh in (("interpolate", "interpolate", None), ("predict", "predict", None),
                                           ("predict_fixed_rate", "predict", False))}
        ref = modes["interpolate"]["error_at_send_mm"]["joints_mean"]  # type: ignore[index]
        for name in ("predict", "predict_fixed_rate"):
            m = modes[name]
            m["error_ratio_vs_interpolate"] = round(m["error_at_send_mm"]["joints_mean"] / ref, 3)  # type: ignore[index]
            m["meets_target"] = bool(m["added_latency_ms"]["p99"] <= TARGET_ADDED_P99_MS  # type: ignore[index]
                                     and m["error_ratio_vs_interpolate"] <= TARGET_ERROR_RATIO)
        rows.append({"estimator_delay_ms": delay * 1e3, "jitter_ms": jitter * 1e3, "modes": modes})
    return {"benchmark": "publish", "capture": "synthetic" if generated else capture_dir,
            "rate_hz": rate_hz, "camera_fps": 30.0, "fused_frames": len(fused.times), "horizon_s": horizon_s,
            "velocity_frames": velocity_frames, "simulated_fusion_ms": fusion_ms,
            "step_limit": None if step_limit is None else {
                "max_step_m": step_limit.max_step_m, "max_turn_deg": step_limit.max_turn_deg,
                "max_joint_step_m": step_limit.max_joint_step_m},
            "fusion_filter_ms": percentiles(compute), "targets": {"added_p99_ms": TARGET_ADDED_P99_MS,
                                                             "error_ratio": TARGET_ERROR_RATIO},
            "runs": rows}


def _table(r: dict) -> str:
    lines = [f"publisher modes at {r['rate_hz']:g} Hz on {r['camera_fps']:g} fps input, {r['fused_frames']} fused frames "
             f"({r['capture']}); fusion+filter p50 {r['fusion_filter_ms']['p50']} ms p99 {r['fusion_filter_ms']['p99']} ms",
             f"{'delay+jitter ms':>16} {'mode':20} {'rate Hz':>8} {'added p50/p99 ms':>17} {'publisher p99':>13} {'reached p99':>11} {'age p50':>7} {'err@send mm':>12} "
             f"{'err@stamp mm':>13} {'robot err mm':>13} {'robot jerk rms':>15} {'ratio':>6} {'blending':>8}"]
    for row in r["runs"]:
        for name, m in row["modes"].items():
            a = m["added_latency_ms"]
            lines.append(f"{row['estimator_delay_ms']:>9.0f}+{row['jitter_ms']:<6.0f} {name:20} {m['rate_hz']:>8} "
                         f"{a['p50']:>8.1f}/{a['p99']:<8.1f} {m['publisher_latency_ms']['p99']:>13.1f} "
                         f"{m['reached_latency_ms']['p99']:>11.1f} {m['pose_age_at_send_ms']['p50']:>7.1f} "
                         f"{m['error_at_send_mm']['joints_mean']:>12.1f} "
                         f"{m['error_at_timestamp_mm']['joints_mean']:>13.1f} {m['robot_error_mm']['joints_mean']:>13.1f} "
                         f"{m['robot_jerk_m_s3']['root_rms']:>15.1f} "
                         f"{m.get('error_ratio_vs_interpolate', ''):>6} {100 * m['blending_share']:>7.1f}%")
    return "\n".join(lines)


def _delays(text: str) -> list[tuple[float, float]]:
    out = []
    for part in text.split(","):
        d, _, j = part.partition("+")
        try:
            out.append((float(d) / 1e3, float(j or 0) / 1e3))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected DELAY_MS[+JITTER_MS],..., got {text!r}") from None
    return out


def _main(args: argparse.Namespace) -> int:
    if args.frames < 30 or args.rate <= 0 or not 0 < args.horizon <= 1:
        raise ValueError(f"need --frames >= 30, --rate > 0, 0 < --horizon <= 1, got {args.frames}, {args.rate}, "
                         f"{args.horizon}")
    report = run(args.capture, args.model, args.body, args.frames, args.rate, args.delays, args.horizon, args.seed,
                 args.velocity_frames, args.fusion_ms,
                 step_limit_or_none(args.max_step, args.max_turn, args.max_joint_step))
    print(json.dumps(report) if args.json else _table(report))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "publish", "the interpolating and predicting publisher: latency, error vs truth, jerk",
                       "mvfuse bench publish --delays 0,30+5,60+10 --json")
    p.add_argument("--capture", default=None, help="a capture with ground truth (default: a synthetic two-camera one)")
    p.add_argument("--frames", type=int, default=300, help="frames of the synthetic capture (default 300 = 10 s)")
    p.add_argument("--delays", type=_delays, default=_delays("0,30+5,60+10"),
                   help="estimator delays to simulate, ms, each DELAY[+JITTER] (uniform jitter; default 0,30+5,60+10)")
    p.add_argument("--rate", type=float, default=50.0, help="publish rate, Hz (default 50)")
    p.add_argument("--horizon", type=float, default=0.1, help="predict mode's horizon, s (default 0.1)")
    p.add_argument("--velocity-frames", type=int, default=4,
                   help="predict mode: frame intervals its velocity is taken over (default 4)")
    p.add_argument("--fusion-ms", type=float, default=None,
                   help="simulate this fusion+filter time per frame set instead of the measured one (a loaded "
                        "machine's timings swamp the publisher's; e.g. 2, mvfuse bench fusion's stage time)")
    add_step_limit_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the capture and the jitter")
    p.add_argument("--model", default="default", help="fusion weights (default: the shipped ones)")
    p.add_argument("--body", default=None, help="body model file of the weights (default: stand-in)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_main)
