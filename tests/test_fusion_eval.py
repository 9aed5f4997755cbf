"""Evaluation: JSON schema of ``mvfuse eval``, metric definitions, and the shipped default's accuracy."""

import json

import pytest
import torch
from _fusion_helpers import run_cli, untrained_model

from fusion_model.checkpoint import WEIGHTS_DIR, save_checkpoint
from fusion_model.metrics import mpjpe, pa_mpjpe, procrustes_align

KEYS = {"mpjpe_mm", "pa_mpjpe_mm", "pve_mm", "root_err_mm", "orient_err_deg", "ms_per_frame"}



def test_eval_json_schema_on_a_tiny_run(tmp_path):
    save_checkpoint(tmp_path, untrained_model())
    rc, out = run_cli("eval", "--model", str(tmp_path), "--frames", "6", "--iterative-steps", "3", "--seed", "4", "--json")
    assert rc == 0
    r = json.loads(out)                                   # exactly one JSON object
    assert (r["views"], r["frames"], r["seed"]) == (2, 6, 4)
    for name in ("single_view", "naive", "iterative", "fusion"):
        assert KEYS <= set(r["methods"][name]), name
    assert "best_view_mpjpe_mm" in r["methods"]["single_view"]
    assert r["methods"]["single_view"]["best_view_mpjpe_mm"] <= r["methods"]["single_view"]["mpjpe_mm"] + 1e-6
    assert -1 <= r["methods"]["fusion"]["weight_error_corr"] <= 1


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
    assert m["fusion"]["mpjpe_mm"] < m["single_view"]["mpjpe_mm"], m
    assert m["fusion"]["mpjpe_mm"] < m["naive"]["mpjpe_mm"], m
    assert m["fusion"]["root_err_mm"] < 40 and m["fusion"]["orient_err_deg"] < 6, m
    assert m["fusion"]["weight_error_corr"] < 0, m


def test_iterative_fitting_recovers_exact_views():
    from fusion_model import load_fusion_model
    from fusion_model.evaluate import benchmark_batch, run_iterative, score
    from fusion_model.synth.errors import NO_ERRORS

    model = load_fusion_model()
    b = benchmark_batch(model, views=2, frames=16, seed=5, errors=NO_ERRORS)
    s = score(run_iterative(model, b), b, model)
    # From the rest pose to within about a centimetre of the truth: the baseline really fits.
    assert s["mpjpe_mm"] < 15 and s["root_err_mm"] < 10 and s["orient_err_deg"] < 4
