"""demos/viser_inspection.py runs end to end in quick mode and shows a scene that moves."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from multiview.viewer.browser import find_chromium

DEMO = Path(__file__).resolve().parents[1] / "demos" / "viser_inspection.py"


@pytest.mark.slow
def test_viser_demo_quick(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location("viser_demo", DEMO)
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    report = demo.main(["--quick", "--out", str(tmp_path)])
    assert report["frames"] == 30 and isinstance(report["worst_frame"], int)
    assert Path(report["result"]).is_file()
    if find_chromium() is None:
        assert Path(report["html"]).stat().st_size > 100_000
        return
    first, last = (cv2.imread(p) for p in report["pictures"])
    assert first.std() > 5.0
    assert (np.abs(first.astype(int) - last.astype(int)).max(axis=-1) > 30).mean() > 0.001
