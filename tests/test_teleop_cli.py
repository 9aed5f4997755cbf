"""`mvfuse teleop` options: source specs, clear errors, and a short synthetic run with --json."""

from __future__ import annotations

import json

import pytest

from multiview.cli import main
from multiview.teleop.sources import parse_source_spec


def test_source_specs():
    assert parse_source_spec("camera:0,1") == ("camera", ["0", "1"])
    assert parse_source_spec("camera:rtsp://a/x,rtsp://b/y") == ("camera", ["rtsp://a/x", "rtsp://b/y"])
    assert parse_source_spec("video:A.mp4,B.mp4") == ("video", ["A.mp4", "B.mp4"])
    assert parse_source_spec("realsense:123,456") == ("realsense", ["123", "456"])
    assert parse_source_spec("replay:/data/cap") == ("replay", ["/data/cap"])
    assert parse_source_spec("synthetic") == ("synthetic", ["10"])
    for bad, msg in (("webcam:0", "KIND"), ("camera:", "nothing given"), ("synthetic:x", "seconds")):
        with pytest.raises(ValueError, match=msg):
            parse_source_spec(bad)


@pytest.mark.parametrize("argv, msg", [
    (["--source", "replay:/nonexistent/capture"], "nonexistent"),
    (["--source", "camera:0,1"], "--rig is required"),
    (["--source", "synthetic:1", "--rate", "0"], "--rate must be > 0"),
    (["--source", "camera:0,1", "--estimator", "synthetic"], "use it with --source synthetic"),
])
def test_errors_are_clear(argv, msg, capsys):
    assert main(["teleop", *argv]) == 1
    assert msg in capsys.readouterr().err


@pytest.mark.slow
def test_synthetic_source_runs_and_reports_json(capsys, tmp_path):
    from test_teleop_pipeline import fusion_weights

    from multiview.result import load_result

    code = main(["teleop", "--source", "synthetic:1.5", "--model", fusion_weights(), "--publish",
                 "tcp://127.0.0.1:*", "--duration", "3", "--json", "--stats-out", str(tmp_path / "s.json"),
                 "--record", str(tmp_path / "session.npz")])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    summary = json.loads(out[-1])
    assert summary["counters"]["fused_frames"] >= 40 and summary["counters"]["published"] >= 90
    assert json.loads((tmp_path / "s.json").read_text())["counters"] == summary["counters"]
    assert (tmp_path / "s.png").exists()
    rec = load_result(tmp_path / "session.npz")
    assert rec.num_frames == summary["counters"]["fused_frames"] and rec.valid.any()
    assert rec.camera_names == ("cam0", "cam1") and rec.body_model == "mvfuse-standin"
    assert abs(rec.fps - 30.0) < 1.0
