"""``mvfuse bench fusion``: the per-frame fusion path against iterative fitting, side by side.

Measured in one run on the shipped (or given) checkpoint, 2 views:

* latency at batch 1 on one thread: MHR -> body bridge (restricted to the network's subsample,
  MHR-sized synthetic triangles) + camera -> canonical frame (through the world rotation) +
  network + root rays + FK joints (``FusionModel.fuse``);
* batched offline throughput (frames/s) on all threads;
* for torch eager, the exported graph on ONNX Runtime (:mod:`fusion_model.onnx_graph`) or
  single frames compiled by AOTInductor (:mod:`fusion_model.aoti_graph`; its batches run in
  torch), one of them, torch and ONNX Runtime in turn (``--runtime both``) or all three
  (``--runtime all``); the AOTInductor package is compiled (or loaded from the cache) before
  the timing;
* the torch path's parts at batch 1 on one thread: both views' closed-form fits
  (``torch_surface_fit_ms_p50``) and the view fusion + network on them (``torch_network_ms_p50``);
  always measured in torch, whichever ``--runtime``, hence the prefix even when the other keys
  have none;
* iterative multi-view fitting (the ``mvfuse eval`` baseline) per frame, batched, and the speedup.
"""

from __future__ import annotations

import argparse
import json
import platform

import numpy as np
import torch

from fusion_model.runtimes import RUNTIMES
from multiview.bench import threads, time_call
from multiview.cli import add_subcommand


