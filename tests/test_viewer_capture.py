"""The viewer on a synthetic capture: per-view inputs placed by the calibration, truth ghost, result errors."""

from __future__ import annotations

import numpy as np
import pytest

from multiview.synth_capture import SynthCaptureConfig, synth_capture
from multiview.viewer import InspectionApp
from multiview.viewer.loading import content_from_paths


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return synth_capture(tmp_path_factory.mktemp("cap") / "capture",
                         SynthCaptureConfig(cameras=2, people=2, frames=6, seed=3), progress=False)


def test_capture_inputs_land_on_the_true_bodies_in_the_world(capture) -> None:
    content = content_from_paths(capture.root)
    assert content.truth is not None and content.num_frames == 6
    fc = content.frame(3)
    assert set(fc.view_points) == {c.name for c in capture.rig}
    assert len(fc.truth_joints) == 2 and len(fc.truth_vertices) == 2
    true_centres = np.stack([v.mean(axis=0) for v in fc.truth_vertices])
    for name, dets in fc.view_points.items():
        assert 1 <= len(dets) <= 2  # the error model misses a view now and then
        for pts in dets:
            # Each camera-frame input, moved to the world by that camera's calibration, sits on a
            # true person: monocular depth errors reach ~0.5 m at 4 m, a wrong transform metres.
            d = np.sort(np.linalg.norm(true_centres - pts.mean(axis=0), axis=1))
            assert d[0] < 0.6 and d[0] < d[1], (name, d)
    np.testing.assert_allclose(fc.truth_joints[0], capture.truth.joints[0, 3], atol=1e-6)


def test_capture_only_view_builds_layers_and_moves_them(capture) -> None:
    app = InspectionApp(content_from_paths(capture.root), port=0)
    try:
        names = set(app.server.scene._handle_from_node_name)
        for cam in capture.rig:
            assert f"/cameras/{cam.name}" in names and f"/views/{cam.name}/p0" in names
        assert "/truth/0/mesh" in names and "/truth/1/skeleton" in names
        pts0 = np.array(app.scene.handles[f"/views/{capture.rig[0].name}/p0"].points)
        app.set_frame(5)
        pts5 = np.array(app.scene.handles[f"/views/{capture.rig[0].name}/p0"].points)
        assert pts0.shape == pts5.shape and np.abs(pts0 - pts5).max() > 1e-3
    finally:
        app.stop()
