"""``mvfuse synth capture``: write a synthetic capture with its ground truth."""

from __future__ import annotations

import argparse
import json

from multiview.cli import add_subcommand


def _offset(text: str) -> tuple[int, float]:
    try:
        cam, secs = text.split("=")
        return int(cam.removeprefix("cam")), float(secs)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected CAM=SECONDS (e.g. cam1=0.1), got '{text}'") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "synth", "synthesise data with known truth", "mvfuse synth capture -o demo/synth2 --cameras 2")
    ssub = p.add_subparsers(dest="synth_command", metavar="WHAT")
    c = ssub.add_parser(
        "capture", help="a multi-camera capture of the stand-in body with SAM 3D Body-like errors and its truth",
        description="Write a capture in the capture format (docs/capture_format.md) with its ground truth in "
                    "ground_truth/truth.npz (a result file of the true motion; see docs/reconstruction.md).",
        epilog="examples:\n  mvfuse synth capture -o demo/synth4 --cameras 4 --people 2 --frames 120 --seed 3\n"
               "  mvfuse synth capture -o walk_capture --cameras 2 --motion walk_poses.npz\n"
               "  mvfuse synth capture -o demo/synth4 --force --seed 4   # replace an earlier capture",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument("-o", "--out", required=True, help="capture directory to write (new or empty; see --force)")
    c.add_argument("--force", action="store_true", help="empty OUT first when it exists and is not empty")
    c.add_argument("--cameras", type=int, default=2, help="number of cameras, 1-8 (default 2)")
    c.add_argument("--people", type=int, default=1, help="number of people (default 1)")
    c.add_argument("--frames", type=int, help="frames (default 90; with --motion, the file's)")
    c.add_argument("--fps", type=float, help="frame rate (default 30; with --motion, the file's)")
    c.add_argument("--motion", metavar="FILE",
                   help="an imported motion file (mvfuse motion import) that person 0 plays, frame by frame, with "
                        "its translation and shape, instead of the procedural motion")
    c.add_argument("--error-correlation", type=float, default=0.0, metavar="SECONDS",
                   help="time constant of the monocular errors over the frames (default 0: independent per frame; "
                        "a real estimator's persist, e.g. 0.3 or 1)")
    c.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    c.add_argument("--scenario", choices=("spread", "crossing"), default="spread",
                   help="spread: people side by side; crossing: two people walk past each other")
    c.add_argument("--layout", choices=("per_frame", "per_person", "packed"), default="per_frame",
                   help="capture layout (default per_frame, as a recording is usually saved)")
    c.add_argument("--format", dest="file_format", choices=("pkl", "json", "npz"), default="pkl",
                   help="prediction files of the file layouts (default pkl, the estimator's list of dicts)")
    c.add_argument("--clock-offset", type=_offset, action="append", default=[], metavar="CAM=SECONDS",
                   help="camera clock ahead of the true time by SECONDS (repeatable)")
    c.add_argument("--drop", type=float, default=0.0, help="probability of a dropped frame per camera (default 0)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=run, _parser=c)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from fusion_model.synth.errors import DEFAULT_ERRORS
    from multiview.synth_capture import SynthCaptureConfig, clear_out_dir, synth_capture

    if not args.error_correlation >= 0:
        raise ValueError(f"--error-correlation must be >= 0 seconds, got {args.error_correlation}")
    clear_out_dir(args.out, force=args.force)  # before the work: a refusal costs nothing
    frames, fps = args.frames, args.fps
    if args.motion is not None and (frames is None or fps is None):
        from fusion_model.motion import load_motion_clip

        clip = load_motion_clip(args.motion)
        frames = clip.num_frames if frames is None else frames
        fps = clip.fps if fps is None else fps
    cfg = SynthCaptureConfig(cameras=args.cameras, people=args.people, frames=90 if frames is None else frames,
                             fps=30.0 if fps is None else fps, seed=args.seed, scenario=args.scenario,
                             layout=args.layout, file_format=args.file_format,
                             clock_offsets=dict(args.clock_offset), drop_prob=args.drop, motion=args.motion,
                             errors=replace(DEFAULT_ERRORS, correlation_s=args.error_correlation))
    sc = synth_capture(args.out, cfg, progress=not args.json)
    info = {"capture": str(sc.root), "rig": str(sc.root / "rig.toml"), "truth": str(sc.root / "ground_truth/truth.npz"),
            "cameras": sc.rig.names, "people": cfg.people, "frames": cfg.frames, "body_model": sc.truth.body_model}
    if args.json:
        print(json.dumps(info))
    else:
        motion = f", person 0 plays {cfg.motion}" if cfg.motion else ""
        print(f"wrote capture {info['capture']} ({len(sc.rig)} cameras, {cfg.people} people, {cfg.frames} frames, "
              f"stand-in body{motion})\n  rig   {info['rig']}\n  truth {info['truth']}")
    return 0
