"""``mvfuse teleop --rig auto``: the rig calibrated from the person during a live run, end to end.

A synthetic two-camera capture (SAM 3D Body-level errors, known rig) replayed at half its pace:
until the calibration the stream carries camera 0's bodies flagged single-view, then fused bodies;
the rig written beside the stats is the true one within the person calibration's thresholds.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from multiview.teleop.autorig import provisional_cam_from_world
from multiview.teleop.config import AutoRig, parse_rig_spec


def test_rig_spec():
    assert parse_rig_spec("rig.toml") == "rig.toml" and parse_rig_spec(None) is None
    assert parse_rig_spec("auto") == AutoRig() and AutoRig().seconds == 10.0
    assert parse_rig_spec("auto:4.5").seconds == 4.5
    for bad, msg in (("auto:x", "auto:SECONDS"), ("auto:0.5", r"\[1, 600\]")):
        with pytest.raises(ValueError, match=msg):
            parse_rig_spec(bad)


def test_provisional_world_of_a_level_camera():
    """A body seen by a level camera: its lowest point lands on z = 0, its centroid above the
    origin, the camera on the +x axis at its height above that point (a rigid change of frame)."""
    from calib import Camera
    from multiview.predictions import View

    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.2, (200, 3)) + [0.4, 0.3, 3.0]  # camera frame (y down), 3 m ahead
    v = View.in_camera_frame(pts, pts[:24], np.zeros((24, 2)), np.zeros(4))
    R, t = provisional_cam_from_world(v)
    cam = Camera("c", 640, 480, np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]]), np.zeros(0), R, t)
    w = cam.to_world(pts.astype(np.float32).astype(np.float64))
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert abs(w[:, 2].min()) < 1e-5 and np.allclose(w.mean(0)[:2], 0, atol=1e-5)
    c, m = cam.center, pts.mean(0)
    # The camera: above the lowest point (the largest image-down coordinate) by that coordinate,
    # at the centroid's horizontal distance, on +x.
    assert np.allclose(c, [np.hypot(m[0], m[2]), 0.0, pts[:, 1].max()], atol=1e-5), c


@pytest.fixture(scope="module")
def walking_capture(tmp_path_factory):
    from multiview.synth_capture import SynthCaptureConfig, synth_capture

    # Seed 2 walks about 1.4 x 0.5 m (tests/test_calib_person.py); 12 s: 10 s to calibrate on, the rest fused.
    return synth_capture(tmp_path_factory.mktemp("autorig") / "cap",
                         SynthCaptureConfig(cameras=2, frames=360, seed=2, layout="packed"))


@pytest.mark.slow
def test_compiled_graphs_are_prepared_before_the_live_loop():
    # Both rigs' single-frame graphs when the live calibration is built: the provisional one-camera
    # rig's and the calibrated rig's, so that no export runs on the calibration thread beside the
    # live fusion and no live frame waits for a compile; an engine without prepare is fine.
    from multiview.teleop.autorig import LiveCalibration

    class Engine:
        def __init__(self):
            self.prepared = []

        def prepare(self, views):
            self.prepared.append(views)

    engine = Engine()
    LiveCalibration(engine, ["a", "b", "c"], "body", AutoRig())
    assert engine.prepared == [1, 3]
    LiveCalibration(object(), ["a", "b"], "body", AutoRig())


def test_live_calibration_then_fusion(walking_capture, tmp_path):
    from calib.io import load_rig
    from calib.person import rig_errors
    from multiview.teleop.assembly import build_teleop
    from multiview.teleop.config import FusionConfig, PublishConfig, SourceConfig, TeleopConfig
    from multiview.teleop.subscriber import StreamSubscriber
    from test_teleop_pipeline import fusion_weights
    from test_teleop_runtime import collect

    out = tmp_path / "teleop_stats.rig.toml"
    # Half the real pace: the work thread (about 35 ms a set with the shipped fit network on a loaded
    # 2-core machine) then keeps up with every set, so the window holds all 300 frames of 10 s.
    cfg = TeleopConfig(SourceConfig(f"replay:{walking_capture.root}", speed=0.5, loop=True),
                       rig=AutoRig(seconds=10.0, output=out), fusion=FusionConfig(model=fusion_weights()),
                       publish=PublishConfig("tcp://127.0.0.1:*"), record=True)
    switched = []
    setup = build_teleop(cfg, on_calibrated=lambda cal: switched.append(time.time()))  # the receive clock
    rt, live = setup.runtime, setup.live_calibration
    assert setup.rig is None and live is not None
    got, stop = [], threading.Event()
    with StreamSubscriber(rt.publisher.endpoint) as sub:
        th = collect(sub, stop, got)
        time.sleep(0.2)
        rt.start()
        try:
            deadline = time.monotonic() + 90.0
            while not switched and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(2.0)
        finally:
            rt.stop()
            stop.set()
            th.join()
    assert switched, f"not calibrated within 90 s; faults {rt.stats.faults.counts}"
    cal = live.calibrated
    # The rig: written beside the stats, the true one within the thresholds (the same
    # frames offline, tests/test_calib_person.py: 0.74 deg, 1.2 cm, 0.3 %; fed every set of this
    # window directly: 0.78 deg, 1.0 cm).
    assert cal.path == out and load_rig(out).names == ["cam0", "cam1"]
    e = rig_errors(load_rig(out), walking_capture.rig)
    assert cal.frame_sets > 270, cal.frame_sets
    assert max(e["relative_rotation_deg"].values()) < 1.0, e
    assert max(e["center_m"].values()) < 0.03, e
    assert abs(e["scale"] - 1) < 0.05, e
    # 1.05 deg measured (the offline calibration of the same walk: 1.1; the torso-axis rule before: 2.2).
    assert e["gravity_deg"] < 1.5, e
    # Then the window's split-half check on the same thread: halves close (errors independent per
    # frame: 1.7 deg offline on this walk), no rig_auto_uncertain fault.
    from multiview.teleop.autorig import CHECK_WARN_DEG

    live.wait(120)
    assert live.check is not None and 0 < live.check.rotation_deg < CHECK_WARN_DEG, live.check
    assert "rig_auto_uncertain" not in rt.stats.faults.counts
    # The stream: single-view bodies from camera 0 before, fused bodies after the switch.
    with_people = [r for r in got if r.message.people]
    before = [r for r in with_people if r.recv_time < switched[0]]
    # After it, once the provisional ids are no longer held (hold_s 0.5 s) and the lag has passed.
    after = [r for r in with_people if r.recv_time > switched[0] + 1.0]
    assert len(before) > 300 and len(after) > 30, (len(before), len(after))
    assert all(p.single_view and p.view_weights[1] == 0 for r in before for p in r.message.people)
    flags = [(p.person_id, p.single_view, p.stale) for r in after for p in r.message.people]
    # Mostly fused (0.82-1.0 measured): where the 2 s after the switch fall in the looping replay
    # depends on how long the calibration took, and single-view frames of the capture stay so.
    fused = [f for f in flags if not f[1]]
    assert len(fused) > 30 and len(fused) > 0.6 * len(flags), (len(fused), len(flags))
    assert not any(r.has_nan() for r in got)
    # The provisional world stands the body up: pelvis about a metre above its floor.
    z = np.median([p.root_position[2] for r in before for p in r.message.people])
    assert 0.6 < z < 1.3, z
    # The recording holds the calibrated world's frames only.
    assert setup.recorder is not None and 0 < len(setup.recorder) < rt.stats.counters["fused_frames"]
