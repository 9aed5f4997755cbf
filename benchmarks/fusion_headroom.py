"""How much a second camera can give on the synthetic benchmark, and how much the fusion takes.

Two tables, on the held-out benchmark of ``mvfuse eval`` (2 views, no missed views):

1. **Per error source.** The monocular error model (``fusion_model.synth.errors``) with one
   source switched on at a time (and all, and none): MPJPE of the raw predictions, of each view
   through the single-view path, of the naive fusion and of the learned fusion, and the fusion /
   single-view ratio of the part above the clean-input error (errors add in quadrature).
2. **Bounds on the raw predictions** (root-aligned joints regressed from each surface, no
   network): one view; the plain average of the views; the per-joint inverse-variance average
   with the error model's own per-view joint noise (what a per-part weighting would do if it
   knew exactly how hard each view is); the oracle that keeps, per joint, the less wrong view;
   and the ray-fused surface (each view trusted ``1/k`` times less along its own viewing ray,
   ``k = 0.3``), the one fusion here that uses the errors' direction.

Usage::

    python benchmarks/fusion_headroom.py [--model DIR] [--frames 512] [--seed 7]
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch

from _fusion_analysis import parse, raw_single_fusion
from fusion_model.evaluate import benchmark_batch, run_naive, score
from fusion_model.fusion import FusionModel
from fusion_model.root import camera_centres, ray_fusion_maps
from fusion_model.skeleton import NUM_BODY_JOINTS, NUM_JOINTS, PARENTS
from fusion_model.synth.errors import DEFAULT_ERRORS, NO_ERRORS, ErrorModel, view_difficulty
from fusion_model.synth.generator import SynthBatch
from multiview.bench import threads


def error_sources(e: ErrorModel = DEFAULT_ERRORS) -> dict[str, ErrorModel]:
    """The error model split into its sources, each alone (after none, and all of them)."""
    return {
        "none": NO_ERRORS,
        "all": e,
        "global rotation": replace(NO_ERRORS, rot_deg=e.rot_deg, back_facing_gain=e.back_facing_gain),
        "depth-ambiguous pose": replace(NO_ERRORS, depth_pose_deg=e.depth_pose_deg, occlusion_gain=e.occlusion_gain,
                                        back_facing_gain=e.back_facing_gain),
        "isotropic pose": replace(NO_ERRORS, pose_deg=e.pose_deg, occlusion_gain=e.occlusion_gain,
                                  back_facing_gain=e.back_facing_gain),
        "shape": replace(NO_ERRORS, betas_std=e.betas_std),
        "left/right swaps": replace(NO_ERRORS, swap_prob=e.swap_prob),
        "surface": replace(NO_ERRORS, surface_m=e.surface_m),
        "depth and 2D offset": replace(NO_ERRORS, depth_rel=e.depth_rel, image_plane_m=e.image_plane_m),
    }


def joint_position_variance(pose_scale: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """Relative variance of each joint's position from the pose noise of its ancestors.

    Args:
        pose_scale: ``[B, C, 21]`` per-view pose-noise multiplier of body joints 1..21
            (``view_difficulty``), proportional to each rotation error's standard deviation.
        joints: ``[B, 24, 3]`` true joints, metres.

    Returns:
        ``[B, C, 24]``: ``sum_a pose_scale_a^2 |j - j_a|^2`` over the body joints ``a`` above
        each joint (small rotations move a joint by the angle times its lever arm); 0 for the root.
    """
    var = joints.new_zeros(pose_scale.shape[:2] + (NUM_JOINTS,))
    for k in range(1, NUM_JOINTS):
        a = PARENTS[k]
        while a > 0:
            if a <= NUM_BODY_JOINTS:
                var[:, :, k] += pose_scale[:, :, a - 1] ** 2 * (joints[:, k] - joints[:, a]).pow(2).sum(-1)[:, None]
            a = PARENTS[a]
    return var


def raw_bounds(model: FusionModel, batch: SynthBatch, errors: ErrorModel, k: float = 0.3) -> dict[str, float]:
    """MPJPE (mm, root-aligned) of the raw predictions fused without a network (module doc)."""
    # Every row regresses its joints from a surface the same way (the views' own and the fused one).
    def regressed(points: torch.Tensor) -> torch.Tensor:
        j = torch.einsum("jn,...nc->...jc", model.regressor, points)
        return j - j[..., :1, :]

    true = batch.joints - batch.joints[:, :1]                                      # [B, 24, 3]
    views = regressed(batch.points)                                                 # [B, V, 24, 3]

    def mm(j: torch.Tensor) -> float:
        return 1000 * float((j - true).norm(dim=-1).mean())

    centres = camera_centres(batch.R, batch.t)
    _, pose_scale, _ = view_difficulty(errors, batch.global_orient, batch.joints, centres)
    w = 1.0 / (joint_position_variance(pose_scale, batch.joints) + 1e-12)
    w = w / w.sum(1, keepdim=True)
    errs = (views - true[:, None]).norm(dim=-1)                                     # [B, V, 24]
    best = views.gather(1, errs.argmin(1)[:, None, :, None].expand(-1, 1, -1, 3))[:, 0]
    dirs = torch.nn.functional.normalize(batch.points.mean(2) - centres, dim=-1)    # [B, V, 3]
    M, _ = ray_fusion_maps(dirs, batch.mask, 1 - k)
    fused = torch.einsum("bvnj,bvjk->bnk", batch.points, M)
    return {
        "one view": sum(mm(views[:, v]) for v in range(views.shape[1])) / views.shape[1],
        "plain average": mm(views.mean(1)),
        "per-joint inverse variance (error model's own)": mm((w[..., None] * views).sum(1)),
        "oracle: the less wrong view per joint": mm(best),
        f"ray-fused surface (k = {k})": mm(regressed(fused)),
    }


def main(argv: list[str] | None = None) -> None:
    args, model = parse(__doc__, "fusion_headroom.py", 512, 7, "benchmark frames per error source", argv)
    sources = error_sources()
    print(f"{'error source':24s} {'raw':>6s} {'single':>7s} {'naive':>6s} {'fusion':>7s} {'ratio':>6s} {'above clean':>11s}")
    clean = None
    with torch.no_grad(), threads(1):
        for name, e in sources.items():
            b = benchmark_batch(model, 2, args.frames, args.seed, e)
            raw, single, fused = raw_single_fusion(model, b)
            fusion = fused["mpjpe_mm"]
            naive = score(run_naive(model, b), b, model)["mpjpe_mm"]
            if name == "none":
                clean = (single, fusion)
            above = ""
            if clean is not None and name != "none" and single > clean[0] and fusion > clean[1]:
                above = f"{math.sqrt(fusion ** 2 - clean[1] ** 2) / math.sqrt(single ** 2 - clean[0] ** 2):11.3f}"
            print(f"{name:24s} {raw:6.1f} {single:7.1f} {naive:6.1f} {fusion:7.1f} {fusion / single:6.3f} {above}", flush=True)
        b = benchmark_batch(model, 2, args.frames, args.seed, sources["all"])
        bounds = raw_bounds(model, b, sources["all"])
    one = bounds["one view"]
    print("\nraw predictions, all errors (root-aligned MPJPE mm, ratio to one view)")
    for name, v in bounds.items():
        print(f"  {name:48s} {v:6.1f}  {v / one:.3f}")


if __name__ == "__main__":
    main()
