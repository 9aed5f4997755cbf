"""The viewer's scene: one frustum per camera, one body per person, per-view layers; frames move them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib import Camera, Rig
from calib.simulate import look_at
from fusion_model.skeleton import BONES
from multiview.result import Result
from multiview.viewer import InspectionApp, SceneContent


def _rig() -> Rig:
    K = np.array([[900.0, 0, 640], [0, 900, 360], [0, 0, 1]])
    cams = []
    for i, c in enumerate([np.array([3.0, 0, 1.5]), np.array([0, 3.0, 1.5])]):
        R, t = look_at(c, np.array([0, 0, 1.0]))
        cams.append(Camera(f"cam{i}", 1280, 720, K, np.zeros(5), R, t))
    return Rig(tuple(cams), "floor")


def _result(P: int = 2, T: int = 6) -> Result:
    rng = np.random.default_rng(0)
    joints = rng.normal(0, 0.3, (P, T, 24, 3)).astype(np.float32)
    joints[..., 2] += 1.0
    joints += np.linspace(0, 1, T, dtype=np.float32)[None, :, None, None] * np.array([1, 0, 0], np.float32)
    valid = np.ones((P, T), bool)
    valid[1, 2] = False
    w = rng.uniform(size=(P, T, 2)).astype(np.float32)
    w /= w.sum(-1, keepdims=True)
    z = np.zeros
    return Result(np.arange(T) / 30.0, ("cam0", "cam1"), np.arange(P) + 10, valid, z((P, T), bool),
                  z((P, T, 3), np.float32), z((P, T, 21, 3), np.float32), z((P, T, 10), np.float32),
                  joints[:, :, 0].copy(), joints, w, "test", "", 30.0)


@pytest.fixture
def app():
    result = _result()

    def views(t: float) -> dict[str, tuple[np.ndarray, ...]]:
        k = int(round(t * result.fps))
        return {n: tuple(result.joints[p, k] + 0.01 * c for p in range(2)) for c, n in enumerate(("cam0", "cam1"))}

    # The truth is the result moved 2 cm: root-aligned errors are zero, roots match people.
    truth = dataclasses.replace(result, joints=result.joints + 0.02, valid=np.ones_like(result.valid))
    content = SceneContent(result, _rig(), views_fn=views, truth=truth)
    a = InspectionApp(content, port=0)
    yield a
    a.stop()


def test_scene_holds_one_frustum_per_camera_one_body_per_person_and_view_layers(app: InspectionApp) -> None:
    registered = set(app.server.scene._handle_from_node_name)  # viser's own registry of live nodes
    for name in ("/cameras/cam0", "/cameras/cam1", "/people/10/skeleton", "/people/11/skeleton",
                 "/views/cam0/p0", "/views/cam1/p1", "/truth/0/skeleton", "/grid"):
        assert name in registered, name
    assert len([n for n in registered if n.count("/") == 2 and n.startswith("/cameras/")]) == 2


def test_frustum_sits_at_the_camera_centre_with_camera_to_world_rotation(app: InspectionApp) -> None:
    from scipy.spatial.transform import Rotation

    cam = app.content.rig["cam1"]
    h = app.scene.handles["/cameras/cam1"]
    np.testing.assert_allclose(h.position, cam.center, atol=1e-6)
    q = np.asarray(h.wxyz)
    R_world_from_cam = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(R_world_from_cam, cam.R.T, atol=1e-6)


def test_frame_change_moves_bodies_and_views_and_hides_invalid(app: InspectionApp) -> None:
    sk = app.scene.handles["/people/10/skeleton"]
    before = np.array(sk.points)
    app.set_frame(4)
    after = np.array(sk.points)
    assert app.scene.frame_index == 4 and int(app.slider.value) == 4
    parents = [p for p, _ in BONES]
    np.testing.assert_allclose(after[:, 0], app.content.result.joints[0, 4, parents], atol=1e-6)
    assert np.abs(after - before).max() > 0.1
    app.set_frame(2)
    assert app.scene.handles["/people/11/skeleton"].visible is False
    assert app.scene.handles["/people/10/skeleton"].visible is True
    assert "not seen" in app.panel.content


def test_panel_lists_view_weights_and_errors_and_worst_frame(app: InspectionApp) -> None:
    app.set_frame(1)
    w = app.content.result.view_weights[0, 1]
    assert f"{w[0]:.2f}" in app.panel.content and f"{w[1]:.2f}" in app.panel.content
    assert "mm" in app.panel.content
    errs = app.content.per_frame_error_mm()
    # Truth is the result shifted by 2 cm everywhere: root-aligned error is zero.
    np.testing.assert_allclose(errs, 0.0, atol=1e-3)


def test_toggles_hide_layers_and_cameras(app: InspectionApp) -> None:
    app.scene.camera_visible["cam0"] = False
    app.scene.layer_visible["skeletons"] = False
    app.scene.refresh()
    assert app.scene.handles["/cameras/cam0"].visible is False
    assert app.scene.handles["/views/cam0/p0"].visible is False
    assert app.scene.handles["/views/cam1/p0"].visible is True
    assert app.scene.handles["/people/10/skeleton"].visible is False


def test_recording_round_trips_to_bytes_and_html(app: InspectionApp, tmp_path) -> None:
    rec = app.record(tmp_path / "out.viser")
    html = app.record(tmp_path / "out.html")
    assert rec.stat().st_size > 1000 and (tmp_path / "index.html").is_file()
    assert "__VISER_EMBED_DATA__" in html.read_text()


def test_rig_only_view() -> None:
    a = InspectionApp(SceneContent(None, _rig()), port=0)
    try:
        assert "/cameras/cam0" in a.scene.handles and not any(k.startswith("/people") for k in a.scene.handles)
    finally:
        a.stop()


def test_result_camera_missing_from_rig_is_a_clear_error() -> None:
    rig = _rig().subset(["cam0"])
    with pytest.raises(ValueError, match="cam1"):
        SceneContent(_result(), rig)


def test_camera_labels_show_the_rms_that_calibrate_records() -> None:
    rig = _rig()
    rig = Rig(rig.cameras, rig.world_origin, {"rms_px.cam0": "0.4169"})  # as `mvfuse calibrate rig` writes it
    a = InspectionApp(SceneContent(None, rig), port=0)
    try:
        assert a.scene.handles["/cameras/cam0/label"].text == "cam0  0.42 px"
        assert a.scene.handles["/cameras/cam1/label"].text == "cam1"
    finally:
        a.stop()
