"""``mvfuse bench body`` runs end to end and reports ours and smplx's timings side by side (no timing asserted)."""

from __future__ import annotations

import json

import pytest

from fusion_model.body.synthetic import random_body_arrays
from multiview.bench.body import run
from multiview.cli import main


def test_report_has_every_case_for_both_implementations():
    pytest.importorskip("smplx")
    report = run(random_body_arrays(num_vertices=500, num_faces=100), (1, 2), repeats=3, large_batch=8, large_repeats=1)
    cases = {(r["case"], r["batch"], r["threads"], r["impl"]) for r in report["results"]}
    want = {(c, b, t, i) for c, b in (("joints", 1), ("vertices", 1), ("vertices", 8))
            for t in (1, 2) for i in ("mvfuse", "smplx")}
    assert cases == want
    assert all(r["median_ms"] > 0 and r["bodies_per_s"] > 0 for r in report["results"])
    assert set(report["speedup_vs_smplx"]) == {f"{c}_b{b}_t{t}" for c, b, t, _ in want}
    assert report["model"]["num_vertices"] == 500 and report["smplx"]


def test_cli_json_is_one_object(capsys):
    assert main(["bench", "body", "--model", "random", "--batch", "4", "--repeats", "2", "--threads", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["benchmark"] == "body" and report["threads"] == [1]
    assert "random SMPL-sized" in report["note"]
