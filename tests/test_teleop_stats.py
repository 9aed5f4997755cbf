"""Runtime statistics: fixed-bin histogram percentiles against numpy, fault counting, files at exit."""

from __future__ import annotations

import json
import logging

import numpy as np

from multiview.teleop.stats import Histogram, RuntimeStats


def test_histogram_percentiles_match_numpy_within_bin_width():
    rng = np.random.default_rng(0)
    x = rng.lognormal(mean=0.5, sigma=1.2, size=20000)  # ms, spanning decades
    h = Histogram()
    for v in x:
        h.add(v)
    for q in (1, 50, 90, 99, 99.9):
        assert abs(h.percentile(q) / np.percentile(x, q) - 1) < 0.025, q
    assert h.min == x.min() and h.max == x.max() and h.n == len(x)
    assert np.isclose(h.total / h.n, x.mean())
    assert np.isnan(Histogram().percentile(50))


def test_faults_logged_once_and_counted(caplog):
    s = RuntimeStats()
    with caplog.at_level(logging.WARNING, logger="mvfuse.teleop"):
        for i in range(5):
            s.faults.report("estimator_error", f"boom {i}")
        s.faults.report("camera_stalled:left", "no frame")
    assert s.faults.counts == {"estimator_error": 5, "camera_stalled:left": 1}
    assert len(caplog.records) == 2 and "boom 0" in caplog.records[0].getMessage()
    assert s.faults.summary_lines()[1] == "estimator_error: 5x (first: boom 0)"


def test_summary_and_files(tmp_path):
    s = RuntimeStats()
    for v in (1.0, 2.0, 3.0):
        s.record("fuse", v)
    s.incr("fused_frames", 3)
    s.save(tmp_path / "stats.json", tmp_path / "stats.png")
    d = json.loads((tmp_path / "stats.json").read_text())
    assert d["counters"] == {"fused_frames": 3} and d["latency_ms"]["fuse"]["count"] == 3
    assert abs(d["latency_ms"]["fuse"]["p50"] - 2.0) < 0.05
    assert (tmp_path / "stats.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "fuse 2.0/" in s.live_line(("fuse",))
