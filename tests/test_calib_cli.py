"""``mvfuse calibrate intrinsics|rig`` end to end: real images, and rendered videos with a floor board."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.board import parse_board
from calib.camera import Camera
from calib.io import load_rig, save_rig
from calib.rig import Rig
from calib.simulate import look_at, render_view
from multiview.cli import main

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "calib"


def _run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_stereo_intrinsics_then_rig_cli(tmp_path, capsys):
    root = SHARED / "opencv_stereo"
    if not root.exists():
        pytest.skip(f"reference data {root} is absent")
    intr = tmp_path / "intr.toml"
    code, out, _ = _run(capsys, "calibrate", "intrinsics", "--board", "chessboard:9x6:1", "--images", f"{root}/left*.jpg",
                        "--images", f"{root}/right*.jpg", "--names", "left", "right", "-o", str(intr), "--json",
                        "--no-progress", "--figure", str(tmp_path / "intr.png"))
    assert code == 0
    res = json.loads(out)
    assert [c["name"] for c in res["cameras"]] == ["left", "right"]
    assert all(c["rms_px"] < 0.25 and c["views_used"] == 13 for c in res["cameras"])
    rig = load_rig(intr)
    np.testing.assert_allclose(rig["left"].K, res["cameras"][0]["K"])
    assert (tmp_path / "intr.png").stat().st_size > 10_000

    out_rig = tmp_path / "rig.toml"
    code, out, _ = _run(capsys, "calibrate", "rig", "--board", "chessboard:9x6:1", "--intrinsics", str(intr),
                        "--images", f"left={root}/left*.jpg", "--images", f"right={root}/right*.jpg",
                        "-o", str(out_rig), "--json", "--no-progress", "--figure", str(tmp_path / "rig.png"))
    assert code == 0
    res = json.loads(out)
    assert res["world_origin"] == "camera0" and res["observations"] == 2 * 13 * 54
    right = next(c for c in res["cameras"] if c["name"] == "right")
    T = np.array(right["t_cam_from_world"])
    assert abs(np.linalg.norm(T) - 3.33) < 0.05 and T[0] < -3.2  # baseline along -x, in squares
    R, t = load_rig(out_rig).relative_pose("left", "right")
    np.testing.assert_allclose(t, T, atol=1e-9)
    assert (tmp_path / "rig.png").stat().st_size > 10_000


def test_rig_cli_errors_are_clear(tmp_path, capsys):
    cam = Camera("a", 640, 480, np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))
    save_rig(Rig((cam,)), tmp_path / "i.toml")
    code, _, err = _run(capsys, "calibrate", "rig", "--board", "chessboard:9x6:1", "--intrinsics", str(tmp_path / "i.toml"),
                        "--images", "a=x*.png", "--images", "zz=y*.png", "-o", str(tmp_path / "r.toml"))
    assert code == 1 and "['zz'] are not in" in err
    code, _, err = _run(capsys, "calibrate", "rig", "--board", "chessboard:9:1", "--intrinsics", str(tmp_path / "i.toml"),
                        "--images", "a=x*.png", "-o", str(tmp_path / "r.toml"))
    assert code == 1 and "board spec 'chessboard:9:1'" in err


@pytest.mark.slow
def test_rendered_videos_with_floor_frame_give_z_up_world(tmp_path, capsys):
    board = parse_board("charuco:5x7:0.1:0.075:DICT_6X6_250")
    w, h = 960, 720
    K = np.array([[800.0, 0, w / 2], [0, 800.0, h / 2], [0, 0, 1]])
    truth = []
    for name, centre in (("front", [2.2, 0.3, 1.5]), ("side", [0.6, 2.3, 1.4])):
        R, t = look_at(np.array(centre), np.array([0.0, 0.0, 0.5]))
        truth.append(Camera(name, w, h, K, np.zeros(5), R, t))
    save_rig(Rig(tuple(c.with_pose(np.eye(3), np.zeros(3)) for c in truth)), tmp_path / "intr.toml")
    rng = np.random.default_rng(0)
    bw, bh = board.extent_m
    poses = []  # world_from_board; frame 0: flat on the floor, printed side up (board z down)
    poses.append((np.diag([1.0, -1.0, -1.0]), np.array([-bw / 2, bh / 2, 0.0])))
    mid = np.mean([c.center for c in truth], axis=0)
    for _ in range(14):
        pos = np.array([0.0, 0.0, 0.6]) + rng.uniform(-0.25, 0.25, 3)
        R_like, _ = look_at(mid + rng.normal(0, 0.3, 3), pos)
        R_wb = R_like.T @ cv2.Rodrigues(rng.normal(0, 0.2, 3))[0]
        poses.append((R_wb, pos - R_wb @ np.array([bw / 2, bh / 2, 0])))
    args = []
    for cam in truth:
        path = tmp_path / f"{cam.name}.avi"
        vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (w, h), False)
        for R_wb, t_wb in poses:
            vw.write(render_view(board, cam, cam.R @ R_wb, cam.R @ t_wb + cam.t, px_per_square=100))
        vw.release()
        args += ["--video", f"{cam.name}={path}"]
    code, out, err = _run(capsys, "calibrate", "rig", "--board", board.spec(), "--intrinsics", str(tmp_path / "intr.toml"),
                          *args, "--floor-frame", "0", "-o", str(tmp_path / "rig.toml"), "--json", "--no-progress")
    assert code == 0, err
    res = json.loads(out)
    assert res["world_origin"] == "floor" and res["rms_px"] < 0.5
    rig = load_rig(tmp_path / "rig.toml")
    # Floor world: origin at the board's outer corner, x along its x, z up; the board lay with
    # its x along the truth's x, so the floor world is the truth shifted to the board corner.
    for cam in truth:
        expect = cam.center - np.array([-bw / 2, bh / 2, 0.0])
        np.testing.assert_allclose(rig[cam.name].center, expect, atol=0.01)
    assert all(c.center[2] > 1.3 for c in rig)  # cameras 1.4-1.5 m above the floor
