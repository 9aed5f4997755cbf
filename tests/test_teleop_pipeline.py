"""The teleop runtime with the real per-frame fusion pipeline: `mvfuse teleop` on a synthetic
capture streams the poses `mvfuse reconstruct` computes for that capture (up to the filter)."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from multiview.cli import build_parser

pytestmark = pytest.mark.slow


@functools.cache
def fusion_weights() -> str:
    """The shipped weights, or -- until they ship -- a fixed-seed untrained network (made once
    per test session): consistency between the live and the offline path does not depend on them."""
    from fusion_model.checkpoint import load_fusion_model

    try:
        load_fusion_model("default")
        return "default"
    except FileNotFoundError:
        import torch

        from fusion_model.body import load_body_arrays, load_body_model
        from fusion_model.checkpoint import save_checkpoint
        from fusion_model.fusion import FusionModel
        from fusion_model.network import FusionNet, NetworkConfig
        from fusion_model.train import default_indices

        torch.manual_seed(0)
        arrays = load_body_arrays("standin")
        net = FusionModel(FusionNet(NetworkConfig()), load_body_model("standin"), default_indices(arrays, 1000),
                          arrays=arrays)
        folder = Path(tempfile.mkdtemp(prefix="mvfuse_test_weights_"))
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
        return str(save_checkpoint(folder / "model", net)[0].with_suffix(""))


@pytest.fixture(scope="module")
def capture_and_model(tmp_path_factory):
    from multiview.synth_capture import SynthCaptureConfig, synth_capture

    root = tmp_path_factory.mktemp("teleop_pipe")
    synth_capture(root / "cap", SynthCaptureConfig(cameras=2, people=1, frames=45, seed=4))
    return root / "cap", fusion_weights()


def _teleop(cap, model, extra: list[str]) -> list:
    from multiview.cli.teleop import config_from_args
    from multiview.teleop.assembly import build_teleop
    from multiview.teleop.subscriber import StreamSubscriber

    args = build_parser().parse_args(["teleop", "--source", f"replay:{cap}", "--model", model,
                                      "--publish", "tcp://127.0.0.1:*", *extra])
    setup = build_teleop(config_from_args(args))
    rt = setup.runtime
    sub = StreamSubscriber(rt.publisher.endpoint)
    time.sleep(0.25)
    got, stop = [], threading.Event()

    def collect() -> None:
        while not stop.is_set():
            r = sub.recv(0.1)
            if r is not None:
                got.append(r)

    th = threading.Thread(target=collect, daemon=True)
    th.start()
    summary = rt.run(duration_s=3.0)
    stop.set()
    th.join()
    sub.close()
    return got, summary


def _reference_error(result, msg) -> list[tuple[float, float]]:
    """Per streamed person: (translation error m, root rotation error rad) to the offline result
    interpolated at msg.timestamp, for the nearest offline person. Pose parameters, not joints:
    offline, one shape is kept per person; live, each frame's fused shape is streamed."""
    from scipy.spatial.transform import Rotation, Slerp

    t = result.timestamps
    k = int(np.clip(np.searchsorted(t, msg.timestamp, side="right") - 1, 0, len(t) - 2))
    a = float(np.clip((msg.timestamp - t[k]) / (t[k + 1] - t[k]), 0.0, 1.0))
    out = []
    for p in msg.people:
        best = (np.inf, np.inf)
        for i in np.flatnonzero(result.valid[:, k]):
            for j in np.flatnonzero(result.valid[:, k + 1]):
                tr = (1 - a) * result.transl[i, k] + a * result.transl[j, k + 1]
                rots = Rotation.from_rotvec(np.stack([result.global_orient[i, k], result.global_orient[j, k + 1]]))
                rot = Slerp([0.0, 1.0], rots)([a])[0]
                e = (float(np.abs(p.transl - tr).max()),
                     float((rot.inv() * Rotation.from_quat(p.root_quat_wxyz, scalar_first=True)).magnitude()))
                best = min(best, e)
        out.append(best)
    return out


