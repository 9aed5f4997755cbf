"""``mvfuse bench calib``: rig calibration of synthetic board observations, solvers side by side.

A ring of cameras sees a ChArUco board in ``frames`` random poses (0.3 px corner noise,
partial occlusion); the whole ``calibrate_rig`` (PnP, pairwise averaging, spanning tree,
bundle adjustment with outlier pass) is timed, and its bundle adjustment separately, for the
package's sparse Levenberg-Marquardt and for scipy's ``least_squares`` (trust region + LSMR)
on the same observations. Accuracy against the known truth is reported next to the time.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import scipy

from calib.board import parse_board
from calib.extrinsics import calibrate_rig, rotation_angle_deg
from calib.simulate import observe, random_board_poses, ring_rig
from multiview.cli import add_subcommand


def run(cameras: int = 4, frames: int = 100, board: str = "charuco:7x9:0.08:0.06:DICT_6X6_250",
        noise_px: float = 0.3, repeats: int = 3, seed: int = 0) -> dict[str, object]:
    """Median wall time (s) of ``calibrate_rig`` per solver (``repeats`` runs for "lm", one for the
    slower "trf"), its bundle adjustment share, and the error against the truth."""
    rng = np.random.default_rng(seed)
    truth = ring_rig(cameras, spread_deg=180.0 if cameras <= 4 else 360.0, rng=rng)
    b = parse_board(board)
    obs = observe(truth, b, random_board_poses(truth, b, frames, rng), noise_px, rng)
    n_corners = int(sum(len(d) for dets in obs.values() for d in dets))
    results = []
    for solver in ("lm", "trf"):
        totals, bas = [], []
        for _ in range(repeats if solver == "lm" else 1):  # trf takes ~50x longer: one run
            t0 = time.perf_counter()
            res = calibrate_rig(list(truth), obs, solver=solver)
            totals.append(time.perf_counter() - t0)
            bas.append(res.ba_seconds)
        ref = truth[res.reference]
        rot = max(rotation_angle_deg(c.R.T @ (truth[c.name].R @ ref.R.T)) for c in res.rig)
        centre = max(float(np.linalg.norm(ref.to_cam(truth[c.name].center) - c.center)) for c in res.rig)
        results.append({"solver": solver, "package_path": solver == "lm",
                        "calibrate_rig_s": round(float(np.median(totals)), 4),
                        "bundle_adjustment_s": round(float(np.median(bas)), 4),
                        "iterations": res.ba_iterations, "rms_px": round(res.rms_px, 4),
                        "max_rotation_error_deg": round(rot, 4), "max_centre_error_mm": round(1e3 * centre, 3)})
    return {"benchmark": "calib", "cameras": cameras, "frames": frames, "board": board, "noise_px": noise_px,
            "corners_observed": n_corners, "repeats": repeats, "numpy": np.__version__, "scipy": scipy.__version__,
            "cpu": platform.processor() or platform.machine(), "results": results}


def _table(report: dict[str, object]) -> str:
    lines = [f"calib: {report['cameras']} cameras x {report['frames']} frames, {report['corners_observed']} corners "
             f"observed, {report['noise_px']} px noise ({report['board']})",
             f"{'solver':6} {'total s':>8} {'BA s':>8} {'iters':>6} {'RMS px':>7} {'rot deg':>8} {'centre mm':>9}"]
    for r in report["results"]:  # type: ignore[union-attr]
        mark = "  <- package" if r["package_path"] else ""
        lines.append(f"{r['solver']:6} {r['calibrate_rig_s']:8.3f} {r['bundle_adjustment_s']:8.3f} {r['iterations']:6d} "
                     f"{r['rms_px']:7.3f} {r['max_rotation_error_deg']:8.4f} {r['max_centre_error_mm']:9.3f}{mark}")
    return "\n".join(lines)


def _main(args: argparse.Namespace) -> int:
    report = run(args.cameras, args.frames, args.board, args.noise_px, args.repeats)
    print(json.dumps(report, indent=2) if args.json else _table(report))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "calib", "rig calibration (PnP + graph + bundle adjustment) on synthetic observations",
                       "mvfuse bench calib --cameras 4 --frames 100 --json")
    p.add_argument("--cameras", type=int, default=4, help="cameras in the synthetic rig (default 4)")
    p.add_argument("--frames", type=int, default=100, help="board poses (default 100)")
    p.add_argument("--board", default="charuco:7x9:0.08:0.06:DICT_6X6_250", help="board spec")
    p.add_argument("--noise-px", type=float, default=0.3, help="corner noise per axis, pixels (default 0.3)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per solver (median reported)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_main)