def run(model_path: str = "default", repeats: int = 300, batch: int = 4096, fit_frames: int = 32,
        fit_steps: int = 300, n_threads: int | None = None, runtime: str = "torch") -> dict[str, object]:
    """The measurements (module doc) for ``runtime`` ``"torch"``, ``"onnxruntime"``, ``"aoti"``,
    ``"both"`` (torch and ONNX Runtime) or ``"all"`` (with several, each runtime's keys prefixed
    with its name, measured in turn in this one run, and ``R_over_torch_batch1`` /
    ``R_over_torch_batched`` the speedups; the torch path's parts are ``torch_``-prefixed always)."""
    from fusion_model import load_fusion_model
    from fusion_model.evaluate import benchmark_batch, run_iterative
    from fusion_model.graph_runtime import with_runtime
    from multiview.bench.bridge import synthetic_bridge

    model = load_fusion_model(model_path)
    runtimes = {"both": ["torch", "onnxruntime"], "all": list(RUNTIMES)}.get(runtime, [runtime])
    data = benchmark_batch(model, views=2, frames=max(batch, fit_frames), seed=12345)
    bridge = synthetic_bridge(num_target=model.body.num_vertices).subset(model.indices.numpy())
    rng = np.random.default_rng(0)
    mhr = torch.as_tensor(rng.normal(0, 0.3, (1, 2, bridge.num_source, 3)), dtype=torch.float32)
    # Camera-frame inputs of one frame, as a live pipeline gets them (the bridge's output replaced by
    # the true subsample values so that the network sees a real body).
    cam = torch.einsum("bvij,bvnj->bvni", data.R[:1], data.points[:1]) + data.t[:1, :, None]
    R1, t1 = data.R[0], data.t[0]
    out: dict[str, object] = {}
    key = (lambda name, k: f"{name}_{k}") if len(runtimes) > 1 else (lambda name, k: k)
    # Every runtime's batch 1 before any batched run: threads a multi-threaded run leaves spinning
    # (OpenMP's, ONNX Runtime's pool) took a core from the next single-thread timing.
    for name in runtimes:
        with threads(1):
            engine = with_runtime(model, name, threads=1)
            engine.prepare(2)              # a compiled runtime's single-frame graph, before the timing

        def one_frame(engine=engine) -> object:
            bridged = bridge(mhr[0])                                  # [2, N, 3]
            pts = cam[0] + 0 * bridged
            return engine.fuse(pts, R1, t1)

        with torch.inference_mode(), threads(1):          # as the live pipeline runs it
            lat = time_call(one_frame, repeats, warmup=20)
        out[key(name, "ms_per_frame_p50")] = float(np.percentile(lat, 50))
        out[key(name, "ms_per_frame_p99")] = float(np.percentile(lat, 99))
    for name in runtimes:
        with torch.inference_mode(), threads(n_threads) as n:
            engine = with_runtime(model, name, threads=n)
            b = data.points[:batch], data.R[:batch], data.t[:batch]
            tb = time_call(lambda: engine.fuse_world(*b), max(3, repeats // 50), warmup=2)
            out[key(name, "frames_per_s_batched")] = float(batch / (np.median(tb) / 1e3))
            out["threads"] = n
    if model.surface_fit is not None:
        # The torch path's parts at batch 1: the closed-form fits of both views, then the view
        # fusion + network on them.
        from fusion_model.root import camera_centres

        mask = torch.ones(1, 2, dtype=torch.bool)
        world = torch.matmul(cam - data.t[:1, :, None], data.R[:1])
        centres = camera_centres(data.R[:1], data.t[:1])
        with torch.inference_mode(), threads(1):
            fit_ms = time_call(lambda: model.view_fits(world, mask, data.R[:1], centres), repeats, warmup=20)
            fits = model.view_fits(world, mask, data.R[:1], centres)
            net_ms = time_call(lambda: model.net(fits, mask, model.body.joints), repeats, warmup=20)
        out["torch_surface_fit_ms_p50"] = float(np.percentile(fit_ms, 50))
        out["torch_network_ms_p50"] = float(np.percentile(net_ms, 50))
    for name in runtimes[1:]:
        out[f"{name}_over_torch_batch1"] = out["torch_ms_per_frame_p50"] / out[f"{name}_ms_per_frame_p50"]
        out[f"{name}_over_torch_batched"] = out[f"{name}_frames_per_s_batched"] / out["torch_frames_per_s_batched"]
    fps = out[f"{runtimes[0]}_frames_per_s_batched" if len(runtimes) > 1 else "frames_per_s_batched"]
    with threads(n_threads):                            # fitting needs autograd
        fit = _slice(data.select_views([0, 1]), fit_frames)
        t_fit = time_call(lambda: run_iterative(model, fit, steps=fit_steps), 1, warmup=0)
        out["iterative_ms_per_frame"] = float(np.median(t_fit) / fit_frames)
    # Like for like: both sides batched on the same threads (fusion over `batch` frames, fitting over
    # `fit_frames`), per-frame wall time.
    out["speedup_vs_iterative"] = out["iterative_ms_per_frame"] / (1e3 / fps)
    out["speedup_vs_iterative_basis"] = (f"batched vs batched ({runtimes[0]}): fusion {batch} frames/call, fitting "
                                         f"{fit_frames} frames/call x {fit_steps} steps, both on {out['threads']} threads, ms per frame")
    out.update(batch=batch, iterative_steps=fit_steps, views=2, num_points=model.num_points, runtime=runtime,
               torch=torch.__version__, cpu=platform.processor() or platform.machine())
    if "onnxruntime" in runtimes:
        import onnxruntime

        out["onnxruntime"] = onnxruntime.__version__
    return out


def _slice(batch, n: int):
    from fusion_model.synth.generator import SynthBatch

    return SynthBatch(**{k: (v[:n] if isinstance(v, torch.Tensor) else v) for k, v in batch.__dict__.items()})


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "fusion", "fusion network latency/throughput vs iterative fitting (2 views)",
                       "mvfuse bench fusion --runtime both --json")
    p.add_argument("--model", default="default", help="checkpoint (default: the shipped weights)")
    p.add_argument("--repeats", type=int, default=300, help="timed batch-1 calls")
    p.add_argument("--batch", type=int, default=4096, help="frames per batched call")
    p.add_argument("--threads", type=int, default=None, help="threads for the batched runs (default: all cores)")
    p.add_argument("--runtime", choices=[*RUNTIMES, "both", "all"], default="torch",
                   help="engine for the fusion: torch eager, the exported ONNX graph on ONNX Runtime "
                        "(pip install 'mvfuse[onnx]'), single frames compiled by AOTInductor (aoti: "
                        "about 1.5 min to compile on first use), torch and ONNX Runtime side by side "
                        "in this run (both), or all three")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    r = run(args.model, repeats=args.repeats, batch=args.batch, n_threads=args.threads, runtime=args.runtime)
    if args.json:
        print(json.dumps(r))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title="fusion (2 views) vs iterative fitting")
    t.add_column("measure")
    t.add_column("value", justify="right")
    for k, v in r.items():
        t.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    Console().print(t)
    return 0
