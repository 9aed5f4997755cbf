"""Captures per minute of ``mvfuse reconstruct``: local executor vs a local Ray with 1 and 2 CPUs.

Synthesises ``--captures`` small packed captures (2 cameras, 1 person, ``--frames`` frames), then
reconstructs all of them, each run into a fresh folder (no resume), and prints wall times and
captures per minute, with and without starting Ray. Every run fuses with one torch thread per
worker, so the results are identical and the runs compare like with like.

Usage: OMP_NUM_THREADS=1 python benchmarks/reconstruct_ray_scaling.py --captures 6 --frames 300 --json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import torch

from multiview.reconstruct import ReconstructConfig, reconstruct_many
from multiview.reconstruct_ray import import_ray, reconstruct_on_ray
from multiview.synth_capture import SynthCaptureConfig, synth_capture


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=6)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--chunk-frames", type=int, default=128)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ray = import_ray()
    tmp = Path(tempfile.mkdtemp(prefix="mvfuse_ray_scaling_"))
    try:
        caps = [synth_capture(tmp / f"cap{i}", SynthCaptureConfig(frames=a.frames, seed=i, layout="packed"),
                              progress=False).root for i in range(a.captures)]
        cfg = ReconstructConfig(chunk_frames=a.chunk_frames)
        runs: dict[str, dict[str, float]] = {}

        def record(name: str, seconds: float, startup: float = 0.0) -> None:
            runs[name] = {"wall_s": round(seconds, 2), "ray_start_s": round(startup, 2),
                          "captures_per_min": round(60 * a.captures / seconds, 2),
                          "captures_per_min_after_start": round(60 * a.captures / (seconds - startup), 2)}

        t0 = time.perf_counter()
        reconstruct_many(caps, tmp / "local", config=cfg)
        record("local_1_process", time.perf_counter() - t0)
        for cpus in (1, 2):
            t0 = time.perf_counter()
            ray.init(address="local", num_cpus=cpus, include_dashboard=False, object_store_memory=128 * 2**20,
                     logging_level="warning")
            started = time.perf_counter() - t0
            reconstruct_on_ray(caps, tmp / f"ray{cpus}", config=cfg, progress=False)
            record(f"ray_{cpus}_cpu", time.perf_counter() - t0, started)
            ray.shutdown()
        out = {"captures": a.captures, "frames_per_capture": a.frames, "chunk_frames": a.chunk_frames,
               "cpu_count": os.cpu_count(), "load_avg_1min_at_end": round(os.getloadavg()[0], 2),
               "machine": platform.machine(), "runs": runs}
        print(json.dumps(out) if a.json else json.dumps(out, indent=1))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
