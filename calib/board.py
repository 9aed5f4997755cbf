"""Calibration boards from one spec string: geometry, object points and printable images.

Spec strings (lengths in metres):
    * ``chessboard:COLSxROWS:SQUARE_M`` -- COLS x ROWS *inner* corners (OpenCV's pattern
      size), e.g. ``chessboard:9x6:0.025``.
    * ``charuco:SQXxSQY:SQUARE_M:MARKER_M:DICT[:inverted][:legacy]`` -- SQX x SQY *squares*,
      any predefined ArUco dictionary name (``DICT_6X6_250``, ``DICT_APRILTAG_36h11``, ...);
      ``inverted`` for white-on-black markers, ``legacy`` for boards printed with OpenCV's
      pre-4.6 pattern (matters for an even number of rows), e.g.
      ``charuco:5x7:0.04:0.02:DICT_6X6_250``.

Board frame (OpenCV): x right, y down, z = x cross y (into the board, away from a camera that
faces its printed side); z = 0 on the board; metres. For ChArUco the origin is the outer
top-left corner of the board; for a chessboard it is the first inner corner (id 0). Corner ids
run row by row: ``id = row * cols + col`` over the inner corners.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

BOARD_KINDS = ("chessboard", "charuco")
SPEC_HELP = (
    "board spec 'chessboard:COLSxROWS:SQUARE_M' (inner corners) or "
    "'charuco:SQXxSQY:SQUARE_M:MARKER_M:DICT[:inverted][:legacy]' (squares), lengths in metres"
)


class BoardSpecError(ValueError):
    """A board spec string is malformed; the message names the spec and the part at fault."""


@dataclass(frozen=True)
class Board:
    """A planar calibration target.

    Attributes:
        kind: ``"chessboard"`` or ``"charuco"``.
        cols, rows: inner corners per row / column for a chessboard; squares along x / y for
            a ChArUco board (which then has ``(cols - 1) x (rows - 1)`` inner corners).
        square_m: square side, metres.
        marker_m: ArUco marker side, metres (ChArUco only, else 0).
        dictionary: predefined ArUco dictionary name (ChArUco only, else "").
        inverted: markers printed white on black (ChArUco only).
        legacy: OpenCV's pre-4.6 ChArUco layout (ChArUco only).
    """

    kind: str
    cols: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = ""
    inverted: bool = False
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.kind not in BOARD_KINDS:
            raise BoardSpecError(f"board kind must be one of {BOARD_KINDS}, got '{self.kind}'")
        least = 2 if self.kind == "chessboard" else 3
        if self.cols < least or self.rows < least:
            what = "inner corners" if self.kind == "chessboard" else "squares"
            raise BoardSpecError(f"{self.kind} needs at least {least}x{least} {what}, got {self.cols}x{self.rows}")
        if not self.square_m > 0:
            raise BoardSpecError(f"square size must be positive metres, got {self.square_m}")
        if self.kind == "charuco":
            if not 0 < self.marker_m < self.square_m:
                raise BoardSpecError(
                    f"marker size must be positive and smaller than the square ({self.square_m} m), got {self.marker_m}"
                )
            if not hasattr(cv2.aruco, self.dictionary) or not self.dictionary.startswith("DICT_"):
                names = sorted(d for d in dir(cv2.aruco) if d.startswith("DICT_"))
                raise BoardSpecError(f"unknown ArUco dictionary '{self.dictionary}'; choose one of {names}")
            n_markers = (self.cols * self.rows) // 2
            size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList.shape[0]
            if n_markers > size:
                raise BoardSpecError(
                    f"a {self.cols}x{self.rows} ChArUco board needs {n_markers} markers but {self.dictionary} has {size}"
                )

    # -- geometry ----------------------------------------------------------
    @property
    def corner_grid(self) -> tuple[int, int]:
        """``(cols, rows)`` of inner corners (OpenCV's ``patternSize``)."""
        if self.kind == "chessboard":
            return self.cols, self.rows
        return self.cols - 1, self.rows - 1

    @property
    def n_corners(self) -> int:
        c, r = self.corner_grid
        return c * r

    @cached_property
    def object_points(self) -> np.ndarray:
        """``(n_corners, 3)`` corner positions in the board frame, metres, indexed by corner id."""
        if self.kind == "charuco":
            pts = np.asarray(self.cv_board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        else:
            c, r = self.corner_grid
            grid = np.stack(np.meshgrid(np.arange(c), np.arange(r)), axis=-1).reshape(-1, 2)
            pts = np.concatenate([grid * self.square_m, np.zeros((c * r, 1))], axis=1)
        pts.setflags(write=False)
        return pts

    @property
    def extent_m(self) -> tuple[float, float]:
        """Printed board size ``(width, height)`` in metres (squares included)."""
        c, r = self.corner_grid
        return (c + 1) * self.square_m, (r + 1) * self.square_m

    @cached_property
    def cv_board(self) -> "cv2.aruco.CharucoBoard":
        """The OpenCV ``CharucoBoard`` (ChArUco only)."""
        if self.kind != "charuco":
            raise BoardSpecError(f"a {self.kind} has no ArUco board")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, dictionary)
        board.setLegacyPattern(self.legacy)
        return board

    # -- images ------------------------------------------------------------
    def image(self, px_per_square: int = 80, margin_px: int | None = None) -> np.ndarray:
        """The printable board, ``(H, W)`` uint8 grey, with a white margin (default: one square).

        The square diagonally outside corner 0 is black, the convention the chessboard
        detector uses to fix the corner order (see ``calib.detect``).
        """
        margin = px_per_square if margin_px is None else int(margin_px)
        c, r = self.corner_grid
        w, h = (c + 1) * px_per_square, (r + 1) * px_per_square
        if self.kind == "charuco":
            img = self.cv_board.generateImage((w, h), marginSize=0, borderBits=1)
            if self.inverted:
                # White-on-black markers: the whole pattern inverted (corners stay where they are).
                img = 255 - img
        else:
            yy, xx = np.mgrid[0:h, 0:w] // px_per_square
            img = np.where((xx + yy) % 2 == 0, 0, 255).astype(np.uint8)
        return cv2.copyMakeBorder(img, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)

    def spec(self) -> str:
        """The spec string that parses back to this board."""
        if self.kind == "chessboard":
            return f"chessboard:{self.cols}x{self.rows}:{self.square_m:g}"
        flags = (":inverted" if self.inverted else "") + (":legacy" if self.legacy else "")
        return f"charuco:{self.cols}x{self.rows}:{self.square_m:g}:{self.marker_m:g}:{self.dictionary}{flags}"


def _size(part: str, spec: str, what: str) -> tuple[int, int]:
    a, sep, b = part.lower().partition("x")
    if not sep or not a.isdigit() or not b.isdigit():
        raise BoardSpecError(f"board spec '{spec}': {what} must look like 9x6, got '{part}'")
    return int(a), int(b)


def _length(part: str, spec: str, what: str) -> float:
    try:
        value = float(part)
    except ValueError:
        raise BoardSpecError(f"board spec '{spec}': {what} must be a number of metres, got '{part}'") from None
    if not np.isfinite(value) or value <= 0:
        raise BoardSpecError(f"board spec '{spec}': {what} must be positive metres, got '{part}'")
    return value


def parse_board(spec: str) -> Board:
    """Parse a board spec string (see the module doc); raises ``BoardSpecError`` naming the part at fault."""
    try:
        return _parse(spec)
    except BoardSpecError as exc:
        if f"'{spec}'" in str(exc):
            raise
        raise BoardSpecError(f"board spec '{spec}': {exc}") from None


def _parse(spec: str) -> Board:
    parts = [p.strip() for p in spec.strip().split(":")]
    kind = parts[0].lower()
    if kind == "chessboard":
        if len(parts) != 3:
            raise BoardSpecError(f"board spec '{spec}': expected 'chessboard:COLSxROWS:SQUARE_M', got {len(parts)} parts")
        cols, rows = _size(parts[1], spec, "inner corners")
        return Board("chessboard", cols, rows, _length(parts[2], spec, "square size"))
    if kind == "charuco":
        if len(parts) < 5:
            raise BoardSpecError(
                f"board spec '{spec}': expected 'charuco:SQXxSQY:SQUARE_M:MARKER_M:DICT[:inverted][:legacy]'"
            )
        cols, rows = _size(parts[1], spec, "squares")
        flags = {p.lower() for p in parts[5:]}
        unknown = flags - {"inverted", "legacy"}
        if unknown:
            raise BoardSpecError(f"board spec '{spec}': unknown option(s) {sorted(unknown)}; use 'inverted', 'legacy'")
        dictionary = parts[4].upper()
        if not dictionary.startswith("DICT_"):
            dictionary = "DICT_" + dictionary
        # OpenCV names AprilTag dictionaries with a lower-case 'h' too: keep the user's case there.
        if not hasattr(cv2.aruco, dictionary) and hasattr(cv2.aruco, parts[4]):
            dictionary = parts[4]
        return Board("charuco", cols, rows, _length(parts[2], spec, "square size"),
                     _length(parts[3], spec, "marker size"), dictionary,
                     inverted="inverted" in flags, legacy="legacy" in flags)
    raise BoardSpecError(f"board spec '{spec}': kind must be 'chessboard' or 'charuco', got '{parts[0]}'")
