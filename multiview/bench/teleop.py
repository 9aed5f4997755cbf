"""``mvfuse bench teleop``: what the live runtime adds per frame, and what it sustains.

Two measurements on one synthetic two-camera capture (or ``--capture DIR``), the estimator
being the recorded predictions (its own cost is SAM 3D Body's, not the runtime's):

* **per frame, synchronous**: every frame set goes through sync (frame matching), fusion
  (the shared :class:`~multiview.pipeline.FusionPipeline`), the live filter and one publish
  (interpolate + encode + ZMQ send) in one thread; the sum is the latency the runtime adds
  on top of the estimator. Reported as p50/p99 per stage and in total (target p99 <= 5 ms),
  with the throughput of that loop unpaced.
* **live, sustained**: the threaded runtime on two 30 fps replay sources at their real pace
  for ``--duration`` seconds (60 for the soak), publishing at 50 Hz to a subscriber: frame
  sets fused per second, messages per second, drops, the runtime's own ``added`` latency
  (thread hand-offs included) and the process memory at the start and the end.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile
import threading
import time
from pathlib import Path

import torch

from multiview.bench import percentiles, threads
from multiview.cli import add_runtime_argument, add_subcommand

TARGET_P99_MS = 5.0


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20


def _pipeline(capture, model: str, body: str | None, runtime: str = "torch"):  # noqa: ANN001, ANN202
    from multiview.pipeline import FusionPipeline
    from multiview.reconstruct import load_models

    m = load_models(capture, body=body, model=model, runtime=runtime)
    m.fusion.prepare(len(capture.camera_names))         # a compiled runtime's single-frame graph, before the timing
    return FusionPipeline(capture.rig, m.fusion, m.bridge)


def synchronous(capture, model: str, body: str | None, repeats: int = 3, runtime: str = "torch") -> dict[str, object]:  # noqa: ANN001
    """Per frame set: sync + fuse + filter + one publish, in one thread (see module doc)."""
    from multiview.teleop.filters import LiveFilter
    from multiview.teleop.fuse import pipeline_fuse
    from multiview.teleop.matching import FrameMatcher
    from multiview.teleop.publisher import FusedSample, PoseBuffer, StreamPublisher
    from multiview.teleop.sources import Frame

    names = capture.camera_names
    tracks = [capture.tracks[n] for n in names]
    T = min(t.num_frames for t in tracks)
    fuse = pipeline_fuse(_pipeline(capture, model, body, runtime))
    stages: dict[str, list[float]] = {k: [] for k in ("sync", "fuse", "filter", "publish", "added")}
    buf = PoseBuffer()
    pub = StreamPublisher(buf, "tcp://127.0.0.1:*", camera_names=tuple(names))
    t_loop = time.perf_counter()
    n_sets = 0
    errors: dict[str, int] = {}
    try:
        for rep in range(repeats):
            matcher = FrameMatcher(names)
            filt = LiveFilter()
            buf.clear()
            offset = rep * (float(tracks[0].timestamps[T - 1]) + 1.0)
            for k in range(T):
                frames = [Frame(n, k, float(tr.timestamps[k]) + offset, 0.0, 0.0) for n, tr in zip(names, tracks)]
                views = [tr.views(k) for tr in tracks]  # the recorded estimator output (not timed)
                t0 = time.perf_counter()
                sets = []
                for f in frames:
                    f = Frame(f.camera, f.index, f.timestamp, time.monotonic(), time.time())
                    sets += matcher.add(f)
                t1 = time.perf_counter()
                for fs in sets:
                    try:
                        people = fuse(views, fs.timestamp)
                    except Exception as exc:  # noqa: BLE001 - counted, as the runtime does
                        key = f"{type(exc).__name__}: {str(exc)[:80]}"
                        errors[key] = errors.get(key, 0) + 1
                        t0 = t1 = time.perf_counter()
                        continue
                    t2 = time.perf_counter()
                    people = filt(tuple(people), fs.timestamp)
                    t3 = time.perf_counter()
                    buf.push(FusedSample(fs.t_host, fs.timestamp, fs.source_time, people))
                    pub.publish_once(fs.t_host + pub.lag_s + 0.01)
                    t4 = time.perf_counter()
                    for name, v in (("sync", t1 - t0), ("fuse", t2 - t1), ("filter", t3 - t2), ("publish", t4 - t3),
                                    ("added", t4 - t0)):
                        stages[name].append(v * 1e3)
                    n_sets += 1
                    t0 = t1 = time.perf_counter()
    finally:
        pub.close()
    elapsed = time.perf_counter() - t_loop
    out: dict[str, object] = {f"{k}_ms": percentiles(v) for k, v in stages.items()}
    out["frame_sets"] = n_sets
    out["fuse_errors"] = errors
    out["unpaced_frame_sets_per_s"] = round(n_sets / elapsed, 1)
    return out


def live(capture, model: str, body: str | None, duration_s: float, rate_hz: float = 50.0,  # noqa: ANN001
         runtime: str = "torch") -> dict[str, object]:
    """The threaded runtime on two replay sources at their real pace (see module doc)."""
    from multiview.teleop.estimator import ReplayEstimator
    from multiview.teleop.fuse import pipeline_fuse
    from multiview.teleop.publisher import PoseBuffer, StreamPublisher
    from multiview.teleop.runtime import TeleopRuntime
    from multiview.teleop.sources import capture_sources
    from multiview.teleop.subscriber import StreamSubscriber

    names = capture.camera_names
    fuse = pipeline_fuse(_pipeline(capture, model, body, runtime))
    pub = StreamPublisher(PoseBuffer(), "tcp://127.0.0.1:*", rate_hz=rate_hz, camera_names=tuple(names))
    rt = TeleopRuntime(capture_sources(capture, loop=True), ReplayEstimator.from_capture(capture), fuse, pub)
    sub = StreamSubscriber(pub.endpoint)
    time.sleep(0.25)
    received = [0, 0, 0]  # messages, with NaN, with people
    stop = threading.Event()

    def collect() -> None:
        while not stop.is_set():
            r = sub.recv(0.1)
            if r is not None:
                received[0] += 1
                received[1] += r.has_nan()
                received[2] += bool(r.message.people)

    th = threading.Thread(target=collect, daemon=True)
    th.start()
    rss0 = _rss_mb()
    rss_mid = None
    t0 = time.monotonic()
    rt.start()
    try:
        while time.monotonic() - t0 < duration_s:
            time.sleep(0.1)
            if rss_mid is None and time.monotonic() - t0 > min(5.0, duration_s / 2):
                rss_mid = _rss_mb()
    finally:
        rt.stop()
        elapsed = time.monotonic() - t0
        stop.set()
        th.join()
        sub.close()
    s = rt.stats.summary()
    c, lat = s["counters"], s["latency_ms"]

    def lat_of(k: str) -> dict[str, object]:
        h = lat.get(k, {})
        return {q: (None if h.get(q) is None else round(h[q], 4)) for q in ("p50", "p99", "max")}

    return {
        "duration_s": round(elapsed, 2), "cameras": len(names),
        "fused_frame_sets_per_s": round(c.get("fused_frames", 0) / elapsed, 2),
        "published_hz": round(c.get("published", 0) / elapsed, 2),
        "received_hz": round(received[0] / elapsed, 2), "received_nan": received[1],
        "dropped_frames": c.get("dropped_frames", 0), "dropped_sets": c.get("dropped_sets", 0),
        "late_frames": c.get("late_frames", 0), "single_view_sets": c.get("single_view_sets", 0),
        "added_ms": lat_of("added"), "fuse_ms": lat_of("fuse"), "age_at_publish_ms": lat_of("age_at_publish"),
        "faults": s["faults"],
        "rss_mb": {"start": round(rss0, 1), "after_5s": None if rss_mid is None else round(rss_mid, 1),
                   "end": round(_rss_mb(), 1)},
    }


def run(capture_dir: str | None, model: str, body: str | None, duration_s: float, frames: int,
        n_threads: int, runtime: str = "torch") -> dict[str, object]:
    from multiview.capture import read_capture

    generated = capture_dir is None
    with tempfile.TemporaryDirectory(prefix="mvfuse_bench_teleop_") as tmp:
        if capture_dir is None:
            from multiview.synth_capture import SynthCaptureConfig, synth_capture

            capture_dir = str(Path(tmp) / "capture")
            synth_capture(capture_dir, SynthCaptureConfig(cameras=2, people=1, frames=frames, fps=30.0, seed=0))
        capture = read_capture(capture_dir, progress=False)
        if capture.rig is None:
            raise ValueError(f"{capture_dir}: the capture has no rig; the benchmark needs a calibrated one")
        with threads(n_threads):
            sync = synchronous(capture, model, body, runtime=runtime)
            lv = live(capture, model, body, duration_s, runtime=runtime)
    p99 = sync["added_ms"]["p99"]  # type: ignore[index]
    return {
        "benchmark": "teleop", "capture": "synthetic" if generated else capture_dir,
        "model": model, "runtime": runtime, "threads": n_threads, "torch": torch.__version__, "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(), "target_added_p99_ms": TARGET_P99_MS, "meets_target": bool(p99 <= TARGET_P99_MS),
        "synchronous": sync, "live": lv,
    }


def _table(r: dict) -> str:
    s, lv = r["synchronous"], r["live"]
    lines = [f"teleop runtime, {lv['cameras']} cameras at 30 fps, model {r['model']} on {r['runtime']}, "
             f"{r['threads']} torch thread(s)",
             "per frame set (synchronous)    p50 ms    p99 ms    max ms"]
    for k in ("sync", "fuse", "filter", "publish", "added"):
        v = s[f"{k}_ms"]
        lines.append(f"  {k:28} {v['p50']:8.3f}  {v['p99']:8.3f}  {v['max']:8.3f}")
    if s["fuse_errors"]:
        lines.append(f"  fusion errors (frame sets skipped): {s['fuse_errors']}")
    lines.append(f"  unpaced throughput: {s['unpaced_frame_sets_per_s']} frame sets/s; "
                 f"added p99 {'<=' if r['meets_target'] else '>'} {r['target_added_p99_ms']} ms target")
    a = lv["added_ms"]
    lines += [f"live, {lv['duration_s']} s: fused {lv['fused_frame_sets_per_s']} sets/s, published {lv['published_hz']} Hz, "
              f"received {lv['received_hz']} Hz (NaN {lv['received_nan']}), dropped {lv['dropped_frames']} frames / "
              f"{lv['dropped_sets']} sets, late {lv['late_frames']}",
              f"  added p50 {a['p50']} ms p99 {a['p99']} ms; age at publish p50 {lv['age_at_publish_ms']['p50']} ms; "
              f"RSS {lv['rss_mb']['start']} -> {lv['rss_mb']['after_5s']} -> {lv['rss_mb']['end']} MB; faults {lv['faults'] or 'none'}"]
    return "\n".join(lines)


def _main(args: argparse.Namespace) -> int:
    if args.duration <= 0 or args.frames < 30:
        raise ValueError(f"need --duration > 0 and --frames >= 30, got {args.duration}, {args.frames}")
    report = run(args.capture, args.model, args.body, args.duration, args.frames, args.threads, args.runtime)
    print(json.dumps(report) if args.json else _table(report))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "teleop", "latency the live runtime adds per frame, and its sustained throughput",
                       "mvfuse bench teleop --duration 60 --json")
    p.add_argument("--capture", default=None, help="capture to replay (default: a synthetic two-camera one)")
    p.add_argument("--frames", type=int, default=150, help="frames of the synthetic capture (default 150 = 5 s)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of the live run (60 for the soak)")
    p.add_argument("--model", default="default", help="fusion weights (default: the shipped ones)")
    p.add_argument("--body", default=None, help="body model file of the weights (default: stand-in)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    add_runtime_argument(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_main)