def test_stream_matches_reconstruct(capture_and_model, tmp_path):
    from multiview.reconstruct import ReconstructConfig, reconstruct

    cap, model = capture_and_model
    result = reconstruct(cap, tmp_path / "rec", model=model, progress=False,
                         config=ReconstructConfig(sync="timestamps", smooth_window_s=0.0)).result
    # Unfiltered, interpolating, unbounded: the stream is the offline per-frame fusion, interpolated in time.
    got, summary = _teleop(cap, model, ["--no-filter", "--mode", "interpolate", "--max-step", "0", "--max-turn", "0",
                                     "--max-joint-step", "0"])
    # A pause of the whole (shared) machine shows as a camera stall and a publisher resync; the
    # runtime reports both and carries on. Any other fault is a failure.
    assert set(summary["faults"]) <= {"camera_stalled:cam0", "camera_stalled:cam1", "publish_overrun"}, summary["faults"]
    msgs = [r.message for r in got if r.message.people and not r.message.stale]
    assert len(msgs) > 50 and not any(r.has_nan() for r in got)
    err = np.array([e for m in msgs for e in _reference_error(result, m)])
    assert np.percentile(err[:, 0], 95) < 1e-3 and np.percentile(err[:, 1], 95) < 1e-3, err.max(0)
    # 50 Hz: the arrival gaps are 20 ms (one pause makes one long gap, not a slower stream).
    gaps = np.diff([r.recv_time for r in got])
    assert abs(np.median(gaps) - 0.02) < 0.002 and np.mean(gaps < 0.03) > 0.9, np.percentile(gaps, [5, 50, 95])
    # Filtered and bounded: within the filter's lag of the offline poses when interpolating. The
    # default predicting mode also carries the filtered velocity's noise to the send time, away
    # from the offline per-frame poses (median root 3.0-3.7 cm, rotation 0.065-0.073 rad in
    # five runs; against the truth it is within 0.99-1.12x of the interpolating mode's error,
    # mvfuse bench publish), so its bounds are looser.
    for mode, root_m, rot_rad in (("interpolate", 0.03, 0.05), ("predict", 0.05, 0.1)):
        got, _ = _teleop(cap, model, ["--mode", mode])
        msgs = [r.message for r in got if r.message.people and not r.message.stale and r.message.timestamp > 0.3]
        assert len(msgs) > 30, (mode, len(msgs))
        med = np.median(np.array([e for m in msgs for e in _reference_error(result, m)]), axis=0)
        assert med[0] < root_m and med[1] < rot_rad, (mode, med)


def test_pipeline_fuses_a_frame_where_one_camera_saw_nobody(capture_and_model):
    """The live contract the runtime relies on: a camera with no detection (it missed the person,
    or stalled) gives a single-view body, not an error."""
    from multiview.capture import read_capture
    from multiview.pipeline import FusionPipeline
    from multiview.reconstruct import load_models

    cap_dir, model = capture_and_model
    cap = read_capture(cap_dir, progress=False)
    m = load_models(cap, model=model)
    pipe = FusionPipeline(cap.rig, m.fusion, m.bridge)
    k = next(k for k in range(cap.tracks["cam0"].num_frames) if cap.views("cam0", k))
    people = pipe.fuse_frame([cap.views("cam0", k), []], timestamp=0.0)
    assert len(people) == 1 and people[0].single_view and np.all(np.isfinite(people[0].joints))


def test_bench_publish_on_a_given_capture_with_frame_sets_that_fuse_nobody(tmp_path):
    """`mvfuse bench publish --capture DIR`: frame sets where nobody was seen are left out of the
    fused frames with their compute time, and a capture in the temp dir is named, not "synthetic"."""
    import pickle

    from multiview.bench.publish import fuse_capture, run
    from multiview.capture import read_capture
    from multiview.synth_capture import SynthCaptureConfig, synth_capture

    cap = tmp_path / "cap"
    synth_capture(cap, SynthCaptureConfig(cameras=2, people=1, frames=30, seed=3))
    model = fusion_weights()
    before = fuse_capture(read_capture(cap, progress=False), model, None)
    blank = (0, 1, 12)
    for cam in ("cam0", "cam1"):
        for k in blank:
            (cap / "cameras" / cam / "predictions" / f"{k:06d}.pkl").write_bytes(pickle.dumps([]))
    after = fuse_capture(read_capture(cap, progress=False), model, None)
    keep = ~np.isin(np.round(before.times * 30.0), blank)
    np.testing.assert_allclose(after.times, before.times[keep])
    assert len(after.compute_s) == len(after.times) == len(after.people)
    report = run(str(cap), model, None, 30, 50.0, [(0.03, 0.0)], 0.1, 0)
    assert report["capture"] == str(cap) and report["fused_frames"] == len(after.times)
