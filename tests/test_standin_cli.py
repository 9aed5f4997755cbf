"""``mvfuse body standin`` and ``mvfuse body info``."""

from __future__ import annotations

import json

import numpy as np

from fusion_model.standin import standin_arrays
from multiview.cli import main


def test_standin_writes_the_model_and_a_preview(tmp_path, capsys):
    out, png = tmp_path / "standin.npz", tmp_path / "standin.png"
    assert main(["body", "standin", "-o", str(out), "--preview", str(png), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    ref = standin_arrays()
    assert summary["kind"] == "mvfuse-standin"
    assert summary["vertices"] == len(ref["v_template"]) and summary["faces"] == len(ref["f"])
    assert summary["joints"] == 24 and summary["betas"] == 10
    assert 1.65 <= summary["height_m"] <= 1.80
    assert png.stat().st_size > 10_000
    with np.load(out) as data:
        np.testing.assert_array_equal(data["weights"], ref["weights"])


def test_standin_refuses_to_overwrite_and_info_reads_back(tmp_path, capsys):
    out = tmp_path / "s.npz"
    assert main(["body", "standin", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "mvfuse-standin" in text and str(out.resolve()) in text and "NOT SMPL" in text
    assert main(["body", "standin", "-o", str(out)]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["body", "standin", "-o", str(tmp_path / "s.pkl")]) == 1
    assert ".npz" in capsys.readouterr().err
    assert main(["body", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "mvfuse-standin" and "stand-in" in info["description"]
    assert main(["body", "info", str(tmp_path / "missing.npz")]) == 1
    assert "missing.npz" in capsys.readouterr().err
