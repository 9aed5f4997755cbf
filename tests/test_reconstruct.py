"""Offline reconstruction of synthetic captures with known truth: accuracy, identities, sync, resume, faults."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from _recon_helpers import shipped_weights, untrained_checkpoint
from fusion_model.body import load_body_model
from fusion_model.synth.errors import DEFAULT_ERRORS
from multiview.reconstruct import ReconstructConfig, Reconstruction, ReconstructError, reconstruct
from multiview.result import load_result
from multiview.synth_capture import SynthCaptureConfig, input_accuracy, match_people, result_accuracy, synth_capture


@pytest.fixture(scope="module")
def body():
    return load_body_model("standin")


@pytest.fixture(scope="module")
def weights(tmp_path_factory, body) -> str:
    """The shipped weights when present, else an untrained checkpoint (root/identity tests only need geometry)."""
    return shipped_weights() or str(untrained_checkpoint(tmp_path_factory.mktemp("weights"), body))


def _capture(tmp: Path, body, **kw):
    cfg = SynthCaptureConfig(**{"frames": 40, "layout": "packed", **kw})
    return synth_capture(tmp / "capture", cfg, body)


@pytest.mark.parametrize("cameras", [2, 4])
def test_two_people_root_far_better_than_single_view(tmp_path: Path, body, weights: str, cameras: int) -> None:
    sc = _capture(tmp_path, body, cameras=cameras, people=2, seed=cameras)
    rep = reconstruct(sc.root, tmp_path / "r.npz", model=weights, progress=False)
    res = load_result(tmp_path / "r.npz")
    assert res.num_people == 2 and len(match_people(res, sc.truth)) == 2
    fused = result_accuracy(res, sc.truth)
    inputs = input_accuracy(sc.root, sc.truth, body)
    best_input_root = min(a.root_mm for a in inputs.values())
    # Roots come from the calibrated rays: measured about 20-30 mm against about 200 mm monocular.
    assert fused.root_mm < 0.35 * best_input_root, (fused, inputs)
    assert fused.frames >= 0.9 * 2 * 40
    assert rep.summary()["people"] == 2


@pytest.mark.skipif(shipped_weights() is None, reason="fusion weights are not shipped (fusion_model/weights/default.*)")
@pytest.mark.parametrize("cameras", [2, 4])
def test_shipped_weights_beat_single_view_pose(tmp_path: Path, body, cameras: int) -> None:
    sc = _capture(tmp_path, body, cameras=cameras, people=2, seed=10 + cameras)
    res = reconstruct(sc.root, tmp_path / "r.npz", progress=False).result
    fused = result_accuracy(res, sc.truth)
    inputs = input_accuracy(sc.root, sc.truth, body)
    # Measured 19.4 mm against 65.4 mm (2 cameras) and 10.8 mm against 50.9 mm (4 cameras).
    assert fused.mpjpe_mm < 0.5 * min(a.mpjpe_mm for a in inputs.values()), (fused, inputs)
    assert fused.root_mm < 0.35 * min(a.root_mm for a in inputs.values())


def test_identities_stay_stable_across_a_crossing(tmp_path: Path, body, weights: str) -> None:
    sc = _capture(tmp_path, body, cameras=3, people=2, scenario="crossing", frames=60, seed=5)
    res = reconstruct(sc.root, tmp_path / "r.npz", model=weights, progress=False).result
    assert res.num_people == 2
    k = np.rint(res.timestamps * 30).astype(int)
    for p in range(2):
        v = res.valid[p] & ~res.filled[p]
        d = np.linalg.norm(res.joints[p, v, None, 0] - sc.truth.joints[:, k[v], 0].transpose(1, 0, 2), axis=-1)
        nearest = np.argmin(d, axis=1)
        assert len(set(nearest.tolist())) == 1, f"person {p} switched identity: {nearest}"
        assert v.sum() >= 55


def test_a_three_frame_clock_offset_is_found_or_left_alone_never_wrong(tmp_path: Path, body, weights: str) -> None:
    # Two people walking past each other, seen by two cameras at similar heights: their motion
    # lies mostly in the epipolar plane, so the data pin the offset down in some recordings
    # only (docs/reconstruction.md: 5 of 8 seeds). Where they do, it is found to a fraction of
    # a frame and the timeline is rebuilt; where not, the timestamps are kept - never a wrong offset.
    found = 0
    for seed in (2, 3, 4, 5):
        sc = _capture(tmp_path / str(seed), body, cameras=2, people=2, scenario="crossing", frames=60, seed=seed,
                      clock_offsets={1: 3 / 30.0})
        rec = Reconstruction(sc.root, tmp_path / f"r{seed}.npz", model=weights)
        noted = any("clock offset" in line for line in rec.problems())
        if rec.offsets["cam1"] == 0.0:
            assert not noted
            continue
        assert rec.offsets["cam1"] == pytest.approx(-3 / 30.0, abs=0.4 / 30) and noted
        assert rec.match.num_frames == 60  # back on one timeline
        found += 1
    assert found >= 2, found


@pytest.mark.slow
def test_interrupted_run_resumes_to_identical_result(tmp_path: Path, body, weights: str) -> None:
    sc = _capture(tmp_path, body, cameras=2, people=1, seed=3)
    cfg = ReconstructConfig(chunk_frames=8)
    clean = reconstruct(sc.root, tmp_path / "clean.npz", model=weights, config=cfg, progress=False).result
    first = Reconstruction(sc.root, tmp_path / "resumed.npz", model=weights, config=cfg)
    assert first.num_chunks == 5
    first.run_chunk(0)
    first.run_chunk(3)
    del first  # interrupted: two chunk files and the manifest stay in resumed.npz.work
    again = Reconstruction(sc.root, tmp_path / "resumed.npz", model=weights, config=cfg)
    assert again.pending() == [1, 2, 4]
    again.run(progress=False)
    resumed, _ = again.finish()
    for f in ("valid", "global_orient", "body_pose", "betas", "transl", "joints", "view_weights", "person_ids"):
        assert np.array_equal(getattr(resumed, f), getattr(clean, f)), f
    assert not (tmp_path / "resumed.npz.work").exists()
    # Other settings make other chunks: a stale work folder is not reused.
    stale = Reconstruction(sc.root, tmp_path / "x.npz", model=weights, config=cfg, work_dir=tmp_path / "w")
    stale.run_chunk(0)
    other = Reconstruction(sc.root, tmp_path / "x.npz", model=weights, config=replace(cfg, max_gap=2),
                           work_dir=tmp_path / "w")
    assert other.pending() == list(range(5))


@pytest.mark.slow
def test_local_processes_give_the_same_result(tmp_path: Path, body, weights: str) -> None:
    sc = _capture(tmp_path, body, cameras=2, people=1, seed=4)
    cfg = ReconstructConfig(chunk_frames=10)
    one = reconstruct(sc.root, tmp_path / "one.npz", model=weights, config=cfg, progress=False).result
    two = reconstruct(sc.root, tmp_path / "two.npz", model=weights, config=cfg, workers=2, progress=False).result
    assert np.array_equal(one.valid, two.valid) and np.array_equal(one.person_ids, two.person_ids)
    # Worker processes run fewer torch threads: float32 sums in another order, same result to ~1e-6 m.
    print("max joint difference, 1 vs 2 processes:", np.abs(one.joints - two.joints).max())
    np.testing.assert_allclose(one.joints, two.joints, atol=1e-5)


def test_faults_are_reported_once_and_never_nan(tmp_path: Path, body, weights: str) -> None:
    from calib.io import load_rig, save_rig

    errors = replace(DEFAULT_ERRORS, miss_prob=0.0)
    sc = synth_capture(tmp_path / "capture", SynthCaptureConfig(cameras=3, people=1, frames=40, seed=6, drop_prob=0.1,
                                                                 errors=errors, file_format="npz"), body)
    root = sc.root
    # A corrupt prediction file, nobody visible for 12 frames.
    (root / "cameras/cam0/predictions/000005.npz").write_bytes(b"not an npz")

    for cam in ("cam0", "cam1", "cam2"):
        for f in range(20, 32):
            (root / f"cameras/{cam}/predictions/{f:06d}.npz").unlink(missing_ok=True)
    # A rig whose camera names do not all match the capture's.
    rig = load_rig(root / "rig.toml")
    renamed = type(rig)(tuple(c if c.name != "cam2" else replace_name(c, "side") for c in rig), rig.world_origin)
    save_rig(renamed, tmp_path / "renamed.toml")
    rep = reconstruct(root, tmp_path / "r.npz", rig=tmp_path / "renamed.toml", model=weights, progress=False)
    text = "\n".join(rep.problems)
    assert "camera 'cam2': not in the rig" in text
    assert "unusable prediction" in text and "cam0" in text
    assert "seen by no camera" in text  # the 12-frame gap is longer than the fillable 5
    assert len(rep.problems) == len(set(rep.problems))
    res = load_result(tmp_path / "r.npz")  # load_result refuses NaN
    assert res.camera_names == ("cam0", "cam1")
    assert not res.valid[:, 21:31].any()
    assert json.loads(res.metadata["problems"]) == rep.problems
    # No camera in common: a clear error, not an empty result.
    nobody = type(rig)(tuple(replace_name(c, f"x{i}") for i, c in enumerate(rig)), rig.world_origin)
    save_rig(nobody, tmp_path / "nobody.toml")
    with pytest.raises(ReconstructError, match="none of the capture's cameras"):
        reconstruct(root, tmp_path / "n.npz", rig=tmp_path / "nobody.toml", model=weights, progress=False)


def test_timestamps_out_of_order(tmp_path: Path, body, weights: str) -> None:
    from multiview.capture import CaptureError

    sc = _capture(tmp_path, body, cameras=2, people=1, seed=8, layout="per_frame", file_format="npz")
    ts = sc.root / "cameras/cam1/timestamps.csv"
    lines = ts.read_text().splitlines()
    (f3, t3), (f4, t4) = lines[3].split(","), lines[4].split(",")
    lines[3], lines[4] = f"{f3},{t4}", f"{f4},{t3}"  # frame ids increase, their times do not
    ts.write_text("\n".join(lines) + "\n")
    # The capture format requires increasing times: the reader names the file and line.
    with pytest.raises(CaptureError, match=r"timestamps.csv: line 5: time .* goes backwards"):
        reconstruct(sc.root, tmp_path / "r.npz", model=weights, progress=False)
    # Timestamps given to the sync stage directly (e.g. by a live source) are sorted and reported.
    from multiview.sync import match_frames

    t = np.arange(40) / 30.0
    t1 = t.copy()
    t1[[3, 4]] = t1[[4, 3]]
    m = match_frames({"cam0": t, "cam1": t1})
    assert m.problems() == ["camera 'cam1': 1 timestamp(s) out of order (sorted)"]
    assert np.array_equal(m.index[:, 1], [0, 1, 2, 4, 3] + list(range(5, 40)))


def replace_name(cam, name):
    return cam.__class__(name, cam.width, cam.height, cam.K, cam.dist, cam.R, cam.t, cam.model, cam.serial,
                         cam.gravity_cam)


@pytest.mark.slow
def test_cli_synth_then_reconstruct_many_recordings(tmp_path: Path, weights: str, capsys) -> None:
    from multiview.cli import main

    for seed in (1, 2):
        assert main(["synth", "capture", "-o", str(tmp_path / f"rec{seed}"), "--frames", "20", "--seed", str(seed),
                     "--layout", "packed", "--json"]) == 0
    capsys.readouterr()
    assert main(["reconstruct", str(tmp_path / "rec1"), "-o", str(tmp_path / "one.npz"), "--model", weights,
                 "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert one["frames"] == 20 and one["people"] == 1 and one["cameras"] == ["cam0", "cam1"]
    # Two recordings, one process each.
    assert main(["reconstruct", str(tmp_path / "rec1"), str(tmp_path / "rec2"), "-o", str(tmp_path / "many"),
                 "--model", weights, "--workers", "2", "--json"]) == 0
    many = json.loads(capsys.readouterr().out)
    assert [Path(s["result"]).name for s in many] == ["rec1.npz", "rec2.npz"]
    first = load_result(tmp_path / "many" / "rec1.npz")
    np.testing.assert_allclose(first.joints, load_result(tmp_path / "one.npz").joints, atol=1e-5)


def test_error_seed_redraws_the_errors_and_keeps_the_rig_motion_and_person(tmp_path: Path, body) -> None:
    from multiview.capture import read_capture

    def make(name: str, error_seed: int | None):
        cfg = SynthCaptureConfig(cameras=2, frames=6, seed=1, layout="packed", error_seed=error_seed)
        sc = synth_capture(tmp_path / name, cfg, body)
        return sc, read_capture(sc.root, load_rig=False, progress=False).tracks["cam0"].cam_t

    a, ta = make("a", None)
    b, tb = make("b", None)
    c, tc = make("c", 7)
    assert np.array_equal(ta, tb)  # None: the errors come from the seed, as before
    assert np.allclose(a.rig.centers, c.rig.centers) and np.array_equal(a.truth.joints, c.truth.joints)
    assert np.array_equal(a.truth.betas, c.truth.betas)
    assert np.abs(ta - tc).max() > 1e-3  # the predictions differ: new error draws
