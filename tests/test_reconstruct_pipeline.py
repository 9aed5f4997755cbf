"""The per-frame pipeline: the live path (Views, one frame, tracked) equals the batched offline path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _recon_helpers import shipped_weights, untrained_checkpoint
from fusion_model.body import load_body_model
from fusion_model.checkpoint import load_fusion_model
from multiview import FusionPipeline, TopologyBridge
from multiview.capture import read_capture
from multiview.pipeline import FrameArrays
from multiview.synth_capture import SynthCaptureConfig, synth_capture


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pipe")
    body = load_body_model("standin")
    weights = shipped_weights() or str(untrained_checkpoint(tmp / "w", body))
    sc = synth_capture(tmp / "capture", SynthCaptureConfig(cameras=3, people=2, frames=12, seed=9, layout="packed"), body)
    fusion = load_fusion_model(weights, body)
    return read_capture(sc.root), fusion, sc


def test_live_frames_equal_the_batch(setup) -> None:
    cap, fusion, sc = setup
    bridge = TopologyBridge.identity(fusion.body.num_vertices)
    live = FusionPipeline(cap.rig, fusion, bridge)
    offline = FusionPipeline(cap.rig, fusion, bridge)
    names = cap.rig.names
    T = cap.tracks[names[0]].num_frames
    frames = FrameArrays([np.asarray(cap.tracks[n].vertices) + np.asarray(cap.tracks[n].cam_t)[:, :, None] for n in names],
                         [np.asarray(cap.tracks[n].valid) for n in names])
    rows = offline.fuse_batch(frames)
    offline.track(rows, np.asarray(cap.tracks[names[0]].timestamps), offline.tracker, cap.rig)
    for t in range(T):
        people = live.fuse_frame([cap.views(n, t) for n in names], timestamp=float(cap.tracks[names[0]].timestamps[t]))
        mine = np.flatnonzero(rows.frame == t)
        assert len(people) == len(mine) == 2
        for person, r in zip(people, mine):
            assert person.person_id == rows.person_id[r]
            np.testing.assert_allclose(person.joints, rows.joints[r], atol=1e-5)
            assert list(person.detections) == list(rows.detections[r])
            assert person.view_weights.sum() == pytest.approx(1.0, abs=1e-5)
    assert {p.person_id for p in people} == {0, 1}


def test_bad_input_is_named(setup) -> None:
    cap, fusion, _ = setup
    pipe = FusionPipeline(cap.rig, fusion, TopologyBridge.identity(fusion.body.num_vertices))
    with pytest.raises(ValueError, match="expected detections for 3 cameras"):
        pipe.fuse_frame([cap.views("cam0", 0)], 0.0)
    with pytest.raises(ValueError, match="bridge .* maps to 10 vertices"):
        FusionPipeline(cap.rig, fusion, TopologyBridge.identity(10))
    # A detection holding NaN is dropped and counted, the frame still fuses.
    pts = np.asarray(cap.tracks["cam0"].vertices[:1]) + np.asarray(cap.tracks["cam0"].cam_t[:1])[:, :, None]
    pts[0, 0, pipe.source_ids[5]] = np.nan  # a vertex the network reads (others are never touched)
    frames = FrameArrays([pts] + [np.asarray(cap.tracks[n].vertices[:1]) + np.asarray(cap.tracks[n].cam_t[:1])[:, :, None]
                                  for n in ("cam1", "cam2")],
                         [np.asarray(cap.tracks[n].valid[:1]) for n in cap.rig.names])
    rows = pipe.fuse_batch(frames)
    assert rows.num_rows == 2 and np.isfinite(rows.joints).all()
    assert pipe.report.problems() == ["camera 'cam0': detections with NaN/inf points (dropped): 1"]


SHARED_MHR = Path(__file__).resolve().parents[1].parent / "shared" / "mhr"


@pytest.mark.skipif(not (SHARED_MHR / "mhr2smpl_mapping.npz").exists(), reason="../shared/mhr (MHR assets) absent")
def test_mhr_predictions_need_weights_for_smpl(setup) -> None:
    """Real SAM 3D Body (MHR) predictions bridge to SMPL's 6890 vertices: stand-in weights refuse them clearly."""
    cap, fusion, _ = setup
    bridge = TopologyBridge.from_mhr(SHARED_MHR / "mhr2smpl_mapping.npz", SHARED_MHR / "mhr_face_mask.ply")
    with pytest.raises(ValueError, match=r"maps to 6890 vertices but the fusion model's body \(mvfuse-standin\)"):
        FusionPipeline(cap.rig, fusion, bridge)
