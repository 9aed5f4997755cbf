"""Intrinsic calibration (calib.intrinsics) against OpenCV's, OpenCV's tutorial and Pose2Sim's references."""

import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.board import parse_board
from calib.camera import Camera
from calib.detect import BoardDetector, Detection, detect_images, expand_images
from calib.intrinsics import IntrinsicsError, calibrate_intrinsics, coverage, outlier_threshold

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "calib"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"reference data {path} is absent")
    return path


@pytest.fixture(scope="module")
def stereo_left():
    root = _need(SHARED / "opencv_stereo")
    board = parse_board("chessboard:9x6:1")
    # OpenCV's own procedure (modules/python/test/test_calibration.py): findChessboardCorners +
    # cornerSubPix(5x5, 30 iterations, eps 0.1).
    return detect_images(board, expand_images(f"{root}/left*.jpg"), BoardDetector(board, "classic", 5), progress=False)


def test_reproduces_opencv_reference_on_stereo_left(stereo_left):
    res = calibrate_intrinsics(stereo_left, "left", fix_k3=False, reject_outliers=False)  # flags = 0
    K_ref = np.array([[532.80992189, 0, 342.4952186], [0, 532.93346422, 233.8879292], [0, 0, 1]])
    assert abs(res.rms_px - 0.196334638034) < 0.01
    assert np.abs(res.camera.K - K_ref).sum() < 10
    assert res.n_points == 13 * 54 and len(res.view_rms_px) == 13
    # Nothing is an outlier in this clean set: rejection changes nothing.
    again = calibrate_intrinsics(stereo_left, "left", fix_k3=False)
    assert again.rejected == [] and again.rms_px == pytest.approx(res.rms_px)


def test_overall_rms_is_opencv_definition(stereo_left):
    res = calibrate_intrinsics(stereo_left, fix_k3=False, reject_outliers=False)
    per_view = np.array([r for _, r in res.view_rms_px])
    # every view has 54 corners, so the overall RMS is the RMS of the per-view RMS values
    assert res.rms_px == pytest.approx(np.sqrt(np.mean(per_view**2)))


def test_charuco_tutorial_focal_within_two_percent():
    root = _need(SHARED / "opencv_charuco")
    board = parse_board("charuco:5x7:0.04:0.02:DICT_6X6_250")
    dets = detect_images(board, sorted(root.glob("img_0*.jpg")), progress=False)
    # The tutorial calibrates with flags 0; its 4 views leave k3 and f entangled, which the
    # reported standard deviation and warning show when k3 is held instead.
    res = calibrate_intrinsics(dets, fix_k3=False)
    assert abs(res.camera.K[0, 0] / 452.511 - 1) < 0.02 and abs(res.camera.K[1, 1] / 456.767 - 1) < 0.02
    held = calibrate_intrinsics(dets)
    assert held.std_px[0] > 0.05 * held.camera.K[0, 0]
    assert any("poorly constrained" in w for w in held.warnings)
    assert "bottom-right" in res.coverage.empty_cells


def _pose2sim(cam: int):
    root = _need(SHARED / "pose2sim_demo" / "calibration")
    board = parse_board("chessboard:4x7:0.06")  # Config.toml: intrinsics_corners_nb [4,7], 60 mm
    dets = detect_images(board, expand_images(f"{root}/intrinsics/int_cam{cam:02d}_img/*_int.jpg"), progress=False)
    scene = tomllib.loads((root / "Calib_scene.toml").read_text())[f"int_cam{cam:02d}_img"]
    qualisys = tomllib.loads((root / "Calib_qualisys.toml").read_text())[f"cam_{cam:02d}"]
    return dets, np.array(scene["matrix"]), np.array(qualisys["matrix"])


@pytest.mark.parametrize("cam", [1, 2, 3, 4])
def test_pose2sim_checkerboards_reproduce_calib_scene(cam):
    dets, K_scene, _ = _pose2sim(cam)
    res = calibrate_intrinsics(dets, f"cam{cam:02d}", reject_outliers=False)  # Pose2Sim keeps every view
    assert np.abs(res.camera.K - K_scene).max() < 1.0
    assert res.camera.dist.size == 5 and res.camera.dist[4] == 0.0  # k3 held (Pose2Sim's 4 coefficients)


def test_outlier_rejection_moves_cam04_towards_qualisys_truth():
    dets, _, K_qualisys = _pose2sim(4)
    kept = calibrate_intrinsics(dets, reject_outliers=False)
    cleaned = calibrate_intrinsics(dets)
    assert [name for name, _ in cleaned.rejected] == ["cam04_07_int.jpg"]
    err = lambda K: np.abs(K[[0, 1], [0, 1]] - K_qualisys[[0, 1], [0, 1]]).max()  # noqa: E731
    assert err(cleaned.camera.K) < 5.0 < err(kept.camera.K)
    assert cleaned.rms_px < 0.3 < kept.rms_px


def test_outlier_threshold_floor_and_robustness():
    assert outlier_threshold(np.array([0.1, 0.1, 0.1, 0.1])) == 0.5
    thr = outlier_threshold(np.array([0.3, 0.32, 0.35, 0.31, 0.29, 3.0]))
    assert 0.5 <= thr < 3.0


def test_coverage_names_empty_regions():
    cov = coverage(np.array([[10.0, 10.0], [630.0, 10.0], [320.0, 240.0]]), (640, 480))
    assert cov.counts.sum() == 3 and cov.counts[0, 0] == 1 and cov.counts[0, 2] == 1 and cov.counts[1, 1] == 1
    assert set(cov.empty_cells) == {"top", "left", "right", "bottom-left", "bottom", "bottom-right"}
    assert "bottom-left" in cov.message()


def test_synthetic_views_recover_truth_and_fisheye_runs():
    board = parse_board("chessboard:9x6:0.03")
    truth = Camera("t", 800, 600, np.array([[650.0, 0, 410], [0, 655.0, 290], [0, 0, 1]]), np.array([-0.2, 0.05, 0, 0, 0]))
    rng = np.random.default_rng(3)
    dets = []
    for i in range(15):
        R = cv2.Rodrigues(rng.normal(0, 0.35, 3))[0]
        t = np.array([rng.uniform(-0.15, 0.05), rng.uniform(-0.1, 0.0), rng.uniform(0.35, 0.6)])
        uv = truth.project_cam(board.object_points @ R.T + t) + rng.normal(0, 0.1, (54, 2))
        dets.append(Detection(f"v{i}", (800, 600), np.arange(54), uv, board.object_points.copy()))
    res = calibrate_intrinsics(dets)
    np.testing.assert_allclose(res.camera.K, truth.K, atol=2.0)
    assert res.rms_px == pytest.approx(0.1 * np.sqrt(2), abs=0.02)  # 0.1 px per axis
    fish = calibrate_intrinsics(dets, fisheye=True)
    assert fish.camera.model == "fisheye" and fish.camera.dist.size == 4 and fish.rms_px < 1.0


def test_too_few_views_is_a_clear_error():
    empty = [Detection(f"img{i}.png", (640, 480)) for i in range(5)]
    with pytest.raises(IntrinsicsError, match="found in 0 of 5 views"):
        calibrate_intrinsics(empty, "front")
