"""The demo and the offline demo script run end to end; exports load back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from _recon_helpers import shipped_weights, untrained_checkpoint
from fusion_model.body import load_body_model
from fusion_model.synth.amass import read_amass


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> str:
    return shipped_weights() or str(untrained_checkpoint(tmp_path_factory.mktemp("w"), load_body_model("standin")))


def test_offline_demo_script_quick(tmp_path: Path, weights: str, capsys) -> None:
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "demos" / "offline_reconstruction.py"
    spec = importlib.util.spec_from_file_location("offline_reconstruction", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--quick", "--out", str(tmp_path), "--model", weights]) == 0
    out = capsys.readouterr().out
    assert "fused:" in out and (tmp_path / "result.npz").exists()


@pytest.mark.slow
def test_demo_writes_everything_and_reports_accuracy(tmp_path: Path, weights: str) -> None:
    from multiview.cli import main

    from multiview.demo import run_demo

    report = run_demo(tmp_path, model=weights)
    d = report.as_dict()
    json.dumps(d)  # one JSON object
    assert set(d["exports"]) == {"amass", "bvh", "csv", "json", "glb"}
    for paths in d["exports"].values():
        assert all(Path(p).is_file() for p in paths)
    assert report.fused.root_mm < 0.5 * min(a.root_mm for a in report.inputs.values())
    # The AMASS export, read back and posed by the body model, gives the result's joints.
    body = load_body_model("standin")
    from multiview.result import load_result

    res = load_result(report.result)
    m = read_amass(report.exports["amass"][0])
    j = body.joints(torch.tensor(m.global_orient, dtype=torch.float32), torch.tensor(m.body_pose, dtype=torch.float32),
                    torch.tensor(m.betas, dtype=torch.float32), torch.tensor(m.transl, dtype=torch.float32),
                    rotation="axis_angle").numpy()
    v = np.flatnonzero(res.valid[0])
    np.testing.assert_allclose(j, res.joints[0, v[0]:v[0] + len(j)], atol=1e-4)
    # The CLI exports the same result.
    assert main(["export", str(report.result), "--to", "csv", "-o", str(tmp_path / "j.csv")]) == 0


@pytest.mark.slow
@pytest.mark.skipif(shipped_weights() is None, reason="fusion weights are not shipped (fusion_model/weights/default.*)")
def test_mvfuse_demo_json_with_the_shipped_weights(tmp_path: Path, capsys) -> None:
    from multiview.cli import main

    assert main(["demo", "--json", "--out", str(tmp_path)]) == 0
    d = json.loads(capsys.readouterr().out)
    fused, inputs = d["accuracy"]["fused"], d["accuracy"]["input_monocular"]
    assert fused["frames"] >= 80
    assert fused["mpjpe_mm"] < min(a["mpjpe_mm"] for a in inputs.values())
    assert fused["root_mm"] < 0.5 * min(a["root_mm"] for a in inputs.values())
    assert d["viewer_url"] is None and Path(d["result"]).is_file()
