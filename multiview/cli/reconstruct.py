"""``mvfuse reconstruct``: a recorded capture in, a world-frame result file out."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from multiview.cli import add_subcommand


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(
        sub, "reconstruct", "reconstruct world-frame SMPL-format motion from a recorded multi-camera capture",
        "mvfuse reconstruct demo/capture -o demo/result.npz --json",
    )
    p.add_argument("captures", nargs="+", metavar="DIR", help="capture directory (several: -o is a folder)")
    p.add_argument("-o", "--out", required=True, help="result .npz (or a folder when several captures are given)")
    p.add_argument("--rig", help="rig file overriding the capture's (any format 'mvfuse rig convert' reads)")
    p.add_argument("--body", help="body model file (default: the one the weights were trained for, the stand-in)")
    p.add_argument("--model", default="default", help="fusion weights: 'default' (shipped) or a checkpoint folder/file")
    p.add_argument("--mhr-mapping", help="MHR captures with a body other than the stand-in: its MHR map "
                   "(mhr2smpl_mapping.npz from the public MHR repository for SMPL); default: the shipped MHR -> stand-in map")
    p.add_argument("--mhr-mesh", help="MHR captures: mhr_face_mask.ply from the public MHR repository")
    p.add_argument("--sync", choices=("auto", "timestamps"), default="auto",
                   help="auto: estimate per-camera clock offsets from the data (default); timestamps: trust them")
    p.add_argument("--fps", type=float, help="timeline rate (default: the slowest camera's)")
    p.add_argument("--smooth", type=float, default=0.25, metavar="SECONDS",
                   help="temporal smoothing window in seconds (0: none; default 0.25)")
    p.add_argument("--max-gap", type=int, default=5, metavar="FRAMES", help="fill gaps up to this many frames (default 5)")
    p.add_argument("--min-track", type=float, default=0.5, metavar="SECONDS",
                   help="a track shorter than this is no person: merged into the track it continues, or dropped "
                        "and reported (default 0.5; at most half the recording)")
    p.add_argument("--chunk-frames", type=int, default=512, help="frames per resumable chunk (default 512)")
    p.add_argument("--workers", type=int, default=1, help="local processes fusing chunks (or captures) in parallel")
    p.add_argument("--keep-chunks", action="store_true", help="keep the chunk folder <out>.work after success")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace):
    from multiview.reconstruct import ReconstructConfig

    return ReconstructConfig(chunk_frames=args.chunk_frames, fps=args.fps, sync=args.sync,
                             smooth_window_s=args.smooth, max_gap=args.max_gap, min_track_s=args.min_track)


def print_summary(summary: dict, title: str = "reconstruction") -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title=title, show_header=False)
    for key in ("result", "frames", "people", "cameras", "fps", "offsets_s", "valid_person_frames",
                "single_view_person_frames", "filled_person_frames", "chunks", "chunks_reused",
                "fused_frames_per_s"):
        v = summary.get(key)
        if isinstance(v, dict):
            v = ", ".join(f"{k} {x * 1e3:+.1f} ms" for k, x in v.items())
            key = "clock_offsets"
        elif isinstance(v, list):
            v = ", ".join(map(str, v))
        elif isinstance(v, float):
            v = f"{v:.3f}".rstrip("0").rstrip(".")
        table.add_row(key.replace("_", " "), str(v))
    console.print(table)
    for line in summary.get("problems", []):
        console.print(f"[yellow]problem:[/yellow] {line}", soft_wrap=True)
    if summary.get("result"):
        print(f"wrote {summary['result']}")  # plain: a path to copy, never wrapped by the table


def run(args: argparse.Namespace) -> int:
    from multiview.reconstruct import default_work_dir

    try:
        return _run(args)
    except KeyboardInterrupt:
        many = len(args.captures) > 1
        work = f"{args.out}/*.npz.work" if many else str(default_work_dir(args.out))
        print(f"interrupted: finished chunks are kept in {work}; rerun the same command to resume from them",
              file=sys.stderr)
        return 130


def _run(args: argparse.Namespace) -> int:
    from multiview.reconstruct import reconstruct, reconstruct_many

    cfg = _config(args)
    kw = dict(rig=args.rig, body=args.body, model=args.model, config=cfg, keep_work=args.keep_chunks,
              mhr_mapping=args.mhr_mapping, mhr_mesh=args.mhr_mesh)
    if len(args.captures) > 1:
        summaries = reconstruct_many(args.captures, args.out, workers=args.workers, **kw)
        if args.json:
            print(json.dumps(summaries))
        else:
            for s in summaries:
                print_summary(s, title=str(Path(s["result"]).name))
        return 0
    rep = reconstruct(args.captures[0], args.out, workers=args.workers, progress=not args.json, **kw)
    s = rep.summary()
    if args.json:
        print(json.dumps(s))
    else:
        print_summary(s)
    return 0
