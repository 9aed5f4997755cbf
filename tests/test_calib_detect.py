"""Corner detection (calib.detect) on rendered boards with known corners and on real images."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.board import parse_board
from calib.camera import Camera
from calib.detect import BoardDetector, DetectionError, detect_images, detect_video, expand_images, frame_number
from calib.simulate import render_view

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "calib"
CAM = Camera("c", 800, 600, np.array([[700.0, 0, 400], [0, 700.0, 300], [0, 0, 1]]))


def _pose(board, angle_deg, tilt=(0.3, -0.2), dist_m=0.6):
    R = cv2.Rodrigues(np.array([tilt[0], tilt[1], np.deg2rad(angle_deg)]))[0]
    w, h = board.extent_m
    mid = np.array([w / 2, h / 2, 0]) - (board.square_m if board.kind == "chessboard" else 0.0)
    return R, np.array([0, 0, dist_m]) - R @ mid


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"reference data {path} is absent")
    return path


@pytest.mark.parametrize("spec, method", [("chessboard:9x6:0.03", "classic"), ("chessboard:9x6:0.03", "sb"),
                                          ("chessboard:4x7:0.04", "classic"), ("chessboard:4x7:0.04", "sb"),
                                          ("charuco:5x7:0.04:0.02:DICT_6X6_250", "classic"),
                                          ("charuco:6x8:0.035:0.026:DICT_4X4_50:inverted:legacy", "classic")])
@pytest.mark.parametrize("angle", [10.0, 180.0, -95.0])
def test_rendered_board_corners_and_ids_match_projection(spec, method, angle):
    board = parse_board(spec)
    R, t = _pose(board, angle)
    img = render_view(board, CAM, R, t)
    ids, pts = BoardDetector(board, method).detect(img)
    assert len(ids) == board.n_corners
    truth = CAM.project_cam(board.object_points[ids] @ R.T + t)
    # Same ids on the same physical corners, whichever way up the board is (< 0.5 px).
    assert np.abs(pts - truth).max() < 0.5


def test_even_row_charuco_needs_matching_legacy_flag():
    new, old = parse_board("charuco:6x8:0.035:0.026:DICT_4X4_50"), parse_board("charuco:6x8:0.035:0.026:DICT_4X4_50:legacy")
    img = render_view(old, CAM, *_pose(old, 5.0))
    assert len(BoardDetector(old).detect(img)[0]) == old.n_corners
    assert len(BoardDetector(new).detect(img)[0]) < old.n_corners // 2


def test_opencv_stereo_left_all_found_with_object_points():
    paths = expand_images(str(_need(SHARED / "opencv_stereo")) + "/left*.jpg")
    board = parse_board("chessboard:9x6:1")
    dets = detect_images(board, paths, progress=False)
    assert len(dets) == 13 and all(len(d) == 54 for d in dets)
    d = dets[0]
    assert d.image_size == (640, 480) and d.frame_index == 1
    np.testing.assert_array_equal(d.object_points, board.object_points)


def _dark_outside_first_corner(gray, pts, cols, rows):
    g = pts.reshape(rows, cols, 2)
    dx, dy = g[0, 1] - g[0, 0], g[1, 0] - g[0, 0]
    at = lambda p: gray[int(round(p[1])), int(round(p[0]))]  # noqa: E731
    return at(g[0, 0] - 0.5 * dx - 0.5 * dy) < at(g[0, 0] + 0.5 * dx - 0.5 * dy), dx[0] * dy[1] - dx[1] * dy[0] > 0


@pytest.mark.parametrize("method", ["classic", "sb"])
def test_caliscope_frames_all_or_none_and_one_ordering_across_cameras(method):
    root = _need(SHARED / "caliscope_chessboard_intrinsic")
    board = parse_board("chessboard:9x6:0.03")  # 6 rows x 9 columns of inner corners
    det = BoardDetector(board, method)
    found = detect_images(board, [root / "cam_0_frame_100.jpg", root / "cam_0_frame_000.jpg"], det, progress=False)
    assert len(found[0]) == 54 and len(found[1]) == 0
    for cam in range(4):
        path = root / f"cam_{cam}_frame_1070.jpg"
        (d,) = detect_images(board, [path], det, progress=False)
        assert len(d) == 54, path
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        dark, right_handed = _dark_outside_first_corner(gray, d.image_points, 9, 6)
        assert dark and right_handed, f"{path.name}: corner 0 not at the dark outer square"


def test_charuco_tutorial_image_matches_opencv_gold_marker_detection():
    root = _need(SHARED / "opencv_charuco")
    board = parse_board("charuco:5x7:0.04:0.02:DICT_6X6_250")
    dets = detect_images(board, sorted(root.glob("img_0*.jpg")), progress=False)
    assert [len(d) for d in dets] == [24, 24, 24, 24]
    # Corners of a ChArUco board lie on straight lines: a homography from the board must fit
    # each image to well under a pixel on this near-distortion-free lens' centre area.
    d = dets[1]
    H, _ = cv2.findHomography(d.object_points[:, :2], d.image_points)
    proj = cv2.perspectiveTransform(d.object_points[None, :, :2], H)[0]
    assert np.median(np.linalg.norm(proj - d.image_points, axis=1)) < 1.0


def test_video_frames_carry_index_and_timestamp(tmp_path):
    board = parse_board("charuco:5x7:0.04:0.02:DICT_6X6_250")
    path = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (CAM.width, CAM.height), False)
    for i in range(6):
        img = render_view(board, CAM, *_pose(board, 5.0)) if i != 2 else np.full((600, 800), 128, np.uint8)
        writer.write(img)
    writer.release()
    dets = detect_video(board, path, every=2, progress=False)
    assert [d.frame_index for d in dets] == [0, 2, 4]
    np.testing.assert_allclose([d.timestamp_s for d in dets], [0.0, 0.2, 0.4], atol=1e-6)
    assert [len(d) for d in dets] == [24, 0, 24]
    assert dets[2].label == "board.avi#4"


def test_errors_name_the_file(tmp_path):
    board = parse_board("chessboard:9x6:1")
    with pytest.raises(DetectionError, match="no images match"):
        expand_images(str(tmp_path / "*.png"))
    bad = tmp_path / "x.jpg"
    bad.write_text("not an image")
    with pytest.raises(DetectionError, match="x.jpg"):
        detect_images(board, [bad], progress=False)
    with pytest.raises(DetectionError, match="does not exist"):
        detect_video(board, tmp_path / "none.mp4")
    assert frame_number("cam_0_frame_1070.jpg") == 1070 and frame_number("left.jpg") is None
