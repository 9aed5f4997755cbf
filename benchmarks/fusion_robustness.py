"""The fusion outside its training distribution: one error source or the rig changed at a time.

For each case, 2 views on the held-out benchmark's seed stream: MPJPE (mm) of the raw monocular
predictions, of each view through the single-view path, of the learned fusion, and the fusion's
world root error. The cases scale one part of the monocular error model
(``fusion_model.synth.errors``) or move the cameras outside the ranges the weights were trained
on (1.5-6 m away, 0.5-2.5 m up).

Usage::

    python benchmarks/fusion_robustness.py [--model DIR] [--frames 256] [--seed 4]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import torch

from fusion_model import load_fusion_model
from fusion_model.evaluate import EVAL_SEED_OFFSET, run_fusion, run_single_views, score, score_raw_views
from fusion_model.synth.errors import DEFAULT_ERRORS as D
from fusion_model.synth.generator import SynthConfig, SynthGenerator

CASES: dict[str, SynthConfig] = {
    "none (default errors and rigs)": SynthConfig(),
    "surface noise 10 mm": SynthConfig(errors=replace(D, surface_m=0.010)),
    "surface noise 20 mm": SynthConfig(errors=replace(D, surface_m=0.020)),
    "depth error 12 %": SynthConfig(errors=replace(D, depth_rel=0.12)),
    "global rotation error x2": SynthConfig(errors=replace(D, rot_deg=tuple(2 * r for r in D.rot_deg))),
    "pose error x2": SynthConfig(errors=replace(D, pose_deg=2 * D.pose_deg, depth_pose_deg=2 * D.depth_pose_deg)),
    "shape error x2": SynthConfig(errors=replace(D, betas_std=2 * D.betas_std)),
    "left/right swaps 15 %": SynthConfig(errors=replace(D, swap_prob=0.15)),
    "ceiling cameras 2.8-3.5 m up": SynthConfig(distance=(2.0, 4.0), height=(2.8, 3.5)),
    "cameras 0.9-1.5 m away": SynthConfig(distance=(0.9, 1.5), height=(0.5, 2.0)),
    "cameras 6-9 m away": SynthConfig(distance=(6.0, 9.0)),
    "cameras 0.2-0.5 m up": SynthConfig(distance=(1.5, 4.0), height=(0.2, 0.5)),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                epilog="example: python benchmarks/fusion_robustness.py --frames 128")
    p.add_argument("--model", default="default", help="checkpoint (default: the shipped weights)")
    p.add_argument("--frames", type=int, default=256, help="frames per case")
    p.add_argument("--seed", type=int, default=4, help="benchmark seed (held out from training)")
    args = p.parse_args()
    torch.set_num_threads(1)
    model = load_fusion_model(args.model).eval()
    print(f"{'case':32s} {'raw':>6s} {'single':>7s} {'fusion':>7s} {'root':>6s}")
    with torch.no_grad():
        for name, cfg in CASES.items():
            cfg = replace(cfg, errors=replace(cfg.errors, miss_prob=0.0))      # as benchmark_batch
            gen = SynthGenerator(model.body_arrays, model.indices.numpy(), cfg, seed=EVAL_SEED_OFFSET + args.seed)
            b = gen.batch(args.frames, num_views=2)
            raw = score_raw_views(b, model)["mpjpe_mm"]
            single = sum(score(s, b, model)["mpjpe_mm"] for s in run_single_views(model, b)) / 2
            fused = score(run_fusion(model, b)[0], b, model)
            print(f"{name:32s} {raw:6.1f} {single:7.1f} {fused['mpjpe_mm']:7.1f} {fused['root_err_mm']:6.1f}", flush=True)


if __name__ == "__main__":
    main()
