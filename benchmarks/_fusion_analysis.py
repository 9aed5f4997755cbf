"""What the fusion analysis scripts (``fusion_headroom.py``, ``fusion_robustness.py``) share:
their options, the model they load, and the per-method scores of one benchmark batch."""

from __future__ import annotations

import argparse

from fusion_model import load_fusion_model
from fusion_model.evaluate import run_fusion, run_single_views, score, score_raw_views
from fusion_model.fusion import FusionModel
from fusion_model.synth.generator import SynthBatch


def parse(doc: str, script: str, frames: int, seed: int, frames_help: str,
          argv: list[str] | None = None) -> tuple[argparse.Namespace, FusionModel]:
    """``--model``, ``--frames``, ``--seed`` (the given defaults) -> the options and the model (eval mode)."""
    p = argparse.ArgumentParser(description=doc.split("\n")[0],
                                epilog=f"example: python benchmarks/{script} --frames {frames // 2}")
    p.add_argument("--model", default="default", help="checkpoint (default: the shipped weights)")
    p.add_argument("--frames", type=int, default=frames, help=frames_help)
    p.add_argument("--seed", type=int, default=seed, help="benchmark seed (held out from training)")
    args = p.parse_args(argv)
    return args, load_fusion_model(args.model).eval()


def raw_single_fusion(model: FusionModel, batch: SynthBatch) -> tuple[float, float, dict[str, float]]:
    """MPJPE (mm) of the raw predictions and of the single-view path (means over views), and the
    fusion's :func:`fusion_model.evaluate.score`."""
    raw = score_raw_views(batch, model)["mpjpe_mm"]
    singles = run_single_views(model, batch)
    single = sum(score(s, batch, model)["mpjpe_mm"] for s in singles) / len(singles)
    return raw, single, score(run_fusion(model, batch)[0], batch, model)
