"""A real browser (headless Chromium) renders the viewer; frames of the timeline look different."""

from __future__ import annotations

import time

import numpy as np
import pytest

from multiview.viewer import InspectionApp, SceneContent
from multiview.viewer.browser import HeadlessBrowser, find_chromium, save_png

from test_viewer_scene import _result, _rig

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(find_chromium() is None, reason="Chromium not installed (.ci/run installs Debian's chromium)"),
]


def test_browser_renders_a_non_blank_scene_that_changes_with_the_frame(tmp_path) -> None:
    result = _result()
    app = InspectionApp(SceneContent(result, _rig()), port=0)
    try:
        with HeadlessBrowser(app.server, app.url) as browser:
            time.sleep(2.0)  # let the client build the scene
            first = browser.render()
            app.set_frame(result.num_frames - 1)
            time.sleep(1.0)
            last = browser.render()
    finally:
        app.stop()
    save_png(first, tmp_path / "frame_first.png")
    save_png(last, tmp_path / "frame_last.png")
    assert first.shape == (480, 720, 3)
    # Not blank: a flat canvas has (almost) one colour; the scene has grid, frustums and bodies.
    assert first.std() > 5.0 and len(np.unique(first.reshape(-1, 3), axis=0)) > 50
    changed = np.abs(first.astype(int) - last.astype(int)).max(axis=-1) > 30
    assert changed.mean() > 0.001, "moving the timeline did not change the rendered image"
