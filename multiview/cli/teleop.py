"""``mvfuse teleop``: live two-camera fusion streamed at a fixed rate over ZMQ."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from multiview.cli import add_runtime_argument, add_subcommand
from multiview.teleop.publisher import (
    DEFAULT_ENDPOINT,
    MODES,
    PROTOCOLS,
    SONIC_DEFAULT_ENDPOINT,
    SONIC_PROTOCOLS,
)

ESTIMATORS = ("replay", "sam3d", "synthetic")  # the built-in names of multiview.teleop.registry.ESTIMATORS


def rig_output_path(args: argparse.Namespace) -> Path:
    """Where ``--rig auto`` writes the calibrated rig: beside the stats, ``STATS_STEM.rig.toml``."""
    stats = Path(args.stats_out or "teleop_stats.json")
    return stats.with_name(stats.stem + ".rig.toml")


def config_from_args(args: argparse.Namespace):  # noqa: ANN201 - multiview.teleop.config.TeleopConfig
    """The typed :class:`~multiview.teleop.config.TeleopConfig` of the parsed ``mvfuse teleop`` options."""
    from dataclasses import replace

    from multiview.teleop.config import (
        AutoRig,
        EstimatorConfig,
        FusionConfig,
        PublishConfig,
        SourceConfig,
        TeleopConfig,
        parse_rig_spec,
    )
    from multiview.teleop.filters import BodyFilterParams, OneEuroParams
    from multiview.teleop.runtime import RuntimeConfig
    from multiview.teleop.sources import parse_source_spec

    parse_source_spec(args.source)  # a clear error for a malformed spec before anything is loaded
    rig = parse_rig_spec(args.rig)
    if isinstance(rig, AutoRig):
        rig = replace(rig, height_m=args.height, intrinsics=args.intrinsics, output=rig_output_path(args))
    elif args.height is not None or args.intrinsics is not None:
        raise ValueError("--height and --intrinsics are for --rig auto[:SECONDS] (a rig file holds both)")
    filt = None if args.no_filter else BodyFilterParams(
        position=OneEuroParams(args.filter_min_cutoff, args.filter_beta),
        rotation=OneEuroParams(args.filter_min_cutoff, args.filter_beta / 2))
    return TeleopConfig(
        source=SourceConfig(args.source, speed=args.speed, loop=args.loop, jitter_s=args.jitter,
                            drop_prob=args.drop, seed=args.seed),
        rig=rig,
        estimator=EstimatorConfig(args.estimator, args.estimator_delay, args.sam3d_checkpoint, args.sam3d_mhr,
                                  args.device),
        fusion=FusionConfig(runtime=args.runtime, model=args.model, body=args.body, mhr_mapping=args.mhr_mapping,
                            mhr_mesh=args.mhr_mesh),
        publish=PublishConfig(args.publish, args.protocol, args.rate, args.lag, args.person, mode=args.mode,
                              horizon_s=args.horizon, max_step_m=args.max_step, max_turn_deg=args.max_turn,
                              max_joint_step_m=args.max_joint_step),
        runtime=RuntimeConfig(tolerance_s=args.tolerance, stale_after_s=args.stale_after, hold_s=args.hold,
                              filter=filt),
        record=args.record is not None,
    )


def _calibrated(cal) -> None:  # noqa: ANN001 - multiview.teleop.autorig.CalibratedRig
    r = cal.result
    rms = ", ".join(f"{n} {e:.2f} px" for n, e in r.camera_rms_px.items())
    print(f"mvfuse teleop: rig calibrated from the person in {cal.seconds:.1f} s ({cal.frame_sets} frame sets, "
          f"scale from {r.scale_source}, "
          f"up from the {r.up_source}; reprojection RMS {rms}); fusing with it now"
          + (f"; saved to {cal.path} (mvfuse view --rig {cal.path})" if cal.path else ""), file=sys.stderr, flush=True)


def _bound(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number (0: no bound), got {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 (0: no bound), got {text!r}")
    return value


def add_step_limit_arguments(g: argparse._ActionsContainer) -> None:
    """``--max-step``, ``--max-turn``, ``--max-joint-step``: the publisher's per-tick bound
    (:class:`~multiview.teleop.motion.StepLimit`; shared with ``mvfuse bench publish``)."""
    from multiview.teleop.motion import StepLimit

    d = StepLimit()
    g.add_argument("--max-step", type=_bound, default=d.max_step_m, metavar="METRES",
                   help=f"the most the published root (pelvis) moves per tick (default {d.max_step_m:g}: "
                        f"{d.max_step_m * 50:g} m/s at 50 Hz); a "
                        "farther new estimate (a view dropping in or out, a single-view fallback) is blended toward "
                        "and flagged 'blending'; 0: no bound. E.g. mvfuse teleop --source synthetic:20 --max-step 0.03")
    g.add_argument("--max-turn", type=_bound, default=d.max_turn_deg, metavar="DEGREES",
                   help=f"the most the published root orientation turns per tick (default "
                        f"{d.max_turn_deg:g}; e.g. --max-turn 20 for "
                        "fast spins); 0: no bound")
    g.add_argument("--max-joint-step", type=_bound, default=d.max_joint_step_m, metavar="METRES",
                   help=f"the most any joint moves per tick relative to the root, in the root's frame (the pose; "
                        f"default {d.max_joint_step_m:g}: above what the fused pose's noise moves a joint in an interpolated "
                        "tick, so a view change's limb jump is spread over ticks); independent of --max-step and --max-turn; 0: no bound. "
                        "E.g. mvfuse teleop --source synthetic:20 --max-joint-step 0.15")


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
    if args.duration is not None and args.duration <= 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    logging.basicConfig(level=logging.WARNING, format="mvfuse teleop: %(message)s")
    if args.protocol in SONIC_PROTOCOLS and args.rate != 50:
        # SONIC's own PICO streamer sends one frame_index per 50 Hz policy step.
        print(f"mvfuse teleop: warning: SONIC's streamers send 50 Hz frames (its policy rate); at --rate "
              f"{args.rate:g} the robot may replay the motion at another speed", file=sys.stderr)
    from multiview.teleop.assembly import build_teleop

    setup = build_teleop(config_from_args(args), on_calibrated=_calibrated)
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
    live = setup.live_calibration
    if live is not None:
        cal = live.done
        summary["rig_auto"] = None if cal is None else {
            "path": None if cal.path is None else str(cal.path), "fused": live.calibrated is not None,
            "frame_sets": cal.frame_sets, "calibration_s": cal.seconds, **cal.result.as_dict(),
            "split_half_check": None if live.check is None else live.check.as_dict()}
        if cal is None:
            print("mvfuse teleop: --rig auto: the run ended before the rig was calibrated (all bodies were "
                  "single-view); see the faults for why", file=sys.stderr)
        elif live.calibrated is None:
            print(f"mvfuse teleop: --rig auto: the rig was calibrated ({cal.path or 'not saved'}) as the run "
                  "ended, before any frame was fused with it", file=sys.stderr)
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
        "--protocol sonic-v3, then mvfuse listen --protocol sonic)\n"
        "  mvfuse teleop --source synthetic:20 --rig auto:10 --stats   (no rig file: the cameras calibrated from "
        "the person in the first 10 s, written to teleop_stats.rig.toml)")
    p.add_argument("--rig", metavar="RIG|auto[:SECONDS]",
                   help="rig file (any format `mvfuse rig formats` lists; default: the capture's rig), or auto[:SECONDS]: "
                        "calibrate the cameras from the person in the first SECONDS (default 10) of predictions, "
                        "publishing camera 0's bodies flagged single_view until then; the rig is saved beside the "
                        "stats (STATS_STEM.rig.toml, default teleop_stats.rig.toml)")
    p.add_argument("--height", type=float, default=None, metavar="METRES",
                   help="--rig auto: the person's standing height, for the scale (default: the predictions' depth)")
    p.add_argument("--intrinsics", default=None, metavar="RIG",
                   help="--rig auto: a rig file with the cameras' intrinsics (poses ignored; default: the "
                        "predictions' focal length and the image centre)")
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
    add_step_limit_arguments(g)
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
