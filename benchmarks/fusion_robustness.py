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

from dataclasses import replace

import torch

from _fusion_analysis import parse, raw_single_fusion
from fusion_model.evaluate import EVAL_SEED_OFFSET
from fusion_model.synth.errors import DEFAULT_ERRORS as D
from fusion_model.synth.generator import SynthConfig, SynthGenerator
from multiview.bench import threads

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


def main(argv: list[str] | None = None) -> None:
    args, model = parse(__doc__, "fusion_robustness.py", 256, 4, "frames per case", argv)
    print(f"{'case':32s} {'raw':>6s} {'single':>7s} {'fusion':>7s} {'root':>6s}")
    with torch.no_grad(), threads(1):
        for name, cfg in CASES.items():
            cfg = replace(cfg, errors=replace(cfg.errors, miss_prob=0.0))      # as benchmark_batch
            gen = SynthGenerator(model.body_arrays, model.indices.numpy(), cfg, seed=EVAL_SEED_OFFSET + args.seed)
            raw, single, fused = raw_single_fusion(model, gen.batch(args.frames, num_views=2))
            print(f"{name:32s} {raw:6.1f} {single:7.1f} {fused['mpjpe_mm']:7.1f} {fused['root_err_mm']:6.1f}", flush=True)


if __name__ == "__main__":
    main()
