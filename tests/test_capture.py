"""Capture format: round trips of every layout, corrupt frames reported (never dropped), checks, CLI."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from calib import Camera, Rig
from multiview.capture import (
    CameraEntry,
    CameraTrack,
    CaptureError,
    check_capture,
    read_capture,
    read_packed,
    write_capture,
)
from multiview.cli import main as cli_main
from multiview.predictions import View, load_prediction, views_equal

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "mhr"
FILES = [SHARED / "img_subj00.npz", SHARED / "img_subj01.npz"]
pytestmark = pytest.mark.skipif(not all(f.is_file() for f in FILES), reason=f"SAM 3D Body reference files absent from {SHARED}")


@pytest.fixture(scope="module")
def people() -> list[View]:
    return [load_prediction(f)[0] for f in FILES]


def _moved(v: View, t: int, person: int, focal: float | None, score: float | None) -> View:
    return View(vertices=v.vertices, cam_t=v.cam_t + np.float32([0.01 * t, 0, 0.02 * t]),
                keypoints_3d=v.keypoints_3d, keypoints_2d=v.keypoints_2d + np.float32(t), bbox=v.bbox + np.float32(t),
                focal_length=focal, score=score, person=person, extra=v.extra)


def _track(name: str, people: list[View], counts: list[int], t0: float = 0.0) -> CameraTrack:
    frames = [[_moved(people[p], t, p, 2535.27 if t % 2 else None, 0.9 - 0.1 * p if t != 1 else None) for p in range(n)]
              for t, n in enumerate(counts)]
    track, bad = CameraTrack.from_views(name, np.arange(len(counts)) * 2 + 10, t0 + np.arange(len(counts)) / 30.0, frames)
    assert not bad
    return track


def _rig() -> Rig:
    K = np.array([[2535.27, 0, 960], [0, 2535.27, 445], [0, 0, 1.0]])
    return Rig((Camera("left", 1920, 890, K), Camera("right", 1920, 890, K, t=np.array([-0.5, 0, 0]))), "camera0")


def _same(a, b) -> None:
    assert list(a.tracks) == list(b.tracks)
    for name in a.tracks:
        assert a.tracks[name].equals(b.tracks[name]), name


@pytest.mark.parametrize(("layout", "fmt"), [("per_frame", "pkl"), ("per_frame", "npz"), ("per_person", "npz"),
                                             ("per_person", "json"), ("packed", "pkl")])
def test_write_read_round_trip(tmp_path: Path, people: list[View], layout: str, fmt: str) -> None:
    tracks = [_track("left", people, [2, 1, 0, 2]), _track("right", people, [1, 2, 2, 0], t0=0.004)]
    gt = {"path": "ground_truth", "format": "mvfuse-synth"}
    write_capture(tmp_path, tracks, layout=layout, file_format=fmt, fps=30.0, rig=_rig(), ground_truth=gt,
                  cameras=[CameraEntry("left", video="cameras/left/video.mp4"), CameraEntry("right")],
                  metadata={"source": "test"}, progress=False)
    cap = read_capture(tmp_path, progress=False)
    assert cap.bad == ()
    for track in tracks:
        assert track.equals(cap.tracks[track.name])
    assert cap.meta.layout == layout and cap.meta.fps == 30.0 and cap.meta.metadata == {"source": "test"}
    assert cap.rig is not None and cap.rig.names == ["left", "right"]
    np.testing.assert_allclose(cap.rig["right"].t, [-0.5, 0, 0])
    assert cap.ground_truth_path == (tmp_path / "ground_truth").resolve()
    assert cap.media_path("left", "video") == (tmp_path / "cameras/left/video.mp4").resolve()
    assert cap.media_path("right", "video") is None
    # A frame reads back as the views that went in.
    back = cap.views("right", 1)
    assert [v.person for v in back] == [0, 1]
    assert all(views_equal(a, b) for a, b in zip(tracks[1].views(1), back))
    np.testing.assert_array_equal(back[1].vertices_cam, people[1].vertices + back[1].cam_t)


def test_packed_is_memory_mapped_and_float16_is_within_a_millimetre(tmp_path: Path, people: list[View]) -> None:
    track = _track("left", people, [2, 2, 1])
    write_capture(tmp_path / "f32", [track], layout="packed", progress=False)
    mapped = read_packed(tmp_path / "f32" / "cameras" / "left.npz")
    assert isinstance(mapped.vertices, np.memmap) and not mapped.vertices.flags.writeable
    assert mapped.equals(track)
    write_capture(tmp_path / "f16", [track], layout="packed", vertex_dtype="float16", progress=False)
    half = read_capture(tmp_path / "f16").tracks["left"]
    assert half.vertices.dtype == np.float16
    err = np.abs(half.pred_vertices() - track.vertices)[track.valid]
    # half a float16 step at the largest |coordinate| (2.08 m here: step 2**-9 m)
    bound = 0.5 * 2.0 ** (np.floor(np.log2(np.abs(track.vertices).max())) - 10)
    assert err.max() <= bound <= 1e-3 and err.max() > 0
    assert all(np.abs(a.vertices - b.vertices).max() <= bound for a, b in zip(half.views(0), track.views(0)))
    np.testing.assert_array_equal(half.cam_t, track.cam_t)  # only vertices lose precision
    size32 = (tmp_path / "f32/cameras/left.npz").stat().st_size
    size16 = (tmp_path / "f16/cameras/left.npz").stat().st_size
    assert size16 < 0.6 * size32


def test_three_corrupt_frames_give_the_good_ones_and_three_reasons(tmp_path: Path, people: list[View]) -> None:
    track = _track("left", people, [2] * 8)
    write_capture(tmp_path, [track], layout="per_frame", file_format="pkl", progress=False)
    pred = tmp_path / "cameras/left/predictions"
    data = (pred / "000012.pkl").read_bytes()
    (pred / "000012.pkl").write_bytes(data[: len(data) // 3])  # truncated
    frame = pickle.loads((pred / "000016.pkl").read_bytes())
    del frame[0]["pred_cam_t"]  # missing key, person 0 only
    (pred / "000016.pkl").write_bytes(pickle.dumps(frame))
    frame = pickle.loads((pred / "000020.pkl").read_bytes())
    frame[1]["pred_vertices"][3, 2] = np.nan  # NaN, person 1 only
    (pred / "000020.pkl").write_bytes(pickle.dumps(frame))

    cap = read_capture(tmp_path, progress=False)
    got = cap.tracks["left"]
    assert [(b.frame, b.person, Path(b.file).name, b.key) for b in cap.bad] == [
        (12, None, "000012.pkl", ""), (16, 0, "000016.pkl", "pred_cam_t"), (20, 1, "000020.pkl", "pred_vertices")]
    assert "truncated" in cap.bad[0].reason and "missing" in cap.bad[1].reason and "non-finite" in cap.bad[2].reason
    expect_valid = np.ones((8, 2), bool)
    expect_valid[1, :] = False
    expect_valid[3, 0] = False
    expect_valid[5, 1] = False
    np.testing.assert_array_equal(got.valid, expect_valid)
    for t, p in zip(*np.nonzero(expect_valid)):
        np.testing.assert_array_equal(got.cam_t[t, p], track.cam_t[t, p])
    np.testing.assert_array_equal(got.timestamps, track.timestamps)  # the bad frames keep their place in time

    report = check_capture(tmp_path)
    assert not report.ok and len(report.bad) == 3
    rc = cli_main(["capture", "check", str(tmp_path), "--json"])
    assert rc == 1


def test_capture_check_json_and_pack_unpack_cli(tmp_path: Path, people: list[View], capsys) -> None:
    src = tmp_path / "cap"
    tracks = [_track("left", people, [1, 2, 2]), _track("right", people, [2, 2, 1])]
    write_capture(src, tracks, layout="per_person", file_format="npz", fps=30.0, rig=_rig(), progress=False)
    assert cli_main(["capture", "check", str(src), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["bad"] == [] and out["cameras"]["left"]["persons"] == 5

    assert cli_main(["capture", "pack", str(src), "-o", str(tmp_path / "packed"), "--float16"]) == 0
    packed = read_capture(tmp_path / "packed")
    assert packed.meta.layout == "packed" and packed.rig is not None  # rig found from the new place
    np.testing.assert_array_equal(packed.tracks["right"].valid, tracks[1].valid)
    assert cli_main(["capture", "pack", str(src), "-o", str(tmp_path / "lean"), "--drop-extra", "pred_global_rots"]) == 0
    lean = read_capture(tmp_path / "lean")
    assert "pred_global_rots" not in lean.tracks["left"].extra and "global_rot" in lean.tracks["left"].extra
    assert lean.meta.metadata["dropped_extra"] == "pred_global_rots"
    assert cli_main(["capture", "pack", str(src), "-o", str(tmp_path / "p32")]) == 0
    assert cli_main(["capture", "unpack", str(tmp_path / "p32"), "-o", str(tmp_path / "back"), "--layout", "per_frame",
                     "--format", "json"]) == 0
    _same(read_capture(src), read_capture(tmp_path / "back"))
    assert cli_main(["capture", "pack", str(src), "-o", str(tmp_path / "p32")]) == 1  # refuses to overwrite
    assert "already holds a capture" in capsys.readouterr().err


def test_misnamed_missing_and_unlisted_files_are_reported(tmp_path: Path, people: list[View]) -> None:
    write_capture(tmp_path, [_track("left", people, [1, 1, 1])], progress=False)
    pred = tmp_path / "cameras/left/predictions"
    (pred / "notes.txt").write_text("hello")
    (pred / "000010_p00.npz").write_bytes(b"x")
    (pred / "000014.pkl").unlink()
    (pred / "000099.pkl").write_bytes((pred / "000012.pkl").read_bytes())
    cap = read_capture(tmp_path, progress=False)
    reasons = {Path(b.file).name: b.reason for b in cap.bad}
    assert set(reasons) == {"notes.txt", "000010_p00.npz", "000014.pkl", "000099.pkl"}
    assert "per_person file name" in reasons["000010_p00.npz"]
    assert "missing prediction file" in reasons["000014.pkl"]
    assert "not in timestamps.csv" in reasons["000099.pkl"]
    np.testing.assert_array_equal(cap.tracks["left"].valid[:, 0], [True, True, False])


def test_unreadable_captures_raise_naming_the_file(tmp_path: Path, people: list[View]) -> None:
    with pytest.raises(FileNotFoundError, match="capture.toml"):
        read_capture(tmp_path)
    write_capture(tmp_path, [_track("left", people, [1, 1])], layout="packed", rig=tmp_path / "absent_rig.toml")
    with pytest.raises(FileNotFoundError, match="absent_rig.toml"):
        read_capture(tmp_path)
    packed = tmp_path / "cameras/left.npz"
    packed.write_bytes(packed.read_bytes()[:5000])
    with pytest.raises(CaptureError, match=r"left\.npz.*truncated"):
        read_capture(tmp_path, load_rig=False)
    (tmp_path / "capture.toml").write_text('version = 1\nlayout = "zigzag"\n[[camera]]\nname = "left"\n')
    with pytest.raises(CaptureError, match=r"capture\.toml.*layout must be one of"):
        read_capture(tmp_path)
    ts_root = tmp_path / "ts"
    write_capture(ts_root, [_track("left", people, [1, 1])], progress=False)
    (ts_root / "cameras/left/timestamps.csv").write_text("frame,time_s\n10,0.0\n12,nan\n")
    with pytest.raises(CaptureError, match=r"timestamps\.csv: line 3"):
        read_capture(ts_root)
    report = check_capture(ts_root)
    assert not report.ok and "line 3" in report.errors[0]


def test_check_scans_packed_values_and_prints_a_readable_report(tmp_path: Path, people: list[View], capsys) -> None:
    track = _track("left", people, [1, 1, 1])
    verts = np.array(track.vertices)
    verts[1, 0, 7, 0] = np.inf  # a packed file written by other tools may hold what the readers would refuse
    bad_track = CameraTrack(track.name, track.frame_ids, track.timestamps, verts, track.cam_t, track.keypoints_3d,
                            track.keypoints_2d, track.bbox, track.focal_length, track.score, track.valid,
                            track.extra, track.extra_valid)
    write_capture(tmp_path, [bad_track], layout="packed", progress=False)
    report = check_capture(tmp_path)
    assert [(b.frame, b.person, b.key) for b in report.bad] == [(12, 0, "vertices")]
    assert cli_main(["capture", "check", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "left: 3 frames, 3 persons" in out and "frame 12 person 0" in out and "NOT OK" in out
    assert "uncalibrated" in out
