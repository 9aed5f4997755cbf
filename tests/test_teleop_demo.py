"""demos/teleop_two_cameras.py runs end to end (quick mode) and streams what it promises."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from test_teleop_pipeline import fusion_weights

DEMO = Path(__file__).resolve().parents[1] / "demos" / "teleop_two_cameras.py"


@pytest.mark.slow
def test_demo_quick(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("teleop_demo", DEMO)
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    report = demo.main(["--quick", "--model", fusion_weights()])
    # A path printed and then deleted at exit must say so (issue 19).
    for line in capsys.readouterr().out.splitlines():
        gone = [w for w in line.split() if w.startswith("/") and not Path(w).exists()]
        assert not gone or "removed at exit" in line, line
    assert report["received"] >= 0.9 * 50 * 2.0 - 5
    # 50 Hz ticks, plus each fresh fused frame sent at once (the default predicting mode): at most 80 Hz.
    assert 45 < report["rate_hz"] < 80 and report["nan"] == 0
    assert report["with_person"] > 60 and report["fused_frames"] > 50
