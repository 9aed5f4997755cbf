"""``mvfuse reconstruct``: a recorded capture in, a world-frame result file out."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from multiview.cli import add_runtime_argument, add_subcommand


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(
        sub, "reconstruct", "reconstruct world-frame SMPL-format motion from a recorded multi-camera capture",
        "mvfuse reconstruct demo/capture -o demo/result.npz --json",
    )
    p.epilog += ("\n  mvfuse reconstruct demo/capture -o demo/result_ray.npz --executor ray --workers 2"
                 "   # chunks as tasks on a local Ray (pip install 'mvfuse[ray]')")
    p.add_argument("captures", nargs="+", metavar="DIR", help="capture directory (several: -o is a folder)")
    p.add_argument("-o", "--out", required=True, help="result .npz (or a folder when several captures are given)")
    p.add_argument("--rig", help="rig file overriding the capture's (any format 'mvfuse rig convert' reads)")
    p.add_argument("--body", help="body model file (default: the one the weights were trained for, the stand-in)")
    p.add_argument("--model", default="default", help="fusion weights: 'default' (shipped) or a checkpoint folder/file")
    add_runtime_argument(p)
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
    p.add_argument("--workers", type=int, help="local executor: processes fusing chunks (or captures) in parallel "
                   "(default 1); --executor ray: CPUs of the local Ray it starts (default all)")
    p.add_argument("--executor", default="local", metavar="local|ray|ray:ADDRESS",
                   help="local (default): this machine; ray: every capture's chunks as tasks on a local Ray started "
                        "for the run; ray:ADDRESS: on an existing cluster (ray:auto, ray://HEAD:10001). "
                        "Needs pip install 'mvfuse[ray]'")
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
    from multiview.reconstruct_ray import parse_executor

    executor, address = parse_executor(args.executor)
    cfg = _config(args)
    kw = dict(rig=args.rig, body=args.body, model=args.model, runtime=args.runtime, config=cfg, keep_work=args.keep_chunks,
              mhr_mapping=args.mhr_mapping, mhr_mesh=args.mhr_mesh)
    if executor == "ray":
        from multiview.reconstruct_ray import reconstruct_on_ray

        summaries = reconstruct_on_ray(args.captures, args.out, address=address, num_cpus=args.workers,
                                       progress=not args.json, **kw)
    elif len(args.captures) > 1:
        summaries = reconstruct_many(args.captures, args.out, workers=args.workers or 1, **kw)
    else:
        rep = reconstruct(args.captures[0], args.out, workers=args.workers or 1, progress=not args.json, **kw)
        summaries = [rep.summary()]
    failed = [s for s in summaries if s.get("error")]
    if args.json:
        print(json.dumps(summaries[0] if len(args.captures) == 1 else summaries))
    else:
        for s in summaries:
            if not s.get("error"):
                print_summary(s, title=str(Path(s["result"]).name) if len(summaries) > 1 else "reconstruction")
    for s in failed:
        print(f"mvfuse reconstruct: failed: {s['capture']}: {s['error']}", file=sys.stderr)
    return 1 if failed else 0
