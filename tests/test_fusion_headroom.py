"""`benchmarks/fusion_headroom.py` (lever-arm variances, raw-prediction bounds) and `fusion_robustness.py` runs."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from _recon_helpers import shipped_weights, untrained_checkpoint
from fusion_model import load_fusion_model
from fusion_model.body import load_body_model
from fusion_model.evaluate import benchmark_batch
from fusion_model.skeleton import PARENTS
from fusion_model.synth.errors import DEFAULT_ERRORS, NO_ERRORS

# The scripts import their shared helper as `python benchmarks/NAME.py` does: from their folder.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


@pytest.fixture(scope="module")
def headroom():
    import fusion_headroom

    return fusion_headroom


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    w = shipped_weights() or str(untrained_checkpoint(tmp_path_factory.mktemp("w"), load_body_model("standin")))
    return load_fusion_model(w).eval()


def _descends(k: int, a: int) -> bool:
    while k > 0:
        k = PARENTS[k]
        if k == a:
            return True
    return False


def test_one_noisy_joint_moves_only_its_descendants_by_their_lever_arms(headroom):
    joints = torch.randn(3, 24, 3, generator=torch.Generator().manual_seed(0))
    scale = torch.zeros(3, 2, 21)
    scale[:, 1, 0] = 2.0                                          # view 1, joint 1 (left hip)
    var = headroom.joint_position_variance(scale, joints)
    for k in range(24):
        expected = 4.0 * (joints[:, k] - joints[:, 1]).pow(2).sum(-1) if _descends(k, 1) else torch.zeros(3)
        torch.testing.assert_close(var[:, 1, k], expected)
    assert float(var[:, 0].abs().max()) == 0.0


def test_without_errors_every_bound_equals_one_view(headroom, model):
    b = benchmark_batch(model, 2, 8, 3, NO_ERRORS)
    bounds = headroom.raw_bounds(model, b, NO_ERRORS)
    one = bounds["one view"]
    for name, v in bounds.items():
        assert v == pytest.approx(one, abs=1e-3), name


def test_with_errors_the_oracle_beats_one_view_and_averaging_helps(headroom, model):
    b = benchmark_batch(model, 2, 32, 3, DEFAULT_ERRORS)
    bounds = headroom.raw_bounds(model, b, DEFAULT_ERRORS)
    one = bounds["one view"]
    assert 40 < one < 80                                          # SAM 3D Body-like monocular MPJPE
    assert bounds["oracle: the less wrong view per joint"] < bounds["plain average"] < one
    assert bounds["per-joint inverse variance (error model's own)"] < one


def test_robustness_script_runs_every_case(capsys):
    import fusion_robustness as mod

    threads = torch.get_num_threads()
    mod.main(["--frames", "3"])
    assert torch.get_num_threads() == threads                       # its one thread does not leak
    rows = capsys.readouterr().out.strip().splitlines()[1:]
    assert [r[:32].strip() for r in rows] == list(mod.CASES)
    for r in rows:
        numbers = [float(x) for x in r[32:].split()]
        assert len(numbers) == 4 and all(0 < x < 500 for x in numbers)
