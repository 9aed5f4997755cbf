"""What reconstruct and synth capture tell the user: paths written, refused folders, a rig lacking a
camera (one policy on both paths), problem lines naming file and frame, Ctrl-C (issue 17, items 3-5)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from _recon_helpers import weights_for_tests
from calib.io import load_rig, save_rig
from fusion_model.body import load_body_model
from multiview.capture import check_capture
from multiview.cli import main
from multiview.reconstruct import reconstruct
from multiview.result import load_result
from multiview.synth_capture import SynthCaptureConfig, synth_capture


@pytest.fixture(scope="module")
def body():
    return load_body_model("standin")


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> str:
    return weights_for_tests(tmp_path_factory)


@pytest.fixture(scope="module")
def three_cams(tmp_path_factory, body) -> Path:
    """A small packed 3-camera capture (never modified by the tests)."""
    root = tmp_path_factory.mktemp("cap") / "capture"
    synth_capture(root, SynthCaptureConfig(cameras=3, frames=12, seed=2, layout="packed"), body)
    return root


def test_out_without_suffix_reports_the_file_written(tmp_path: Path, three_cams: Path, weights: str, capsys) -> None:
    assert main(["reconstruct", str(three_cams), "-o", str(tmp_path / "noext"), "--model", weights, "--json"]) == 0
    said = json.loads(capsys.readouterr().out)["result"]
    assert said == str(tmp_path / "noext.npz") and load_result(said).num_frames == 12
    assert sorted(p.name for p in tmp_path.iterdir()) == ["noext.npz"]
    # The table says the same path.
    assert main(["reconstruct", str(three_cams), "-o", str(tmp_path / "again"), "--model", weights]) == 0
    assert f"wrote {tmp_path / 'again.npz'}\n" in capsys.readouterr().out


def test_synth_capture_refuses_a_non_empty_folder_unless_forced(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cap"
    args = ["synth", "capture", "-o", str(out), "--frames", "6", "--layout", "per_frame", "--json"]
    assert main(args) == 0
    stale = out / "cameras" / "cam0" / "predictions" / "000099.pkl"
    stale.write_bytes(b"left over from an earlier capture")
    capsys.readouterr()
    assert main(args) == 1
    assert "not empty" in capsys.readouterr().err and stale.exists()
    assert main(args + ["--force", "--seed", "5"]) == 0
    assert not stale.exists()
    assert check_capture(out).ok  # nothing of the old capture is left to break it
    (tmp_path / "file").write_text("x")
    assert main(["synth", "capture", "-o", str(tmp_path / "file"), "--force", "--frames", "6"]) == 1


def _drop_cam2(rig_path: Path, to: Path) -> None:
    rig = load_rig(rig_path)
    save_rig(rig.subset([n for n in rig.names if n != "cam2"]), to)


def test_a_rig_lacking_a_camera_leaves_it_out_on_both_paths(tmp_path: Path, three_cams: Path, weights: str) -> None:
    import shutil

    # Path 1: the rig given with --rig.
    _drop_cam2(three_cams / "rig.toml", tmp_path / "two.toml")
    given = reconstruct(three_cams, tmp_path / "given.npz", rig=tmp_path / "two.toml", model=weights, progress=False)
    # Path 2: the capture's own rig lacks the camera.
    own = tmp_path / "own"
    shutil.copytree(three_cams, own)
    _drop_cam2(three_cams / "rig.toml", own / "rig.toml")
    mine = reconstruct(own, tmp_path / "own.npz", model=weights, progress=False)
    for rep, rig_file in ((given, tmp_path / "two.toml"), (mine, own / "rig.toml")):
        assert rep.result.camera_names == ("cam0", "cam1")
        line = next(p for p in rep.problems if "cam2" in p)
        assert line == f"camera 'cam2': not in the rig {rig_file} (it has ['cam0', 'cam1']); its 12 frame(s) left out"
    np.testing.assert_array_equal(given.result.joints, mine.result.joints)
    # capture check reads such a capture and warns, naming the camera and the rig file.
    report = check_capture(own)
    assert report.ok and any("camera 'cam2': not in the rig" in w and str(own / "rig.toml") in w
                             for w in report.warnings), report.warnings


def test_problem_lines_name_file_and_frame(tmp_path: Path, body, weights: str) -> None:
    root = tmp_path / "capture"
    synth_capture(root, SynthCaptureConfig(cameras=2, frames=30, seed=6, layout="per_frame", file_format="npz"), body)
    (root / "cameras/cam0/predictions/000005.npz").write_bytes(b"not an npz")
    for f in range(12, 24):  # nobody seen for 12 frames: a gap longer than the fillable 5
        for cam in ("cam0", "cam1"):
            (root / f"cameras/{cam}/predictions/{f:06d}.npz").unlink()
    rep = reconstruct(root, tmp_path / "r.npz", model=weights, progress=False)
    corrupt = [p for p in rep.problems if "000005" in p]
    assert len(corrupt) == 1 and corrupt[0].endswith(": 1 (cameras/cam0/predictions/000005.npz frame 5)"), corrupt
    # Twelve missing files of one kind: counted, the first three named.
    missing = next(p for p in rep.problems if p.startswith("camera 'cam1': unusable prediction (file: missing"))
    assert missing.endswith(": 12 (cameras/cam1/predictions/000012.npz frame 12, cameras/cam1/predictions/000013.npz "
                            "frame 13, cameras/cam1/predictions/000014.npz frame 14, ...)"), missing
    gap = next(p for p in rep.problems if "seen by no camera" in p)
    assert "timeline frames 12-23" in gap, gap


def test_packed_nan_detections_are_named_by_file_and_frame(tmp_path: Path, three_cams: Path, weights: str) -> None:
    import shutil
    from dataclasses import replace

    from multiview.capture import read_packed, write_packed

    root = tmp_path / "capture"
    shutil.copytree(three_cams, root)
    track = read_packed(root / "cameras/cam1.npz", mmap=False)
    verts, valid = np.array(track.vertices), np.array(track.valid)
    verts[[3, 7], 0] = np.nan
    valid[[3, 7], 0] = True
    write_packed(replace(track, vertices=verts, valid=valid), root / "cameras/cam1.npz")
    rep = reconstruct(root, tmp_path / "r.npz", model=weights, progress=False)
    line = next(p for p in rep.problems if "NaN" in p)
    fid = track.frame_ids
    assert line == (f"camera 'cam1': detections with NaN/inf points (dropped): 2 "
                    f"(cameras/cam1.npz frame {fid[3]}, cameras/cam1.npz frame {fid[7]})"), line


def test_ctrl_c_says_rerunning_resumes(tmp_path: Path, three_cams: Path, monkeypatch, capsys) -> None:
    import multiview.reconstruct as rec

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(rec, "reconstruct", interrupted)
    assert main(["reconstruct", str(three_cams), "-o", str(tmp_path / "r")]) == 130
    err = capsys.readouterr().err
    assert f"kept in {tmp_path / 'r.npz.work'}" in err and "rerun the same command to resume" in err
