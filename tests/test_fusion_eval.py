"""Evaluation: JSON schema of ``mvfuse eval``, metric definitions, and the shipped default's accuracy."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from _fusion_helpers import SHARED, run_cli, untrained_model

from fusion_model.checkpoint import WEIGHTS_DIR, save_checkpoint
from fusion_model.metrics import mpjpe, pa_mpjpe, procrustes_align

KEYS = {"mpjpe_mm", "mpjpe_p95_mm", "pa_mpjpe_mm", "pve_mm", "world_mm", "root_err_mm", "orient_err_deg", "ms_per_frame"}
METHODS = ("single_view_raw", "raw_naive_mean", "dlt", "single_view", "naive", "iterative", "fusion")


def _motion_file(path, frames=12):
    """A small AMASS-format motion (what ``mvfuse motion import`` writes): a bend and turn."""
    t = np.linspace(0, 1, frames)
    poses = np.zeros((frames, 72), np.float32)
    poses[:, 0] = np.pi / 2 + 0.8 * t                     # upright (SMPL y up -> world z up), bending over
    poses[:, 5] = 0.6 * t                                 # and turning
    poses[:, 3 * 4] = 1.2 * t                             # left knee
    trans = np.stack([0.3 * t, 0 * t, 0.9 + 0 * t], 1).astype(np.float32)
    np.savez(path, poses=poses, trans=trans, betas=np.zeros(10, np.float32), mocap_framerate=30.0)
    return path


def test_eval_json_schema_on_a_tiny_run(tmp_path):
    save_checkpoint(tmp_path, untrained_model())
    clip = _motion_file(tmp_path / "bend.npz")
    rc, out = run_cli("eval", "--model", str(tmp_path), "--frames", "6", "--iterative-steps", "3", "--seed", "4",
                      "--motion", str(clip), "--json")
    assert rc == 0
    r = json.loads(out)                                   # exactly one JSON object
    assert (r["views"], r["frames"], r["seed"]) == (2, 6, 4)
    for name in METHODS:
        assert KEYS <= set(r["methods"][name]), name
        assert KEYS | {"jitter_mm"} <= set(r["real"]["bend"]["methods"][name]), name
    assert r["real"]["bend"]["frames"] == 12 and r["real"]["bend"]["fps"] == 30.0
    assert set(r["real_mean"]) == set(r["real"]["bend"]["methods"])
    # DLT has no surface or orientation; the procedural set has no time (its frames are independent).
    assert np.isnan(r["methods"]["dlt"]["pve_mm"]) and "jitter_mm" not in r["methods"]["fusion"]
    assert "best_view_mpjpe_mm" in r["methods"]["single_view"]
    assert r["methods"]["single_view"]["best_view_mpjpe_mm"] <= r["methods"]["single_view"]["mpjpe_mm"] + 1e-6
    assert -1 <= r["methods"]["fusion"]["weight_error_corr"] <= 1
    # Smoothed over time only where frames are consecutive (the clip), not on the procedural set.
    assert "fusion_smoothed" in r["real"]["bend"]["methods"] and "fusion_smoothed" not in r["methods"]
    # The worst frames' error is at least the mean (a percentile near the top of 6 frames).
    assert all(m["mpjpe_p95_mm"] >= m["mpjpe_mm"] for m in r["methods"].values())


def test_metrics_against_closed_forms():
    torch.manual_seed(0)
    j = torch.randn(4, 24, 3)
    # A translated copy: MPJPE 0 (root-aligned); a rotated, scaled, shifted copy: PA-MPJPE 0.
    assert float(mpjpe(j + 1.0, j).max()) < 1e-6
    from fusion_model.rotations import axis_angle_to_matrix

    R = axis_angle_to_matrix(torch.tensor([0.3, -0.2, 0.5]))
    moved = 1.7 * j @ R.T + torch.tensor([1.0, 2.0, 3.0])
    assert float(pa_mpjpe(moved, j).max()) < 1e-5
    torch.testing.assert_close(procrustes_align(moved, j), j, atol=1e-5, rtol=0)
    # A constant 1 cm offset on every joint but the root: MPJPE = 23/24 cm.
    off = j.clone()
    off[:, 1:, 0] += 0.01
    torch.testing.assert_close(mpjpe(off, j), torch.full((4,), 0.01 * 23 / 24))


def test_shipped_default_beats_single_views_on_held_out_data():
    assert (WEIGHTS_DIR / "default.safetensors").exists(), "the package must ship default weights"
    from fusion_model import load_fusion_model
    from fusion_model.evaluate import evaluate

    r = evaluate(load_fusion_model(), views=2, frames=48, seed=7, iterative_steps=0)
    m = r["methods"]
    assert m["fusion"]["mpjpe_mm"] < 0.8 * m["single_view_raw"]["mpjpe_mm"], m
    assert m["fusion"]["mpjpe_mm"] < m["raw_naive_mean"]["mpjpe_mm"], m
    assert m["fusion"]["mpjpe_mm"] < m["single_view"]["mpjpe_mm"], m
    assert m["fusion"]["mpjpe_mm"] < m["naive"]["mpjpe_mm"], m
    assert m["fusion"]["root_err_mm"] < 40 and m["fusion"]["orient_err_deg"] < 6, m
    # The better view (lower single-view error) gets the larger weight more often than not.
    assert m["fusion"]["weight_error_corr"] < 0 and m["fusion"]["better_view_weight_share"] > 0.55, m


def test_iterative_fitting_recovers_exact_views():
    from fusion_model import load_fusion_model
    from fusion_model.evaluate import benchmark_batch, run_iterative, score
    from fusion_model.synth.errors import NO_ERRORS

    model = load_fusion_model()
    b = benchmark_batch(model, views=2, frames=16, seed=5, errors=NO_ERRORS)
    s = score(run_iterative(model, b), b, model)
    # From the rest pose to within about a centimetre of the truth: the baseline really fits.
    assert s["mpjpe_mm"] < 15 and s["root_err_mm"] < 10 and s["orient_err_deg"] < 4


SHARED_CMU = SHARED / "motion" / "cmu_amp"


@pytest.mark.skipif(not (SHARED_CMU / "dance.npz").exists(), reason="../shared/motion/cmu_amp (real CMU clips) absent")
def test_shipped_default_beats_the_plain_baselines_on_real_motion():
    # 90 consecutive frames of real dancing (evaluation only: never trained on), two cameras,
    # the SAM 3D Body-level error model: better than the views' plain mean on every joint metric,
    # far better in the world frame (the root comes from the rays), and much steadier.
    from types import SimpleNamespace

    from fusion_model import load_fusion_model
    from fusion_model.evaluate import evaluate_batch, motion_batch
    from fusion_model.motion import fit_motion, read_amp

    model = load_fusion_model()
    src = read_amp(SHARED_CMU / "dance.npz")
    src = replace(src, positions=src.positions[300:390])
    fit = fit_motion(src, model.body)
    clip = SimpleNamespace(global_orient=fit.global_orient, body_pose=fit.body_pose, betas=fit.betas,
                           transl=fit.transl, fps=src.fps, name="dance")
    m = evaluate_batch(model, motion_batch(model, clip, views=2, seed=3), iterative_steps=0)
    fused, mean, raw = m["fusion"], m["raw_naive_mean"], m["single_view_raw"]
    assert fused["mpjpe_mm"] < 0.95 * mean["mpjpe_mm"] and fused["mpjpe_mm"] < 0.75 * raw["mpjpe_mm"], m
    assert fused["pa_mpjpe_mm"] < mean["pa_mpjpe_mm"] and fused["world_mm"] < 0.5 * mean["world_mm"], m
    assert fused["jitter_mm"] < 0.5 * raw["jitter_mm"], m
