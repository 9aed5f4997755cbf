"""Two-camera teleop, end to end on a synthetic capture: fuse live, stream at 50 Hz, listen.

What it does:

1. simulates a two-camera capture of one person (the license-free stand-in body, SAM 3D
   Body-like per-camera predictions, a calibrated rig) -- or replays ``--capture DIR``;
2. runs the live runtime on it at the recording's real pace, built from a typed
   ``TeleopConfig`` as ``mvfuse teleop --source replay:DIR --estimator replay`` builds it
   (``multiview.teleop.assembly.build_teleop``), publishing world-frame
   bodies (root position and orientation, 24 joints, pose, shape) over ZMQ at 50 Hz;
3. subscribes like a robot controller would and prints a few messages, then the rate,
   the latency and the flags it saw.

Run:  python demos/teleop_two_cameras.py            (10 s)
      python demos/teleop_two_cameras.py --quick    (2 s, what the test runs)
Then, for a real deployment: ``mvfuse teleop --rig rig.toml --source realsense:SER0,SER1
--estimator sam3d --sam3d-checkpoint ... --protocol sonic-v3`` and a SONIC robot (the released policy) subscribes.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> dict[str, object]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 2 s run on a short capture")
    ap.add_argument("--capture", default=None, help="replay this capture instead of simulating one")
    ap.add_argument("--model", default="default", help="fusion weights (default: the shipped ones)")
    ap.add_argument("--publish", default="tcp://127.0.0.1:*", help="ZMQ endpoint (default: a free loopback port)")
    args = ap.parse_args(argv)

    from multiview.teleop.assembly import build_teleop
    from multiview.teleop.config import EstimatorConfig, FusionConfig, PublishConfig, SourceConfig, TeleopConfig
    from multiview.teleop.subscriber import StreamSubscriber

    seconds = 2.0 if args.quick else 10.0
    with tempfile.TemporaryDirectory(prefix="mvfuse_teleop_demo_") as tmp:
        capture = args.capture
        if capture is None:
            from multiview.synth_capture import SynthCaptureConfig, synth_capture

            capture = str(Path(tmp) / "capture")
            frames = int(seconds * 30) + 15
            synth_capture(capture, SynthCaptureConfig(cameras=2, people=1, frames=frames, fps=30.0, seed=1))
            print(f"simulated a two-camera capture of {frames} frames in {capture} "
                  "(a temporary folder, removed at exit; pass --capture DIR to replay your own)")
        setup = build_teleop(TeleopConfig(SourceConfig(f"replay:{capture}"), estimator=EstimatorConfig("replay"),
                                          fusion=FusionConfig(model=args.model), publish=PublishConfig(args.publish)))
        rt = setup.runtime
        print(f"teleop: {setup.description}")
        received = []
        with StreamSubscriber(rt.publisher.endpoint) as sub:
            time.sleep(0.2)  # let the subscription reach the publisher before the first message
            stop = threading.Event()

            def listen() -> None:
                while not stop.is_set():
                    got = sub.recv(0.1)
                    if got is not None:
                        received.append(got)
                        m = got.message
                        if m.seq % 25 == 0 and m.people:
                            p = m.people[0]
                            print(f"  seq {m.seq:4d} t {m.timestamp:6.3f} s  person {p.person_id} root "
                                  f"[{p.root_position[0]:+.3f} {p.root_position[1]:+.3f} {p.root_position[2]:+.3f}] m"
                                  f"{'  single-view' if p.single_view else ''}{'  stale' if p.stale else ''}"
                                  f"  latency {got.latency_ms:.1f} ms")

            th = threading.Thread(target=listen, daemon=True)
            th.start()
            summary = rt.run(duration_s=seconds)
            stop.set()
            th.join()
    msgs = [r.message for r in received]
    lat = [r.latency_ms for r in received if r.latency_ms is not None]
    span = received[-1].recv_time - received[0].recv_time if len(received) > 1 else 0.0
    report = {
        "received": len(received),
        "rate_hz": (len(received) - 1) / span if span > 0 else 0.0,
        "with_person": sum(bool(m.people) for m in msgs),
        "stale": sum(m.stale for m in msgs),
        "single_view": sum(m.single_view for m in msgs),
        "nan": sum(r.has_nan() for r in received),
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat else None,
        "fused_frames": summary["counters"].get("fused_frames", 0),
        "faults": summary["faults"],
    }
    print(f"received {report['received']} messages at {report['rate_hz']:.1f} Hz, {report['with_person']} with a "
          f"person, {report['stale']} stale, {report['single_view']} single-view, {report['nan']} with NaN; "
          f"latency p50 {report['latency_ms_p50'] or float('nan'):.1f} ms")
    return report


if __name__ == "__main__":
    main()
