"""Board spec parsing, object points and printed images (calib.board)."""

import cv2
import numpy as np
import pytest

from calib.board import BoardSpecError, parse_board


def test_chessboard_object_points_follow_opencv_grid():
    b = parse_board("chessboard:9x6:0.025")
    assert (b.kind, b.corner_grid, b.n_corners) == ("chessboard", (9, 6), 54)
    # OpenCV's calibration sample: objp[:, :2] = mgrid[0:9, 0:6].T.reshape(-1, 2) * square
    ref = np.zeros((54, 3))
    ref[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 0.025
    np.testing.assert_allclose(b.object_points, ref)


def test_charuco_object_points_equal_opencv_board_and_origin_is_outer_corner():
    b = parse_board("charuco:5x7:0.04:0.02:DICT_6X6_250")
    assert b.corner_grid == (4, 6) and b.n_corners == 24
    cvb = cv2.aruco.CharucoBoard((5, 7), 0.04, 0.02, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250))
    np.testing.assert_allclose(b.object_points, np.asarray(cvb.getChessboardCorners()).reshape(-1, 3))
    np.testing.assert_allclose(b.object_points[0], [0.04, 0.04, 0.0])  # one square in from the outer corner
    np.testing.assert_allclose(b.extent_m, (0.2, 0.28))


@pytest.mark.parametrize("spec", ["chessboard:9x6:0.025", "charuco:5x7:0.04:0.02:DICT_6X6_250",
                                  "charuco:6x8:0.03:0.022:DICT_APRILTAG_36h11:inverted:legacy"])
def test_spec_round_trip(spec):
    b = parse_board(spec)
    assert parse_board(b.spec()) == b


def test_options_and_dictionary_case():
    b = parse_board("charuco:6x8:0.03:0.022:dict_4x4_50:legacy:inverted")
    assert b.dictionary == "DICT_4X4_50" and b.legacy and b.inverted
    assert b.cv_board.getLegacyPattern()


@pytest.mark.parametrize("spec, words", [
    ("circles:4x11:0.02", "kind must be"),
    ("chessboard:9by6:0.02", "must look like 9x6"),
    ("chessboard:9x6", "expected 'chessboard:COLSxROWS:SQUARE_M'"),
    ("chessboard:9x6:-1", "positive"),
    ("chessboard:1x6:0.02", "at least 2x2"),
    ("charuco:5x7:0.04:0.05:DICT_6X6_250", "smaller than the square"),
    ("charuco:5x7:0.04:0.02:DICT_9X9_1", "unknown ArUco dictionary"),
    ("charuco:12x12:0.04:0.02:DICT_4X4_50", "needs 72 markers"),
    ("charuco:5x7:0.04:0.02:DICT_6X6_250:mirror", "unknown option"),
])
def test_bad_specs_name_the_fault(spec, words):
    with pytest.raises(BoardSpecError, match=words) as info:
        parse_board(spec)
    assert spec in str(info.value)


def test_chessboard_image_has_dark_square_outside_corner_zero():
    b = parse_board("chessboard:4x3:0.05")
    img = b.image(px_per_square=10, margin_px=5)
    assert img.shape == (5 * 2 + 4 * 10, 5 * 2 + 5 * 10)
    assert img[5 + 5, 5 + 5] == 0 and img[5 + 5, 5 + 15] == 255  # first square black, next white
    assert img[0, 0] == 255  # white margin


def test_inverted_charuco_image_is_the_negative():
    plain = parse_board("charuco:5x7:0.04:0.02:DICT_6X6_250").image(40, 0)
    inv = parse_board("charuco:5x7:0.04:0.02:DICT_6X6_250:inverted").image(40, 0)
    np.testing.assert_array_equal(inv, 255 - plain)
