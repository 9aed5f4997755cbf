"""``mvfuse teleop``: live two-camera fusion streamed at a fixed rate over ZMQ."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from multiview.cli import add_runtime_argument, add_subcommand
from multiview.teleop.publisher import (
    DEFAULT_ENDPOINT,
    MODES,
    PROTOCOLS,
    SONIC_DEFAULT_ENDPOINT,
    SONIC_PROTOCOLS,
    default_endpoint,
)

ESTIMATORS = ("replay", "sam3d", "synthetic")


@dataclass
class TeleopSetup:
    """What :func:`build_runtime` assembled (the CLI runs it; tests and the demo reuse it)."""

    runtime: object  # TeleopRuntime
    rig: object  # calib.Rig
    description: str
    workdir: object = None  # tempfile.TemporaryDirectory holding a simulated capture, kept alive with the runtime
    recorder: object = None  # SessionRecorder with --record


def _load_rig(path: str | None, fallback=None):  # noqa: ANN001, ANN202 - calib.Rig | None
    from calib import load_rig

    if path is not None:
        return load_rig(path)
    if fallback is None:
        raise ValueError("--rig is required (the capture names no rig)")
    return fallback


def _pipeline(rig, topology: str, args: argparse.Namespace):  # noqa: ANN001, ANN202
    from fusion_model.checkpoint import load_fusion_model
    from multiview.bridge import TopologyBridge, mhr_bridge_for
    from multiview.pipeline import FusionPipeline

    from fusion_model.onnx_graph import with_runtime

    fusion = with_runtime(load_fusion_model(args.model, args.body), args.runtime, threads=1)
    if topology == "body":
        bridge = TopologyBridge.identity(fusion.body.num_vertices)
    else:
        # The given paths, else $MVFUSE_MHR_ASSETS for a non-stand-in body, else the shipped
        # MHR -> stand-in map; a clear error says what to pass when none fits.
        bridge = mhr_bridge_for(fusion.body, args.mhr_mapping, args.mhr_mesh)
    return FusionPipeline(rig, fusion, bridge)


def build_runtime(args: argparse.Namespace) -> TeleopSetup:
    """Sources, estimator, fusion pipeline, publisher and runtime from the parsed options."""
    from multiview.teleop.estimator import ReplayEstimator, Sam3dBodyEstimator
    from multiview.teleop.filters import BodyFilterParams, OneEuroParams
    from multiview.teleop.fuse import pipeline_fuse
    from multiview.teleop.motion import StepLimit
    from multiview.teleop.publisher import PoseBuffer, StreamPublisher
    from multiview.teleop.runtime import RuntimeConfig, TeleopRuntime
    from multiview.teleop.sources import ReplayFaults, capture_sources, live_sources, parse_source_spec

    kind, items = parse_source_spec(args.source)
    if args.estimator == "synthetic" and kind != "synthetic":
        raise ValueError("--estimator synthetic gives the simulator's predictions of a simulated scene: "
                         "use it with --source synthetic[:SECONDS]")
    estimator_name = args.estimator or {"replay": "replay", "synthetic": "synthetic"}.get(kind, "sam3d")
    workdir = None
    if kind == "synthetic":
        import tempfile

        from multiview.synth_capture import SynthCaptureConfig, synth_capture

        workdir = tempfile.TemporaryDirectory(prefix="mvfuse_teleop_synthetic_")
        frames = max(2, int(round(float(items[0]) * 30.0)))
        synth_capture(Path(workdir.name) / "capture", SynthCaptureConfig(cameras=2, people=1, frames=frames,
                                                                          fps=30.0, seed=args.seed))
        kind, items = "replay", [str(Path(workdir.name) / "capture")]
    if kind == "replay":
        from multiview.capture import read_capture

        capture = read_capture(items[0], progress=False)
        rig = _load_rig(args.rig, capture.rig)
        missing = [n for n in rig.names if n not in capture.camera_names]
        if missing:
            raise ValueError(f"{items[0]}: the rig's cameras {missing} are not in the capture ({capture.camera_names})")
        faults = ReplayFaults(jitter_s=args.jitter, drop_prob=args.drop, seed=args.seed)
        by_name = {s.name: s for s in capture_sources(capture, speed=args.speed, loop=args.loop,
                                                        faults={n: faults for n in capture.camera_names})}
        sources = [by_name[n] for n in rig.names]
        topology = capture.meta.topology
    else:
        rig = _load_rig(args.rig)
        sources = live_sources(kind, items, rig.names)
        capture = None
        topology = "mhr"
    if estimator_name in ("replay", "synthetic"):
        if capture is None:
            raise ValueError("--estimator replay needs --source replay:DIR (recorded predictions)")
        estimator = ReplayEstimator.from_capture(capture, delay_s=args.estimator_delay)
    else:
        if args.sam3d_checkpoint is None:
            raise ValueError("--estimator sam3d needs --sam3d-checkpoint (and --sam3d-mhr)")
        estimator = Sam3dBodyEstimator.from_package(args.sam3d_checkpoint, args.sam3d_mhr,
                                                    {c.name: c.K for c in rig}, device=args.device)
    pipeline = _pipeline(rig, topology, args)
    filt = None if args.no_filter else BodyFilterParams(
        position=OneEuroParams(args.filter_min_cutoff, args.filter_beta),
        rotation=OneEuroParams(args.filter_min_cutoff, args.filter_beta / 2))
    config = RuntimeConfig(tolerance_s=args.tolerance, stale_after_s=args.stale_after, hold_s=args.hold, filter=filt)
    endpoint = args.publish or default_endpoint(args.protocol)
    step_limit = StepLimit(args.max_step, math.radians(args.max_turn)) if args.max_step or args.max_turn else None
    pub = StreamPublisher(PoseBuffer(args.stale_after, args.hold), endpoint, rate_hz=args.rate, lag_s=args.lag,
                          protocol=args.protocol, camera_names=tuple(rig.names), person=args.person,
                          step_limit=step_limit, mode=args.mode, horizon_s=args.horizon)
    recorder = None
    if args.record is not None:
        from multiview.teleop.recorder import SessionRecorder

        recorder = SessionRecorder(tuple(rig.names), pipeline.body.kind, pipeline.body.fingerprint)
    runtime = TeleopRuntime(sources, estimator, pipeline_fuse(pipeline), pub, config, on_sample=recorder,
                            cam_from_world={c.name: c.R for c in rig})
    desc = (f"{len(sources)} cameras {rig.names} from {args.source}, estimator {estimator_name}, "
            f"{args.protocol} at {args.rate:g} Hz on {pub.endpoint} "
            + (f"(predicting up to {args.horizon * 1e3:.0f} ms ahead{', sending fresh frames at once' if pub.send_on_fresh else ''})"
               if args.mode == "predict" else f"(interpolating, lag {'auto' if args.lag is None else f'{args.lag * 1e3:.0f} ms'})"))
    return TeleopSetup(runtime, rig, desc, workdir, recorder)


def _lag(text: str) -> float | None:
    if text == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds or 'auto', got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"lag must be >= 0, got {value}")
    return value


def _run(args: argparse.Namespace) -> int:
    for name, v in (("--rate", args.rate), ("--speed", args.speed)):
        if v <= 0:
            raise ValueError(f"{name} must be > 0, got {v}")
    if args.lag is not None and args.mode != "interpolate":
        raise ValueError("--lag sets the interpolating mode's lag: add --mode interpolate (the default, predict, "
                         "sends the newest pose carried forward to the send time)")
    if not 0 <= args.horizon <= 1:
        raise ValueError(f"--horizon must be in [0, 1] s, got {args.horizon}")
    for name, v in (("--max-step", args.max_step), ("--max-turn", args.max_turn)):
        if v < 0:
            raise ValueError(f"{name} must be >= 0 (0: no bound), got {v}")
    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    logging.basicConfig(level=logging.WARNING, format="mvfuse teleop: %(message)s")
    if args.protocol in SONIC_PROTOCOLS and args.rate != 50:
        # SONIC's own PICO streamer sends one frame_index per 50 Hz policy step.
        print(f"mvfuse teleop: warning: SONIC's streamers send 50 Hz frames (its policy rate); at --rate "
              f"{args.rate:g} the robot may replay the motion at another speed", file=sys.stderr)
    setup = build_runtime(args)
    print(f"mvfuse teleop: {setup.description}", file=sys.stderr)
    live = (lambda stats: print(f"[stats] {stats.live_line()}", file=sys.stderr, flush=True)) if args.stats else None
    summary = setup.runtime.run(args.duration, on_second=live)
    out = args.stats_out or ("teleop_stats.json" if args.stats else None)
    if out is not None:
        out = Path(out)
        setup.runtime.stats.save(out, out.with_suffix(".png"))
        print(f"mvfuse teleop: stats saved to {out} and {out.with_suffix('.png')}", file=sys.stderr)
    if setup.recorder is not None:
        path = setup.recorder.save(args.record)
        print(f"mvfuse teleop: recorded {len(setup.recorder)} fused frames to {path} (mvfuse view / export read it)",
              file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        c = summary["counters"]
        print(f"mvfuse teleop: {'interrupted; ' if summary['interrupted'] else ''}fused {c.get('fused_frames', 0)} "
              f"frame sets, published {c.get('published', 0)} messages; faults {summary['faults'] or 'none'}",
              file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(
        sub, "teleop", "fuse live cameras and stream the bodies at a fixed rate over ZMQ",
        "mvfuse teleop --source synthetic:20 --publish tcp://127.0.0.1:5556 --stats   "
        "(then: mvfuse listen tcp://127.0.0.1:5556; for a SONIC robot: mvfuse teleop --source synthetic:20 "
        "--protocol sonic-v3, then mvfuse listen --protocol sonic)")
    p.add_argument("--rig", help="rig file (any format `mvfuse rig formats` lists); default: the capture's rig")
    p.add_argument("--source", required=True,
                   help="replay:DIR (a capture, at its real pace) | camera:0,1 (device indices or RTSP URLs) | "
                        "video:A.mp4,B.mp4 | realsense:SERIAL0,SERIAL1 | synthetic[:SECONDS] (a simulated "
                        "two-camera capture, stand-in body, replayed); cameras in rig order")
    p.add_argument("--estimator", choices=ESTIMATORS, default=None,
                   help="replay: the capture's recorded predictions; sam3d: SAM 3D Body on the images; "
                        "synthetic: the simulator's SAM 3D Body-like predictions (with --source synthetic) "
                        "(default: replay for replay and synthetic sources, else sam3d)")
    p.add_argument("--publish", default=None,
                   help=f"ZMQ endpoint to bind (default {DEFAULT_ENDPOINT}; with a sonic protocol "
                        f"{SONIC_DEFAULT_ENDPOINT}, SONIC's deployment default port, topic 'pose'; "
                        "tcp://0.0.0.0:5556 to reach a robot on the network)")
    p.add_argument("--protocol", choices=PROTOCOLS, default="mvfuse",
                   help="mvfuse (docs/stream_schema.md, everything the fusion knows); sonic-v3 (GR00T-WholeBodyControl "
                        "SONIC's own protocol, for the released SONIC policy and its SMPL encoder); sonic-v2 (SONIC's "
                        "SMPL-only protocol, for custom policies). One version per run, nothing sent while nobody is "
                        "tracked")
    p.add_argument("--person", type=int, default=None, help="sonic-v2/v3: the person id to send (default: lowest id)")
    p.add_argument("--rate", type=float, default=50.0, help="publish rate in Hz, independent of the cameras (default 50)")
    p.add_argument("--mode", choices=MODES, default="predict",
                   help="predict (default): the newest fused pose carried forward to the send time at constant "
                        "velocity (at most --horizon), and, for the mvfuse protocol, a fresh fused frame sent at once; "
                        "interpolate: the pose --lag in the past, between two fused frames (smoother, older). "
                        "docs/stream_schema.md compares them. E.g. mvfuse teleop --source synthetic:20 --mode interpolate")
    p.add_argument("--horizon", type=float, default=0.1, metavar="SECONDS",
                   help="predict mode: the longest prediction past the newest fused frame; later ticks hold that "
                        "prediction (default 0.1; e.g. --horizon 0.06 for a fast estimator)")
    p.add_argument("--lag", type=_lag, default=None, metavar="SECONDS|auto",
                   help="interpolate mode: how far the stream trails capture, to interpolate between fused frames; "
                        "default auto: the recent pipeline delay (90th percentile) plus one frame period, adapted slowly")
    p.add_argument("--duration", type=float, default=None, help="seconds to run (default: until Ctrl-C or the replay ends)")
    p.add_argument("--stats", action="store_true", help="print per-stage latency and counters every second")
    p.add_argument("--stats-out", default=None,
                   help="save stats at exit to this JSON (+ .png histogram); default teleop_stats.json with --stats")
    p.add_argument("--json", action="store_true", help="print the run's summary as one JSON object at exit")
    p.add_argument("--record", default=None,
                   help="write the fused, filtered frames to this result .npz at exit (mvfuse view / export read it)")
    g = p.add_argument_group("timing and faults")
    g.add_argument("--tolerance", type=float, default=0.012, help="max timestamp difference within a frame set, s")
    g.add_argument("--stale-after", type=float, default=0.15, help="mark held poses stale after this many s")
    g.add_argument("--hold", type=float, default=0.5, help="report no person after this many s without a fused frame")
    g.add_argument("--max-step", type=float, default=0.05, metavar="METRES",
                   help="the most the published root or any joint moves per tick (default 0.05: 2.5 m/s at 50 Hz); a "
                        "farther new estimate (a view dropping in or out, a single-view fallback) is blended toward "
                        "and flagged 'blending'; 0: no bound. E.g. mvfuse teleop --source synthetic:20 --max-step 0.03")
    g.add_argument("--max-turn", type=float, default=10.0, metavar="DEGREES",
                   help="the most the published root orientation turns per tick (default 10; e.g. --max-turn 20 for "
                        "fast spins); 0: no bound")
    g = p.add_argument_group("live filter (One Euro)")
    g.add_argument("--no-filter", action="store_true", help="stream the fused poses unfiltered")
    g.add_argument("--filter-min-cutoff", type=float, default=2.0, help="Hz at rest (default 2)")
    g.add_argument("--filter-beta", type=float, default=4.0, help="cutoff increase per m/s (default 4)")
    g = p.add_argument_group("fusion model")
    g.add_argument("--model", default="default", help="fusion weights (default: shipped weights for the stand-in body)")
    add_runtime_argument(g)
    g.add_argument("--body", default=None, help="body model file the weights were trained for (default: stand-in)")
    g.add_argument("--mhr-mapping", default=None,
                   help="MHR -> body map for a body other than the stand-in (mhr2smpl_mapping.npz for SMPL; default: "
                        "in $MVFUSE_MHR_ASSETS, else the shipped MHR -> stand-in map)")
    g.add_argument("--mhr-mesh", default=None, help="mhr_face_mask.ply, for MHR predictions (default: in $MVFUSE_MHR_ASSETS)")
    g = p.add_argument_group("replay source")
    g.add_argument("--speed", type=float, default=1.0, help="replay speed factor (default 1: real pace)")
    g.add_argument("--loop", action="store_true", help="start the recording over at its end")
    g.add_argument("--jitter", type=float, default=0.0, help="inject up to this many s of delivery jitter per frame")
    g.add_argument("--drop", type=float, default=0.0, help="inject frame drops with this probability")
    g.add_argument("--seed", type=int, default=0, help="seed of injected jitter and drops (and of --source synthetic)")
    g.add_argument("--estimator-delay", type=float, default=0.0,
                   help="replay estimator: seconds each call takes, to rehearse a real estimator's latency")
    g = p.add_argument_group("SAM 3D Body estimator")
    g.add_argument("--sam3d-checkpoint", default=None, help="SAM 3D Body checkpoint file")
    g.add_argument("--sam3d-mhr", default=None, help="the MHR model file SAM 3D Body loads (its mhr_path, e.g. mhr_model.pt)")
    g.add_argument("--device", default=None, help="torch device for SAM 3D Body (default: cuda if available)")
    p.set_defaults(func=_run)
