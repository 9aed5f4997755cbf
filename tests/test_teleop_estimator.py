"""Estimator adapters: SAM 3D Body dicts (real files from ../shared/mhr) become validated views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from multiview.predictions import PredictionError
from multiview.teleop.estimator import ReplayEstimator, Sam3dBodyEstimator
from multiview.teleop.sources import Frame

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "mhr"


def _frame(cam: str, k: int, image: bool = True) -> Frame:
    return Frame(cam, k, k / 30, 0.0, 0.0, image=np.zeros((890, 1920, 3), np.uint8) if image else None)


@pytest.mark.skipif(not (SHARED / "img_subj00.npz").exists(), reason="../shared/mhr reference predictions absent")
def test_sam3d_adapter_turns_estimator_dicts_into_views():
    dicts = [dict(np.load(SHARED / f"img_subj0{i}.npz")) for i in (0, 1)]
    calls = []

    def predict(image, K):
        calls.append((image.shape, K[0, 0]))
        return dicts

    K = np.array([[2535.27, 0, 960], [0, 2535.27, 445], [0, 0, 1]])
    est = Sam3dBodyEstimator(predict, {"a": K, "b": K})
    out = est.estimate([_frame("a", 3), None, ])
    assert out[1] is None and len(out[0]) == 2 and calls == [((890, 1920, 3), 2535.27)]
    v = out[0][1]
    np.testing.assert_allclose(v.vertices_cam, dicts[1]["pred_vertices"] + dicts[1]["pred_cam_t"], atol=1e-6)
    assert v.num_vertices == 18439 and v.source == "a#3[1]"
    bad = [{**dicts[0], "pred_cam_t": np.array([np.nan, 0.0, 3.0])}]
    with pytest.raises(PredictionError, match="pred_cam_t"):
        Sam3dBodyEstimator(lambda i, k: bad, {"a": K}).estimate([_frame("a", 0)])
    with pytest.raises(ValueError, match="no image"):
        est.estimate([_frame("a", 0, image=False)])


def test_sam3d_without_its_package_says_what_to_install():
    pytest.importorskip("torch")
    try:
        import sam_3d_body  # noqa: F401
        pytest.skip("sam_3d_body is installed here")
    except ImportError:
        pass
    with pytest.raises(ValueError, match="facebookresearch/sam-3d-body"):
        Sam3dBodyEstimator.from_package("ckpt.pt", "mhr", {})


def test_replay_estimator_lookup_and_delay():
    import time

    est = ReplayEstimator({"a": lambda k: [k], "b": lambda k: []}, delay_s=0.02)
    t0 = time.perf_counter()
    out = est.estimate([_frame("a", 7, False), _frame("b", 7, False), None])
    assert out == [[7], [], None] and time.perf_counter() - t0 >= 0.02
    with pytest.raises(KeyError, match="camera 'c'"):
        est.estimate([_frame("c", 0, False)])
