"""``mvfuse bench reconstruct``: offline reconstruction throughput and peak memory.

On a synthetic 2-camera, 1-person capture (3,000 frames by default, packed layout, the
stand-in body), measured side by side in one process:

* ``in_memory``: the capture read fully first (``mmap=False``), then the fusion stage
  timed alone: frames per second of reconstruct excluding file reading;
* ``streamed``: the same capture memory-mapped, chunks read as they are fused (what a long
  recording does), with its fusion-stage rate and peak memory;
* the stages around them: opening the capture and estimating clock offsets, and tracking +
  smoothing + writing the result;
* ``FusionModel.fuse`` alone on batches of the same shape: the network + body-model floor
  under the pipeline.

Peak memory is the process's resident set size sampled every 5 ms during the fusion stage,
reported as the peak and as the increase over the resident size before that stage (the
capture is synthesised in a child process, so it does not count).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import torch

from multiview.cli import add_subcommand


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class _PeakRSS:
    """Samples the resident set size in a thread while the block runs (Linux ``/proc``)."""

    def __enter__(self) -> "_PeakRSS":
        self.start = self.peak = _rss_mb()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, _rss_mb())

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join()
        self.peak = max(self.peak, _rss_mb())


def _stage(capture: Path, out: Path, model: str, mmap: bool, chunk: int) -> dict[str, float]:
    from multiview.reconstruct import ReconstructConfig, Reconstruction

    t0 = time.perf_counter()
    rec = Reconstruction(capture, out, model=model, mmap=mmap, config=ReconstructConfig(chunk_frames=chunk))
    opened = time.perf_counter() - t0
    with _PeakRSS() as mem:
        _, fuse_s, frames = rec.run(progress=False)
    t1 = time.perf_counter()
    result, _ = rec.finish()
    finish_s = time.perf_counter() - t1
    return {"frames": frames, "open_and_sync_s": round(opened, 3), "fuse_s": round(fuse_s, 3),
            "fuse_frames_per_s": round(frames / fuse_s, 1), "track_smooth_write_s": round(finish_s, 3),
            "peak_rss_mb": round(mem.peak, 1), "rss_increase_mb": round(mem.peak - mem.start, 1),
            "people": result.num_people, "_rec": rec}


def _network_floor(rec, frames: int, chunk: int) -> float:
    """Frames per second of ``FusionModel.fuse`` alone on the same batches (2 views, the subsample)."""
    fusion = rec.models.fusion
    C, n = len(rec.rig), fusion.num_points
    pts = torch.randn(chunk, C, n, 3) * 0.3 + torch.tensor([0.0, 0.0, 3.0])
    R = torch.as_tensor(rec.rig.R_cam_from_world, dtype=fusion.body.dtype)
    t = torch.as_tensor(rec.rig.t_cam_from_world, dtype=fusion.body.dtype)
    mask = torch.ones(chunk, C, dtype=torch.bool)
    with torch.no_grad():
        fusion.fuse(pts, R, t, mask)
        t0 = time.perf_counter()
        for _ in range(max(1, frames // chunk)):
            fusion.fuse(pts, R, t, mask)
    return max(1, frames // chunk) * chunk / (time.perf_counter() - t0)


def run(args: argparse.Namespace) -> dict[str, object]:
    tmp = Path(tempfile.mkdtemp(prefix="mvfuse-bench-reconstruct-"))
    try:
        capture = Path(args.capture) if args.capture else tmp / "capture"
        synth_s = None
        if not args.capture:
            # In a child process, so that this one's peak memory is the reconstruction's own.
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "multiview", "synth", "capture", "-o", str(capture), "--cameras", "2",
                            "--people", "1", "--frames", str(args.frames), "--seed", "0", "--layout", "packed",
                            "--json"], check=True, stdout=subprocess.DEVNULL)
            synth_s = round(time.perf_counter() - t0, 1)
        torch.set_num_threads(args.threads or os.cpu_count() or 1)
        streamed = _stage(capture, tmp / "streamed.npz", args.model, True, args.chunk_frames)
        in_memory = _stage(capture, tmp / "in_memory.npz", args.model, False, args.chunk_frames)
        floor = _network_floor(in_memory.pop("_rec"), in_memory["frames"], args.chunk_frames)
        streamed.pop("_rec")
        return {
            "benchmark": "reconstruct", "cameras": 2, "people": 1, "frames": in_memory["frames"],
            "chunk_frames": args.chunk_frames, "torch_threads": torch.get_num_threads(),
            "in_memory": in_memory, "streamed": streamed, "synthesis_s": synth_s,
            "fusion_model_alone_frames_per_s": round(floor, 1),
            "target_frames_per_s": 1000, "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _main(args: argparse.Namespace) -> int:
    out = run(args)
    if args.json:
        print(json.dumps(out))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"reconstruct: {out['frames']} frames, 2 cameras, 1 person, {out['torch_threads']} threads")
    for col in ("stage", "in memory", "streamed (mmap)"):
        t.add_column(col, justify="right")
    for key in ("fuse_frames_per_s", "fuse_s", "open_and_sync_s", "track_smooth_write_s", "peak_rss_mb", "rss_increase_mb"):
        t.add_row(key.replace("_", " "), str(out["in_memory"][key]), str(out["streamed"][key]))
    Console().print(t)
    print(f"FusionModel.fuse alone on the same batches: {out['fusion_model_alone_frames_per_s']} frames/s "
          f"(target for reconstruct: {out['target_frames_per_s']})")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "reconstruct", "offline reconstruction: frames per second and peak memory",
                       "mvfuse bench reconstruct --json")
    p.add_argument("--frames", type=int, default=3000, help="frames of the synthetic capture (default 3000)")
    p.add_argument("--capture", help="time this capture instead of a synthetic one")
    p.add_argument("--model", default="default", help="fusion weights (default: the shipped ones)")
    p.add_argument("--chunk-frames", type=int, default=512, help="frames per chunk (default 512)")
    p.add_argument("--threads", type=int, help="torch threads (default: all cores)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_main)
