"""Training the fusion network on synthetic multi-view data (or training-pair files).

Design for a small CPU budget (a useful default in about 15-20 minutes on 2 threads): a pool of
synthetic samples is generated once (world-frame view surfaces stored centred in float16) and
partly refreshed as training goes; every step draws a batch from the pool with random view
dropout and view order, canonicalises it, and trains with OneCycle AdamW on

* fused loss: subsampled vertices + FK joints (pelvis-relative, canonical frame), rotation
  matrices (global + 21 joints) and betas;
* auxiliary single-view loss: each view decoded alone (joints, rotations, betas) -- this is the
  single-view path (``mvfuse convert``) and what the confidence target is measured on;
* confidence loss: cross-entropy between the view weights and ``softmax(-error_v / tau)`` of the
  views' own single-view joint errors, so the less wrong view gets the larger weight.

Checkpoints (``DIR/model.safetensors`` + ``DIR/model.json``) are written at every validation;
``DIR/resume.pt`` holds the optimiser state for ``--resume``; ``DIR/curves.png`` and
``DIR/history.json`` the loss/metric curves. Runs on CUDA when present and under ``torchrun``
(DDP, initialised only when ``WORLD_SIZE`` is set) without code changes.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from fusion_model.body import BodyArrays, BodyModel, load_body_arrays
from fusion_model.canonical import canonicalize
from fusion_model.checkpoint import save_checkpoint
from fusion_model.fit_network import FitFusionNet, FitNetworkConfig, ViewFits
from fusion_model.fusion import FusionModel
from fusion_model.metrics import mpjpe
from fusion_model.network import FusionNet, NetworkConfig
from fusion_model.prior import PosePrior
from fusion_model.rotations import axis_angle_to_matrix, geodesic_angle
from fusion_model.synth.errors import DEFAULT_ERRORS
from fusion_model.synth.generator import SynthConfig, SynthGenerator
from fusion_model.synth.pairs import read_training_pairs
from fusion_model.surface_fit import POSED_PARTS, SurfaceFit, local_from_part_rotations
from fusion_model.synth.posing import SubsetBody, subsample_regressor
from fusion_model.train_config import TrainConfig as TrainConfig
from fusion_model.train_config import load_train_config as load_train_config


def default_indices(arrays: BodyArrays, n: int) -> np.ndarray:
    """The vertex subsample used for training: ``fusion_model.subsample.surface_subsample``."""
    from fusion_model.subsample import surface_subsample

    return np.asarray(surface_subsample(arrays.v_template, arrays.faces, arrays.weights, n=n), dtype=np.int64)


class Pool:
    """Training samples in memory: centred world-frame view surfaces (float16) and true targets.

    Attributes (``P`` samples, ``C`` view slots, ``N`` points): ``points [P, C, N, 3]`` (each view
    minus its centroid, world axes), ``mask [P, C]``, ``go [P, 3, 3]`` (world orientation, or the
    file's frame when ``precanonical``), ``bp [P, 21, 3, 3]``, ``betas [P, S]``,
    ``gt_points [P, N, 3]`` and ``gt_joints [P, 24, 3]`` pelvis-relative, world axes. With a
    ``fit`` (the fit-input network), also each view's closed-form fit: ``fit_rot [P, C, 22, 3, 3]``
    (world axes) and ``fit_betas [P, C, S]``, computed once when the samples are made.
    """

    def __init__(self, size: int, C: int, N: int, S: int, precanonical: bool = False,
                 fit: SurfaceFit | None = None) -> None:
        self.points = torch.zeros(size, C, N, 3, dtype=torch.float16)
        self.mask = torch.zeros(size, C, dtype=torch.bool)
        self.cam_R = torch.eye(3).repeat(size, C, 1, 1)
        self.cam_C = torch.zeros(size, C, 3)
        self.go = torch.zeros(size, 3, 3)
        self.bp = torch.zeros(size, 21, 3, 3)
        self.betas = torch.zeros(size, S)
        self.gt_points = torch.zeros(size, N, 3, dtype=torch.float16)
        self.gt_joints = torch.zeros(size, 24, 3)
        self.precanonical = precanonical
        self.fit = fit
        if fit is not None:
            self.fit_rot = torch.eye(3).repeat(size, C, POSED_PARTS, 1, 1)
            self.fit_betas = torch.zeros(size, C, S)

    def __len__(self) -> int:
        return int(self.mask.shape[0])

    def put_synth(self, at: int, batch) -> None:
        n = batch.mask.shape[0]
        sl = slice(at, at + n)
        self.points[sl] = (batch.points - batch.points.mean(2, keepdim=True)).half()
        self.mask[sl] = batch.mask
        self.cam_R[sl] = batch.R
        # Camera centres relative to each view's centroid (the stored points are centred too).
        self.cam_C[sl] = -torch.einsum("bcji,bcj->bci", batch.R, batch.t) - batch.points.mean(2)
        self.go[sl], self.bp[sl], self.betas[sl] = batch.global_orient, batch.body_pose, batch.betas
        pelvis = batch.joints[:, :1]
        self.gt_points[sl] = (batch.gt_points - pelvis).half()
        self.gt_joints[sl] = batch.joints - pelvis
        if self.fit is not None:
            fit = self.fit(batch.points[batch.mask])               # only the views that have a prediction
            rot, betas = self.fit_rot[sl], self.fit_betas[sl]
            rot[batch.mask], betas[batch.mask] = fit.part_rotations, fit.betas[:, :betas.shape[-1]]

    def get(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        out = {"points": self.points[idx].float(), "mask": self.mask[idx], "cam_R": self.cam_R[idx], "cam_C": self.cam_C[idx], "go": self.go[idx],
               "bp": self.bp[idx], "betas": self.betas[idx], "gt_points": self.gt_points[idx].float(),
               "gt_joints": self.gt_joints[idx]}
        if self.fit is not None:
            out.update(fit_rot=self.fit_rot[idx], fit_betas=self.fit_betas[idx])
        return out


def pool_from_pairs(paths: list[str], body: SubsetBody, indices: np.ndarray) -> Pool:
    """A precanonical pool from training-pair files (their points are used as the network sees them)."""
    parts = [read_training_pairs(p) for p in paths]
    for tp in parts:
        if not np.array_equal(tp.indices, indices):
            raise ValueError(f"{tp.source}: key 'smpl_vert_sample_indices' differs from the training subsample "
                             f"({len(tp.indices)} vs {len(indices)} ids); train with the file's indices")
    P = sum(len(t) for t in parts)
    C = max(t.points.shape[1] for t in parts)
    pool = Pool(P, C, len(indices), body.num_betas, precanonical=True)
    at = 0
    for tp in parts:
        n, c = len(tp), tp.points.shape[1]
        sl = slice(at, at + n)
        pool.points[sl, :c] = torch.as_tensor(tp.points).half()
        pool.mask[sl, :c] = torch.as_tensor(tp.mask)
        go = axis_angle_to_matrix(torch.as_tensor(tp.global_orient))
        bp = axis_angle_to_matrix(torch.as_tensor(tp.body_pose))
        betas = torch.zeros(n, body.num_betas)
        k = min(body.num_betas, tp.betas.shape[1])
        betas[:, :k] = torch.as_tensor(tp.betas[:, :k])
        with torch.no_grad():
            pts, joints = body(_rot_mats(go, bp), betas)
        pool.go[sl], pool.bp[sl], pool.betas[sl] = go, bp, betas
        pool.gt_points[sl] = (pts - joints[:, :1]).half()
        pool.gt_joints[sl] = joints - joints[:, :1]
        at += n
    return pool


def _rot_mats(go: torch.Tensor, bp: torch.Tensor) -> torch.Tensor:
    eye = torch.eye(3, dtype=go.dtype, device=go.device).expand(*go.shape[:-2], 2, 3, 3)
    return torch.cat([go[..., None, :, :], bp, eye], dim=-3)


def augment_views(mask: torch.Tensor, *per_view: torch.Tensor, dropout: float,
                  gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Random view order per sample, and random dropout of views (each sample keeps at least one).

    ``per_view`` tensors (``[B, C, ...]``) are permuted alike; returns the kept mask and them.
    """
    B, C = mask.shape
    perm = torch.argsort(torch.rand(B, C, generator=gen), dim=1)
    mask = torch.gather(mask, 1, perm)
    permuted = tuple(torch.gather(x, 1, perm.view(B, C, *([1] * (x.dim() - 2))).expand_as(x)) for x in per_view)
    drop = torch.rand(B, C, generator=gen) < dropout
    keep = mask & ~drop
    first = torch.argmax(mask.int(), dim=1)               # the first available view survives
    keep[torch.arange(B), first] |= ~keep.any(1)
    return (keep, *permuted)


class _Step(nn.Module):
    """Network forward for training (DDP wraps this): fused and per-view decodes from one encode."""

    def __init__(self, net: FusionNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, points: torch.Tensor, mask: torch.Tensor, view_dirs: torch.Tensor):
        # Masked views' rows are zero (the canonical input), as the ray-fused row needs.
        pooled, evidence, weights, feat, logits = self.net.fuse_rows(self.net.rows(points, view_dirs), mask, sparse=True)
        return self.net.decode(pooled, evidence), self.net.decode(feat[:, :mask.shape[1]]), weights, logits


def _as_params(part_rotations: torch.Tensor, betas: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    local = local_from_part_rotations(part_rotations)
    return local[..., 0, :, :], local[..., 1:, :, :], betas


class _FitStep(nn.Module):
    """The fit-input network's training forward: fused and each view alone, as (go, bp, betas)."""

    def __init__(self, net: FitFusionNet, body: SubsetBody) -> None:
        super().__init__()
        self.net, self.body = net, body

    def joints(self, go: torch.Tensor, bp: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
        return self.body.joints(_rot_mats(go, bp), betas)

    def forward(self, fits: ViewFits, mask: torch.Tensor):
        # Trained on all 22 parts (world-frame losses); validated as it fuses, orientation kept.
        rot, betas, weights, logits = self.net(fits, mask, self.joints, correct_orientation=self.net.training)
        # A view alone is its own fit (the network corrects only disagreement), so the single-view
        # path and the confidence targets read the fits themselves, for the first quarter of the
        # batch as before.
        n = max(1, mask.shape[0] // 4)
        return _as_params(rot, betas), _as_params(fits.part_rotations[:n], fits.betas[:n]), weights, logits


class Trainer:
    """Holds the body, pools, network and optimiser for one training run."""

    def __init__(self, cfg: TrainConfig, out_dir: str | Path, resume: bool = False, progress: bool = True) -> None:
        self.cfg, self.out = cfg, Path(out_dir)
        self.progress = progress
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        if cfg.device == "auto":
            dev = f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu"
        else:
            dev = cfg.device
        self.device = torch.device(dev)
        self.owns_group = False
        if self.world > 1:
            import torch.distributed as dist

            if not dist.is_initialized():
                dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
                self.owns_group = True
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        if cfg.frame not in ("world", "camera"):
            raise ValueError(f"frame: expected 'world' or 'camera', got {cfg.frame!r}")
        self.arrays = load_body_arrays(cfg.body)
        self.body_model = BodyModel(self.arrays)
        if cfg.data:
            self.indices = read_training_pairs(cfg.data[0]).indices
        else:
            self.indices = default_indices(self.arrays, cfg.num_points)
        self.subset = SubsetBody(self.arrays, self.indices).to(self.device)
        # The vertex loss reads every k-th point of the subsample (still spread over the whole
        # surface, feet included): shape and surface supervision at a fraction of the posing cost.
        n_loss = min(cfg.loss_points, len(self.indices)) if cfg.loss_points > 0 else len(self.indices)
        self.loss_sel = torch.as_tensor(np.linspace(0, len(self.indices) - 1, n_loss).round().astype(np.int64))
        self.loss_body = SubsetBody(self.arrays, self.indices[self.loss_sel.numpy()]).to(self.device)
        self.hip_reg = torch.as_tensor(subsample_regressor(self.arrays, self.indices)[1:3], dtype=torch.float32,
                                       device=self.device)
        S = min(10, self.arrays.num_betas)
        torch.manual_seed(cfg.seed)                   # reproducible initial weights
        if cfg.network not in ("auto", "fit", "surface"):
            raise ValueError(f"network: expected 'auto', 'fit' or 'surface', got {cfg.network!r}")
        network = cfg.network
        if network == "auto":
            network = "surface" if cfg.data or cfg.frame != "world" else "fit"
        self.fitter: SurfaceFit | None = None
        if network == "fit":
            if cfg.data or cfg.frame != "world":
                raise ValueError("network 'fit' trains on synthetic calibrated views (frame 'world', no --data); "
                                 "use --network surface for training-pair files or the camera frame")
            self.fitter = SurfaceFit(self.arrays, self.indices)
            self.net = FitFusionNet(FitNetworkConfig(num_betas=S, hidden=cfg.hidden, feature=cfg.feature,
                                                     decoder_hidden=cfg.decoder_hidden,
                                                     pose_prior=cfg.pose_prior)).to(self.device)
            self.step_module: nn.Module = _FitStep(self.net, self.subset)
        else:
            self.net = FusionNet(NetworkConfig(num_points=len(self.indices), num_betas=S, hidden=cfg.hidden,
                                               feature=cfg.feature, decoder_hidden=cfg.decoder_hidden, rank=cfg.rank,
                                               ray_view=cfg.ray_view)).to(self.device)
            self.step_module = _Step(self.net)
        if self.world > 1:
            self.step_module = nn.parallel.DistributedDataParallel(
                self.step_module, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.OneCycleLR(self.opt, max_lr=cfg.lr, total_steps=cfg.steps,
                                                         pct_start=0.15, div_factor=20, final_div_factor=200)
        self.gen = torch.Generator().manual_seed(cfg.seed * 1000 + self.rank)
        self.step = 0
        self.history: dict[str, list] = {"step": [], "loss": [], "val_step": [], "val_fused_mpjpe_mm": [],
                                         "val_single_mpjpe_mm": [], "val_orient_deg": [], "time_s": []}
        self.synth = None
        self.poses = None
        if cfg.amass:
            from fusion_model.synth.amass import amass_pose_source

            self.poses = amass_pose_source(cfg.amass)
        if not cfg.data:
            self.synth = SynthGenerator(self.arrays, self.indices, SynthConfig(
                errors=DEFAULT_ERRORS.scaled(cfg.errors_scale), turn_prob=cfg.turn_prob,
                error_scales=tuple(cfg.error_scales)), seed=cfg.seed * 1000 + self.rank, poses=self.poses)
        if resume:
            self._load_resume()

    # ----------------------------------------------------------------- data

    def _fill(self, pool: Pool, gen: SynthGenerator, desc: str, num_views: int | None = None) -> None:
        chunks = range(0, len(pool), self.cfg.chunk)
        for at in tqdm(chunks, desc=desc, disable=not self.progress or self.rank != 0, unit="chunk"):
            n = min(self.cfg.chunk, len(pool) - at)
            with torch.no_grad():
                pool.put_synth(at, gen.batch(n, num_views=num_views))

    def build_pools(self) -> None:
        cfg = self.cfg
        if cfg.data:
            self.pool = pool_from_pairs(cfg.data, self.subset.cpu(), self.indices)
            self.subset.to(self.device)
            n_val = max(1, min(cfg.val_size, len(self.pool) // 10))
            self.val = Pool(n_val, self.pool.points.shape[1], len(self.indices), self.net.config.num_betas, True)
            for k in ("points", "mask", "cam_R", "cam_C", "go", "bp", "betas", "gt_points", "gt_joints"):
                getattr(self.val, k)[:] = getattr(self.pool, k)[-n_val:]
            self.train_size = len(self.pool) - n_val
            return
        C = len(self.synth.config.view_probs)
        self.pool = Pool(cfg.pool_size, C, len(self.indices), self.net.config.num_betas, fit=self.fitter)
        self._fill(self.pool, self.synth, "synthesising training pool")
        # Validation at the nominal error level (as the shipped numbers are), turned bodies included.
        val_gen = SynthGenerator(self.arrays, self.indices, replace(self.synth.config, error_scales=(1.0,)),
                                 seed=10_000_019 + cfg.seed, poses=self.poses)
        self.val = Pool(cfg.val_size, 2, len(self.indices), self.net.config.num_betas, fit=self.fitter)
        self._fill(self.val, val_gen, "synthesising validation set", num_views=2)
        self.train_size = len(self.pool)
        self._refresh_at = 0

    def _refresh(self) -> None:
        n = self.cfg.chunk
        at = self._refresh_at
        with torch.no_grad():
            self.pool.put_synth(at, self.synth.batch(min(n, len(self.pool) - at)))
        self._refresh_at = (at + n) % len(self.pool)

    # ----------------------------------------------------------------- loss

    def _canonical(self, mask: torch.Tensor, points: torch.Tensor, cam_R: torch.Tensor, cam_C: torch.Tensor):
        if self.pool.precanonical:
            R = torch.eye(3, device=points.device).expand(points.shape[0], 3, 3)
            return points * mask[:, :, None, None], R, torch.zeros_like(points[:, :, 0])
        can = canonicalize(points, mask, self.hip_reg, self.cfg.frame, cam_R, cam_C)
        return can.points, can.canon_from_world, can.view_dirs

    def _forward(self, d: dict[str, torch.Tensor], train: bool):
        """The step module on a batch (views shuffled and dropped when training): fused and per-view
        (go, bp, betas), view weights, logits, the mask used and the rotation from world axes to
        the frame the outputs are in."""
        names = ("points", "cam_R", "cam_C") + (("fit_rot", "fit_betas") if self.fitter is not None else ())
        mask, per_view = d["mask"], [d[k] for k in names]
        if train:
            mask, *per_view = (x.to(self.device) for x in augment_views(
                mask.cpu(), *(x.cpu() for x in per_view), dropout=self.cfg.view_dropout, gen=self.gen))
        views = dict(zip(names, per_view))
        if self.fitter is not None:
            # Camera centres are stored relative to each view's centroid: camera -> body is -C.
            fits = ViewFits(views["fit_rot"], views["fit_betas"], -views["cam_C"], views["cam_R"],
                            self.fitter.rotation_cov.to(mask.device))
            R = torch.eye(3, device=mask.device).expand(mask.shape[0], 3, 3)
            return (*self.step_module(fits, mask), mask, R)
        pts, R, dirs = self._canonical(mask, views["points"], views["cam_R"], views["cam_C"])
        return (*self.step_module(pts, mask, dirs), mask, R)

    def losses(self, d: dict[str, torch.Tensor], train: bool = True) -> tuple[torch.Tensor, dict[str, float]]:
        cfg = self.cfg
        d = {k: v.to(self.device) for k, v in d.items()}
        (go, bp, be), (vgo, vbp, vbe), weights, logits, mask, R = self._forward(d, train)
        go_t = R @ d["go"]
        gt_pts = torch.einsum("bij,bnj->bni", R, d["gt_points"][:, self.loss_sel])
        gt_j = torch.einsum("bij,bnj->bni", R, d["gt_joints"])
        S = be.shape[-1]
        p_pts, p_j = self.loss_body(_rot_mats(go, bp), be)
        pel = p_j[:, :1]
        l_v = (p_pts - pel - gt_pts).norm(dim=-1).mean()
        l_j = (p_j - pel - gt_j).norm(dim=-1).mean()
        rot_p, rot_t = torch.cat([go[:, None], bp], 1), torch.cat([go_t[:, None], d["bp"]], 1)
        l_r = (rot_p - rot_t).pow(2).sum((-1, -2)).mean()
        l_b = (be - d["betas"][:, :S]).pow(2).mean()
        # Single-view path: every available view decoded alone (in the first B' samples).
        B, C = vgo.shape[:2]
        vj = self.subset.joints(_rot_mats(vgo, vbp).flatten(0, 1), vbe.flatten(0, 1)).unflatten(0, (B, C))
        v_err = (vj - vj[:, :, :1] - gt_j[:B, None]).norm(dim=-1).mean(-1)          # [B', C] metres
        v_rot = (torch.cat([vgo[:, :, None], vbp], 2) - rot_t[:B, None]).pow(2).sum((-1, -2)).mean(-1)
        v_b = (vbe - d["betas"][:B, None, :S]).pow(2).mean(-1)
        mask = mask[:B]
        logits = logits[:B]
        m = mask.float()
        l_aux = ((v_err + cfg.w_rot * v_rot + cfg.w_betas * v_b) * m).sum() / m.sum()
        # Confidence: the weights should follow the views' own errors (lower error, more weight).
        target = torch.softmax((-v_err.detach() / cfg.conf_temperature_m).masked_fill(~mask, float("-inf")), dim=1)
        logw = torch.log_softmax(logits, dim=1)
        l_c = -torch.where(mask, target * logw, torch.zeros_like(logw)).sum(1).mean()
        multi = mask.sum(1) > 1
        l_c = l_c * multi.float().mean()
        loss = (cfg.w_vertices * l_v + cfg.w_joints * l_j + cfg.w_rot * l_r + cfg.w_betas * l_b
                + cfg.w_aux * l_aux + cfg.w_conf * l_c)
        with torch.no_grad():
            fused_mpjpe = mpjpe(p_j, gt_j).mean()
            single = (v_err * m).sum() / m.sum()
            orient = torch.rad2deg(geodesic_angle(go, go_t)).mean()
        stats = {"loss": float(loss.detach()), "vert": float(l_v.detach()), "joints": float(l_j.detach()),
                 "rot": float(l_r.detach()), "aux": float(l_aux.detach()),
                 "conf": float(l_c.detach()), "fused_mpjpe_mm": 1000 * float(fused_mpjpe),
                 "single_mpjpe_mm": 1000 * float(single), "orient_deg": float(orient)}
        return loss, stats

    def validate(self) -> dict[str, float]:
        self.net.eval()
        agg: dict[str, float] = {}
        n = 0
        with torch.no_grad():
            for at in range(0, len(self.val), self.cfg.batch_size):
                idx = torch.arange(at, min(at + self.cfg.batch_size, len(self.val)))
                _, s = self.losses(self.val.get(idx), train=False)
                for k, v in s.items():
                    agg[k] = agg.get(k, 0.0) + v * len(idx)
                n += len(idx)
        self.net.train()
        return {k: v / n for k, v in agg.items()}

    # ------------------------------------------------------------ checkpoints

    def fusion_model(self, prior: PosePrior | None = None) -> FusionModel:
        return FusionModel(self.net, self.body_model.to(self.device), self.indices,
                           "camera" if self.pool.precanonical or self.cfg.frame == "camera" else "world", prior,
                           meta={"training": {"config": asdict(self.cfg), "step": self.step}}, arrays=self.arrays)

    def save(self, prior: PosePrior | None = None, final: bool = False) -> None:
        if self.rank != 0:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        extra = {"step": self.step, "final": final, "history_tail": {k: v[-1:] for k, v in self.history.items()}}
        save_checkpoint(self.out / "model", self.fusion_model(prior), extra)
        torch.save({"step": self.step, "net": self.net.state_dict(), "opt": self.opt.state_dict(),
                    "sched": self.sched.state_dict(), "history": self.history, "config": asdict(self.cfg)},
                   self.out / "resume.pt")
        (self.out / "history.json").write_text(json.dumps(self.history))
        plot_curves(self.history, self.out / "curves.png")

    def _load_resume(self) -> None:
        path = self.out / "resume.pt"
        if not path.exists():
            raise FileNotFoundError(f"{path}: nothing to resume (train without --resume first)")
        state = torch.load(path, map_location=self.device, weights_only=True)
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        self.step = int(state["step"])
        if int(state["config"].get("steps", -1)) == self.cfg.steps:
            self.sched.load_state_dict(state["sched"])
        else:
            # Resuming toward a different step count: the same OneCycle shape over the new total,
            # continued from the saved step.
            for g in self.opt.param_groups:
                g["initial_lr"] = self.cfg.lr / 20
                g["max_lr"] = self.cfg.lr
                g["min_lr"] = g["initial_lr"] / 200
            self.sched = torch.optim.lr_scheduler.OneCycleLR(
                self.opt, max_lr=self.cfg.lr, total_steps=self.cfg.steps, pct_start=0.15, div_factor=20,
                final_div_factor=200, last_epoch=self.step - 1)
        self.history = state["history"]

    # ------------------------------------------------------------------ loop

    def train(self) -> dict[str, float]:
        cfg = self.cfg
        self.build_pools()
        t0 = time.time() - (self.history["time_s"][-1] if self.history["time_s"] else 0.0)
        bar = tqdm(total=cfg.steps, initial=self.step, desc="training", unit="step",
                   disable=not self.progress or self.rank != 0)
        self.net.train()
        val: dict[str, float] = {}
        while self.step < cfg.steps:
            idx = torch.randint(0, self.train_size, (cfg.batch_size,), generator=self.gen)
            loss, stats = self.losses(self.pool.get(idx))
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
            self.opt.step()
            self.sched.step()
            self.step += 1
            if self.synth is not None and cfg.refresh_every and self.step % cfg.refresh_every == 0:
                self._refresh()
            self.history["step"].append(self.step)
            self.history["loss"].append(stats["loss"])
            bar.update(1)
            bar.set_postfix(loss=f"{stats['loss']:.4f}", fused=f"{stats['fused_mpjpe_mm']:.1f}mm",
                            single=f"{stats['single_mpjpe_mm']:.1f}mm")
            if self.step % cfg.val_every == 0 or self.step == cfg.steps:
                val = self.validate()
                h = self.history
                h["val_step"].append(self.step)
                h["val_fused_mpjpe_mm"].append(val["fused_mpjpe_mm"])
                h["val_single_mpjpe_mm"].append(val["single_mpjpe_mm"])
                h["val_orient_deg"].append(val["orient_deg"])
                h["time_s"].append(time.time() - t0)
                if self.rank == 0:
                    tqdm.write(f"step {self.step}: val fused MPJPE {val['fused_mpjpe_mm']:.1f} mm, single view "
                               f"{val['single_mpjpe_mm']:.1f} mm, orientation {val['orient_deg']:.2f} deg "
                               f"({h['time_s'][-1]:.0f} s)")
                self.save()
        bar.close()
        prior = self.train_prior() if cfg.prior_steps > 0 else None
        self.save(prior, final=True)
        return val

    def train_prior(self) -> PosePrior:
        """Second stage: the pose-prior denoiser, on the fused network's own outputs vs the truth."""
        prior = PosePrior().to(self.device)
        opt = torch.optim.AdamW(prior.parameters(), lr=1e-3)
        self.net.eval()
        for _ in tqdm(range(self.cfg.prior_steps), desc="pose prior", disable=not self.progress or self.rank != 0):
            idx = torch.randint(0, self.train_size, (self.cfg.batch_size,), generator=self.gen)
            d = {k: v.to(self.device) for k, v in self.pool.get(idx).items()}
            with torch.no_grad():
                (go, bp, be), _, _, _, _, R = self._forward(d, train=False)
            refined = prior(bp)
            gt_j = torch.einsum("bij,bnj->bni", R, d["gt_joints"])
            j = self.subset.joints(_rot_mats(go, refined), be)
            loss = (j - j[:, :1] - gt_j).norm(dim=-1).mean() + 0.3 * (refined - d["bp"]).pow(2).sum((-1, -2)).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        self.net.train()
        return prior.eval()


def plot_curves(history: dict[str, list], path: Path) -> None:
    """Training loss and validation MPJPE curves as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    if history["loss"]:
        loss = np.asarray(history["loss"])
        k = max(1, len(loss) // 100)
        smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
        a.semilogy(history["step"][: len(smooth)], smooth)
    a.set_xlabel("step")
    a.set_ylabel("training loss (smoothed)")
    a.grid(True, alpha=0.3)
    b.plot(history["val_step"], history["val_fused_mpjpe_mm"], "o-", label="fused (2 views)")
    b.plot(history["val_step"], history["val_single_mpjpe_mm"], "s-", label="single view")
    b.set_xlabel("step")
    b.set_ylabel("validation MPJPE (mm)")
    b.grid(True, alpha=0.3)
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def train(cfg: TrainConfig, out_dir: str | Path, resume: bool = False, progress: bool = True,
          export: str | Path | None = None) -> dict[str, float]:
    """Train a fusion checkpoint into ``out_dir``; returns the last validation metrics.

    ``export``: also write the final checkpoint as ``EXPORT.safetensors`` + ``EXPORT.json`` (e.g.
    ``fusion_model/weights/default`` for the shipped weights).
    """
    trainer = Trainer(cfg, out_dir, resume=resume, progress=progress)
    val = trainer.train()
    if export is not None and trainer.rank == 0:
        from fusion_model.checkpoint import load_fusion_model

        final = load_fusion_model(trainer.out / "model", body=trainer.body_model)
        save_checkpoint(export, final)
    if trainer.owns_group:
        import torch.distributed as dist

        # Every rank done before any tears the group down: a process that exits with Gloo's
        # threads still running (or mid-transfer to another rank) can abort at interpreter exit.
        dist.barrier()
        dist.destroy_process_group()
    return val


__all__ = ["TrainConfig", "Trainer", "train", "load_train_config", "default_indices", "plot_curves"]
