"""``mvfuse eval``: the held-out benchmarks, procedural and real motion side by side (fusion vs the
monocular views, their plain mean, DLT triangulation, the single-view path, naive fusion, fitting)."""

from __future__ import annotations

import argparse
import json

from multiview.cli import add_runtime_argument, add_subcommand


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "eval", "score fusion weights on held-out procedural and real-motion benchmarks",
                       "mvfuse eval --views 2 --frames 256 --motion motions/*.npz   # after 'mvfuse motion import'")
    p.add_argument("--model", default="default", metavar="DIR",
                   help="checkpoint folder or NAME.safetensors (default: the shipped weights)")
    add_runtime_argument(p)
    p.add_argument("--body", default=None, metavar="FILE", help="body model the checkpoint needs (default: its stand-in)")
    p.add_argument("--views", type=int, default=2, help="cameras per frame (default 2)")
    p.add_argument("--frames", type=int, default=128, help="benchmark frames (default 128, well under a minute)")
    p.add_argument("--seed", type=int, default=0, help="benchmark seed (held out from training)")
    p.add_argument("--iterative-steps", type=int, default=300, help="Adam steps of the fitting baseline")
    p.add_argument("--errors", choices=("3dpw", "emdb"), default="3dpw",
                   help="monocular error level: SAM 3D Body's 3DPW-like (default) or EMDB-like")
    p.add_argument("--motion", nargs="+", default=[], metavar="NPZ",
                   help="real-motion clips (files written by 'mvfuse motion import'), scored beside the "
                        "procedural set: every frame in order, one random rig per clip")
    p.add_argument("--error-correlation", type=float, default=0.0, metavar="SECONDS",
                   help="time constant of the monocular errors over a clip's frames (default 0: independent per "
                        "frame; a real estimator's errors persist, e.g. 0.3 or 1): the real clips only, whose "
                        "frames are consecutive")
    p.add_argument("--motion-frames", type=int, default=None, metavar="N",
                   help="score at most the first N frames of each clip (quick runs)")
    p.add_argument("--refine", action="store_true", help="also score the fusion with the pose-prior refinement")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


_COLUMNS = [("MPJPE mm", "mpjpe_mm"), ("MPJPE p95 mm", "mpjpe_p95_mm"), ("PA-MPJPE mm", "pa_mpjpe_mm"),
            ("PVE mm", "pve_mm"), ("world mm", "world_mm"), ("root mm", "root_err_mm"), ("orient deg", "orient_err_deg"), ("jitter mm/f²", "jitter_mm"),
            ("ms/frame", "ms_per_frame")]


def _table(title: str, methods: dict):
    from rich.table import Table

    t = Table(title=title)
    t.add_column("method", no_wrap=True)
    for name, _ in _COLUMNS:
        # Unit on its own line and never narrower than the longest word: a narrow terminal wraps, not cuts.
        t.add_column(name.replace(" ", "\n"), justify="right", min_width=max(len(w) for w in name.split()))
    for method, m in methods.items():
        cells = []
        for _, k in _COLUMNS:
            v = m.get(k, float("nan"))
            cells.append("—" if v != v else (f"{v:.3f}" if k == "ms_per_frame" else f"{v:.1f}"))
        t.add_row(method, *cells)
    return t


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from functools import partial

    from calib.triangulate import dlt
    from fusion_model import load_fusion_model
    from fusion_model.evaluate import evaluate
    from fusion_model.graph_runtime import with_runtime
    from fusion_model.motion import load_motion_clip
    from fusion_model.synth.errors import DEFAULT_ERRORS, EMDB_LIKE_ERRORS
    from multiview.smoothing import smooth_track

    if args.views < 1 or args.frames < 1:
        raise ValueError(f"--views and --frames must be >= 1 (got {args.views}, {args.frames})")
    if not args.error_correlation >= 0:
        raise ValueError(f"--error-correlation must be >= 0 seconds, got {args.error_correlation}")
    model = with_runtime(load_fusion_model(args.model, body=args.body), args.runtime)
    clips = [load_motion_clip(p) for p in args.motion]
    for c, p in zip(clips, args.motion):
        if c.body_fingerprint is not None and c.body_fingerprint != model.body.fingerprint:
            raise ValueError(f"{p}: key 'body_fingerprint': the clip was fitted to body {c.body_fingerprint}, the "
                             f"model's body is {model.body.fingerprint}; import it again with that body")
    errors = replace(EMDB_LIKE_ERRORS if args.errors == "emdb" else DEFAULT_ERRORS, correlation_s=args.error_correlation)
    result = evaluate(model, views=args.views, frames=args.frames, seed=args.seed,
                      iterative_steps=args.iterative_steps, refine=args.refine, errors=errors, threads=args.threads,
                      motion=clips, triangulate=dlt, motion_frames=args.motion_frames,
                      smooth=partial(smooth_track, model.body))
    if args.json:
        print(json.dumps(result))
        return 0
    from rich.console import Console

    console = Console(width=max(Console().width, 130))
    console.print(_table(f"procedural set (held out): {args.views} views, {args.frames} frames, seed {args.seed} "
                         f"({args.errors}-like monocular errors)", result["methods"]))
    over_time = (f", errors persisting {args.error_correlation:g} s" if args.error_correlation
                 else ", errors independent per frame")
    for name, r in result.get("real", {}).items():
        console.print(_table(f"real motion '{name}': {r['frames']} frames at {r['fps']:g} fps, {args.views} views"
                             f"{over_time}", r["methods"]))
    if "real_mean" in result:
        rm = result["real_mean"]
        console.print(_table(f"real motion, mean over {len(result['real'])} clips", rm))
        f, naive, raw = rm["fusion"], rm["raw_naive_mean"], rm["single_view_raw"]
        fs = rm["fusion_smoothed"]
        console.print(f"real motion: fusion / raw naive mean = {f['mpjpe_mm'] / naive['mpjpe_mm']:.2f}, "
                      f"fusion / one raw camera = {f['mpjpe_mm'] / raw['mpjpe_mm']:.2f}; smoothed as reconstruct "
                      f"writes it: {fs['mpjpe_mm'] / naive['mpjpe_mm']:.2f} and {fs['mpjpe_mm'] / raw['mpjpe_mm']:.2f}")
    s, f = result["methods"]["single_view"], result["methods"]["fusion"]
    console.print(f"single view best-of-{args.views} (oracle) MPJPE {s['best_view_mpjpe_mm']:.1f} mm; "
                  f"fusion / mean single view = {f['mpjpe_mm'] / s['mpjpe_mm']:.2f}")
    if "weight_error_corr" in f:
        console.print(f"view weight vs view error correlation {f['weight_error_corr']:+.2f}; larger weight on the "
                      f"better view in {100 * f['better_view_weight_share']:.0f}% of frames")
    return 0
