"""``mvfuse bench body``: body-model forward kinematics and skinning, ours and smplx's side by side.

Times, on one thread and on all cores, in one process and on the same tensors:
joints only at batch 1 (``BodyModel.joints``), full vertices at batch 1 and at
a large batch (``BodyModel.forward``), against smplx's ``lbs`` (vertices) and
the smplx calls that its joints need (shape blend, ``vertices2joints``,
``batch_rigid_transform``; smplx has no joints-only path). Inputs are rotation
matrices (no format conversion timed), random shapes, no translation, under
``torch.inference_mode``. Results are checked against each other first.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from collections.abc import Callable

import numpy as np
import torch

from fusion_model.body import BodyArrays, BodyModel, load_body_arrays
from fusion_model.body.synthetic import random_body_arrays
from fusion_model.rotations import axis_angle_to_matrix
from multiview.bench import threads, time_call
from multiview.cli import add_subcommand


def _standin_available() -> bool:
    try:
        import fusion_model.standin  # noqa: F401
    except ImportError:
        return False
    return True


def choose_model(name: str | None) -> tuple[BodyArrays, str]:
    """The body model to time and a note on it: ``standin``, ``random`` (SMPL-sized) or a model file.

    Default: the stand-in when :mod:`fusion_model.standin` is installed, else the random model.
    """
    notes = []
    if name is None:
        name = "standin" if _standin_available() else "random"
        if name == "random":
            notes.append("fusion_model.standin is not installed: timing a random SMPL-sized model instead")
    if name == "random":
        arrays = random_body_arrays()
        notes.append("random SMPL-sized arrays (6890 vertices, 10 betas, dense pose correctives); not a body")
    else:
        arrays = load_body_arrays(name)
    if not arrays.posedirs.any():
        notes.append("this model has no pose correctives (posedirs all zero), so our vertex path skips that "
                     "blend exactly while smplx's lbs still multiplies it; --model random times the dense case")
    return arrays, "; ".join(notes)


def _smplx_functions() -> tuple[dict[str, Callable[..., object]], str]:
    try:
        import smplx
        from smplx import lbs as smplx_lbs
    except ImportError as exc:
        return {}, f"smplx is not installed ({exc}): only mvfuse is timed"
    return {"lbs": smplx_lbs.lbs, "blend_shapes": smplx_lbs.blend_shapes,
            "vertices2joints": smplx_lbs.vertices2joints,
            "batch_rigid_transform": smplx_lbs.batch_rigid_transform}, getattr(smplx, "__version__", "installed")


def run(arrays: BodyArrays, thread_counts: tuple[int, ...], repeats: int = 300, large_batch: int = 1024,
        large_repeats: int = 3, seed: int = 0) -> dict[str, object]:
    """Median and min wall time (ms) and bodies per second of every case, side by side."""
    g = torch.Generator().manual_seed(seed)
    model = BodyModel(arrays)
    dtype = model.dtype
    V = model.num_vertices

    def t(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)

    # smplx's buffers, laid out as smplx.SMPL stores them.
    J, weights, shapedirs = t(arrays.J_regressor), t(arrays.weights), t(arrays.shapedirs)
    posedirs = t(arrays.posedirs.reshape(V * 3, -1).T)
    parents = torch.tensor(arrays.parents)
    fns, smplx_version = _smplx_functions()

    results = []

    def record(case: str, impl: str, batch: int, n: int, fn: Callable[[], object], reps: int) -> None:
        ms = time_call(fn, reps, warmup=2 if batch > 1 else 10)
        med = float(np.median(ms))
        results.append({"case": case, "impl": impl, "batch": batch, "threads": n,
                        "median_ms": round(med, 4), "min_ms": round(float(ms.min()), 4),
                        "bodies_per_s": round(batch / med * 1e3, 1)})

    for n_threads in thread_counts:
        with threads(n_threads) as n, torch.inference_mode():
            for case, batch in (("joints", 1), ("vertices", 1), ("vertices", large_batch)):
                reps = repeats if batch == 1 else large_repeats
                R = axis_angle_to_matrix(0.5 * torch.randn(batch, 24, 3, generator=g, dtype=dtype))
                betas = torch.randn(batch, model.num_betas, generator=g, dtype=dtype)
                go, bp = R[:, 0].contiguous(), R[:, 1:].contiguous()
                if case == "joints":
                    ours = lambda go=go, bp=bp, betas=betas: model.joints(go, bp, betas)  # noqa: E731
                else:
                    ours = lambda go=go, bp=bp, betas=betas: model(go, bp, betas)  # noqa: E731
                theirs = None
                if fns and case == "joints":
                    def theirs(R=R, betas=betas):  # what smplx computes to get the joints
                        v_shaped = model.v_template + fns["blend_shapes"](betas, shapedirs)
                        return fns["batch_rigid_transform"](R, fns["vertices2joints"](J, v_shaped), parents, dtype)[0]
                elif fns:
                    def theirs(R=R, betas=betas):
                        return fns["lbs"](betas, R, model.v_template, shapedirs, posedirs, J, parents, weights,
                                          pose2rot=False)[0]
                if theirs is not None:  # a fast wrong answer is no answer
                    mine = ours()
                    mine = mine if case == "joints" else mine.vertices
                    err = float((mine - theirs()).abs().max())
                    if err > 1e-4:
                        raise RuntimeError(f"bench body: {case} batch {batch} differs from smplx by {err:.2e} m")
                record(case, "mvfuse", batch, n, ours, reps)
                if theirs is not None:
                    record(case, "smplx", batch, n, theirs, reps)

    speedups = {}
    for r in results:
        if r["impl"] == "smplx":
            mine = next(o for o in results if o["impl"] == "mvfuse" and all(o[k] == r[k] for k in ("case", "batch", "threads")))
            speedups[f"{r['case']}_b{r['batch']}_t{r['threads']}"] = round(r["median_ms"] / mine["median_ms"], 2)
    return {
        "benchmark": "body",
        "model": {"kind": model.kind, "source": model.source, "num_vertices": V, "num_betas": model.num_betas,
                  "pose_correctives": bool(arrays.posedirs.any()), "fingerprint": model.fingerprint,
                  "dtype": str(dtype).removeprefix("torch.")},
        "threads": list(thread_counts), "torch": torch.__version__, "smplx": smplx_version if fns else None,
        "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "inputs": "rotation matrices, random betas, no translation, inference_mode",
        "results": results, "speedup_vs_smplx": speedups,
    }


def _table(report: dict[str, object]) -> str:
    m = report["model"]
    lines = [f"body model {m['kind']} ({m['num_vertices']} vertices, {m['num_betas']} betas, "  # type: ignore[index]
             f"pose correctives {'yes' if m['pose_correctives'] else 'none'}), torch {report['torch']}, "  # type: ignore[index]
             f"smplx {report['smplx'] or 'not installed'}, load average {report['load_average_1min']}",
             f"{'case':9} {'batch':>5} {'threads':>7} {'impl':7} {'median ms':>10} {'min ms':>9} {'bodies/s':>10}"]
    for r in report["results"]:  # type: ignore[union-attr]
        lines.append(f"{r['case']:9} {r['batch']:5d} {r['threads']:7d} {r['impl']:7} {r['median_ms']:10.4f} "
                     f"{r['min_ms']:9.4f} {r['bodies_per_s']:10.1f}")
    if report["speedup_vs_smplx"]:
        lines.append("speed-up vs smplx: " + ", ".join(f"{k} {v}x" for k, v in report["speedup_vs_smplx"].items()))  # type: ignore[union-attr]
    return "\n".join(lines)


def _main(args: argparse.Namespace) -> int:
    arrays, note = choose_model(args.model)
    cores = args.threads or os.cpu_count() or 1
    report = run(arrays, tuple(sorted({1, cores})), args.repeats, args.batch)
    if note:
        report["note"] = note
    if report["smplx"] is None:
        report["note"] = "; ".join(filter(None, [report.get("note"), "smplx is not installed: only mvfuse is timed"]))
    print(json.dumps(report, indent=2) if args.json else _table(report) + (f"\nnote: {report['note']}" if report.get("note") else ""))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "body", "body-model FK and skinning (joints batch 1, vertices batch 1 and 1024), "
                                    "ours and smplx's lbs, one thread and all cores", "mvfuse bench body --json")
    p.add_argument("--model", help="'standin' (default when installed), 'random' (SMPL-sized random arrays "
                                   "with dense pose correctives) or a .pkl/.npz body-model file")
    p.add_argument("--threads", type=int, default=None, help="the 'all cores' thread count (default: os.cpu_count())")
    p.add_argument("--batch", type=int, default=1024, help="the large batch size (default 1024)")
    p.add_argument("--repeats", type=int, default=300, help="timed calls at batch 1 (default 300; 3 at the large batch)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_main)
