"""Shared fixtures for the fusion/synth tests: the stand-in body, a subsample, an untrained model."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@functools.cache
def standin():
    from fusion_model.body import BodyModel, load_body_arrays

    arrays = load_body_arrays("standin")
    return arrays, BodyModel(arrays)


@functools.cache
def indices(n: int = 300) -> np.ndarray:
    from fusion_model.subsample import surface_subsample

    arrays, _ = standin()
    return surface_subsample(arrays.v_template, arrays.faces, arrays.weights, n=n)


def untrained_model(n: int = 300, seed: int = 0, frame: str = "world", ray_view: bool = False):
    """A randomly initialised FusionModel (non-zero decoder so outputs depend on the input)."""
    from fusion_model.fusion import FusionModel
    from fusion_model.network import FusionNet, NetworkConfig

    torch.manual_seed(seed)
    net = FusionNet(NetworkConfig(num_points=n, hidden=64, feature=32, decoder_hidden=64, ray_view=ray_view))
    with torch.no_grad():
        net.decoder[-1].weight.normal_(0, 0.05)
    arrays, body = standin()
    return FusionModel(net, body, indices(n), frame, arrays=arrays).eval()


def synth_batch(n_frames: int = 16, views: int = 2, seed: int = 0, n: int = 300, **error_overrides):
    from dataclasses import replace

    from fusion_model.synth.errors import DEFAULT_ERRORS
    from fusion_model.synth.generator import SynthConfig, SynthGenerator

    arrays, _ = standin()
    errors = replace(DEFAULT_ERRORS, **error_overrides)
    gen = SynthGenerator(arrays, indices(n), SynthConfig(errors=errors), seed=seed)
    return gen.batch(n_frames, num_views=views)


def run_cli(*argv: str) -> tuple[int, str]:
    """``mvfuse ARGV...`` in this process: (exit code, what it printed)."""
    import contextlib
    import io

    from multiview.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(list(argv))
    return rc, out.getvalue()


CMU = SHARED / "motion" / "cmu_amp"


def real_motion_batch(model, clip: str = "cartwheel", step: int = 10, frames: int = 24, seed: int = 3):
    """Every ``step``-th frame of a real CMU clip (``../shared/motion/cmu_amp``, evaluation only),
    fitted to ``model``'s body, seen by 2 cameras with SAM 3D Body-level errors."""
    from dataclasses import replace
    from types import SimpleNamespace

    from fusion_model.evaluate import motion_batch
    from fusion_model.motion import fit_motion, read_amp
    from fusion_model.synth.errors import DEFAULT_ERRORS

    src = read_amp(CMU / f"{clip}.npz")
    src = replace(src, positions=src.positions[::step][:frames])
    fit = fit_motion(src, model.body)
    motion = SimpleNamespace(global_orient=fit.global_orient, body_pose=fit.body_pose, betas=fit.betas,
                             transl=fit.transl, fps=src.fps / step, name=clip)
    return motion_batch(model, motion, 2, seed=seed, errors=DEFAULT_ERRORS)
