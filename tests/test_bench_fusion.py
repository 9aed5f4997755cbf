"""``mvfuse bench fusion`` at tiny sizes: which key holds which runtime's measurement (no timing asserted)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


def test_keys_name_the_runtime_they_measured():
    """One runtime benchmarked: its keys unprefixed; the torch path's fit and network parts keep
    ``torch_`` (measured in torch whichever runtime), and the speedup is the report's own ratio."""
    pytest.importorskip("onnxruntime")
    from multiview.bench.fusion import run

    r = run(repeats=3, batch=8, fit_frames=2, fit_steps=2, n_threads=1, runtime="onnxruntime")
    assert {"ms_per_frame_p50", "ms_per_frame_p99", "frames_per_s_batched", "torch_surface_fit_ms_p50",
            "torch_network_ms_p50"} <= set(r)
    assert not any(k.startswith("onnxruntime_") for k in r) and r["runtime"] == "onnxruntime" and r["onnxruntime"]
    assert r["speedup_vs_iterative"] == pytest.approx(r["iterative_ms_per_frame"] * r["frames_per_s_batched"] / 1e3)
    assert "(onnxruntime)" in r["speedup_vs_iterative_basis"]
