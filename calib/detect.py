"""Board corner detection on images and video frames.

Every detection returns corner ids (see ``calib.board``: ``id = row * cols + col``), their
pixel coordinates (OpenCV: (0, 0) is the centre of the top-left pixel) and their board-frame
object points (metres).

Chessboard corner order: OpenCV may return a chessboard's corners starting from either end
(and, rarely, mirrored). Detections here are put in one canonical order so that the same
physical corner gets the same id in every camera: the ids run right-handed over the board as
seen from its printed side, and the square diagonally outside corner 0 is the dark one. The
second rule needs ``cols + rows`` odd (e.g. 9x6); a board with ``cols + rows`` even looks the
same turned by 180 degrees and keeps OpenCV's order (use ChArUco for multi-camera work then).
"""

from __future__ import annotations

import glob
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from calib.board import Board

CHESSBOARD_METHODS = ("sb", "classic")
_IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}


class DetectionError(ValueError):
    """Images or videos cannot be read or do not fit the board; names the file at fault."""


@dataclass(frozen=True)
class Detection:
    """Board corners found in one image or video frame.

    Attributes:
        source: image path, or video path (then ``frame_index`` says which frame).
        image_size: ``(width, height)`` pixels.
        ids: ``(N,)`` int corner ids (``N = 0`` when the board was not found).
        image_points: ``(N, 2)`` pixel coordinates, float64.
        object_points: ``(N, 3)`` board-frame coordinates, metres, float64.
        frame_index: frame number in the video (0-based), or a number taken from the image
            name (the last run of digits, e.g. ``cam_0_frame_1070.jpg`` -> 1070), or ``None``.
        timestamp_s: video timestamp of the frame in seconds, ``None`` for images.
    """

    source: str
    image_size: tuple[int, int]
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    image_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    object_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    frame_index: int | None = None
    timestamp_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("ids", "image_points", "object_points"):
            getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @property
    def spans_area(self) -> bool:
        """Whether the corners span an area of the board (not all on one line): PnP and
        calibration need that; a partly hidden ChArUco board can leave a single row."""
        if len(self) < 4:
            return False
        centred = self.object_points[:, :2] - self.object_points[:, :2].mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        return bool(sv[-1] > 1e-6 * max(sv[0], 1e-12))

    @property
    def label(self) -> str:
        """Short human-readable name: file name, plus ``#frame`` for videos."""
        name = Path(self.source).name
        return f"{name}#{self.frame_index}" if self.timestamp_s is not None else name


class BoardDetector:
    """Finds a board's corners in grey or colour images.

    Args:
        board: the board (``calib.board.parse_board``).
        chessboard_method: ``"classic"`` (``findChessboardCorners`` + ``cornerSubPix``, OpenCV's
            calibration sample; the default, it reproduced the reference calibrations here best)
            or ``"sb"`` (``findChessboardCornersSB``; falls back to ``"classic"`` when it finds
            nothing).
        subpix_window: half-size of the ``cornerSubPix`` window in pixels; ``None`` picks
            about a third of the corner spacing, between 3 and 11 (OpenCV's sample uses 5).
    """

    def __init__(self, board: Board, chessboard_method: str = "classic", subpix_window: int | None = None) -> None:
        if chessboard_method not in CHESSBOARD_METHODS:
            raise ValueError(f"chessboard_method must be one of {CHESSBOARD_METHODS}, got '{chessboard_method}'")
        self.board = board
        self.method = chessboard_method
        self.subpix_window = None if subpix_window is None else int(subpix_window)
        if board.kind == "charuco":
            params = cv2.aruco.DetectorParameters()
            params.detectInvertedMarker = board.inverted
            self._charuco = cv2.aruco.CharucoDetector(board.cv_board, cv2.aruco.CharucoParameters(), params)

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(ids (N,), pixels (N, 2))`` of the corners found in ``image`` (``N = 0`` if none)."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if self.board.kind == "charuco":
            corners, ids, _, _ = self._charuco.detectBoard(gray)
            if ids is None or corners is None or len(ids) == 0:
                return _empty()
            # OpenCV 4 returns (N,1,2)/(N,1), OpenCV 5 (N,2)/(N,): flatten either way.
            ids = np.asarray(ids, dtype=np.int64).reshape(-1)
            pts = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
            order = np.argsort(ids)
            return ids[order], pts[order]
        pts = self._chessboard(gray)
        if pts is None:
            return _empty()
        return np.arange(self.board.n_corners, dtype=np.int64), self._canonical_order(gray, pts)

    def _chessboard(self, gray: np.ndarray) -> np.ndarray | None:
        size = self.board.corner_grid
        if self.method == "sb":
            ok, corners = cv2.findChessboardCornersSB(gray, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
            if ok:
                return np.asarray(corners, dtype=np.float64).reshape(-1, 2)
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, corners = cv2.findChessboardCorners(gray, size, flags=flags)
        if not ok:
            return None
        corners = np.ascontiguousarray(np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2))
        w = self.subpix_window or self._auto_window(corners.reshape(-1, 2))
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)
        corners = cv2.cornerSubPix(gray, corners, (w, w), (-1, -1), criteria)
        return np.asarray(corners, dtype=np.float64).reshape(-1, 2)

    def _auto_window(self, corners: np.ndarray) -> int:
        cols, rows = self.board.corner_grid
        grid = corners.reshape(rows, cols, 2)
        spacing = min(np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(),
                      np.linalg.norm(np.diff(grid, axis=0), axis=-1).min())
        return int(np.clip(spacing / 3.0, 3, 11))

    def _canonical_order(self, gray: np.ndarray, pts: np.ndarray) -> np.ndarray:
        cols, rows = self.board.corner_grid
        grid = pts.reshape(rows, cols, 2)
        dx, dy = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]
        if dx[0] * dy[1] - dx[1] * dy[0] < 0:
            # Mirrored: seen from the printed side, x then y must turn clockwise in the image.
            grid = grid[::-1]
        if (cols + rows) % 2 == 1 and self._dark_outside(gray, grid[::-1, ::-1]) > self._dark_outside(gray, grid):
            grid = grid[::-1, ::-1]
        return np.ascontiguousarray(grid.reshape(-1, 2))

    @staticmethod
    def _dark_outside(gray: np.ndarray, grid: np.ndarray) -> float:
        """How much darker the square diagonally outside corner ``grid[0, 0]`` is than its
        neighbour along the first row (diagonal neighbours share a colour, side ones do not)."""
        p0 = grid[0, 0]
        dx, dy = grid[0, 1] - p0, grid[1, 0] - p0
        side = max(3, int(0.3 * min(np.linalg.norm(dx), np.linalg.norm(dy))))
        img = gray.astype(np.float32)

        def mean_at(p: np.ndarray) -> float:
            return float(cv2.getRectSubPix(img, (side, side), (float(p[0]), float(p[1]))).mean())

        return mean_at(p0 + 0.5 * dx - 0.5 * dy) - mean_at(p0 - 0.5 * dx - 0.5 * dy)

    def detection(self, image: np.ndarray, source: str, frame_index: int | None = None,
                  timestamp_s: float | None = None) -> Detection:
        """Detect and package the corners of one image as a ``Detection``."""
        ids, pts = self.detect(image)
        h, w = image.shape[:2]
        return Detection(source, (int(w), int(h)), ids, pts, self.board.object_points[ids].copy(),
                         frame_index, timestamp_s)


def _empty() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(0, dtype=np.int64), np.zeros((0, 2))


def frame_number(path: str | Path) -> int | None:
    """The last run of digits in a file's stem (``cam_0_frame_1070.jpg`` -> 1070), else ``None``."""
    found = re.findall(r"\d+", Path(path).stem)
    return int(found[-1]) if found else None


def expand_images(patterns: str | Sequence[str]) -> list[Path]:
    """Sorted image paths from glob patterns, directories or files; errors name what matched nothing."""
    out: list[Path] = []
    for pattern in [patterns] if isinstance(patterns, str) else patterns:
        p = Path(pattern).expanduser()
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in _IMAGE_SUFFIXES)
        elif p.is_file():
            found = [p]
        else:
            found = sorted(Path(q) for q in glob.glob(str(p), recursive=True))
        if not found:
            raise DetectionError(f"no images match '{pattern}'")
        out.extend(found)
    return out


def detect_images(board: Board, paths: Iterable[str | Path], detector: BoardDetector | None = None,
                  progress: bool = True, desc: str = "detecting") -> list[Detection]:
    """One ``Detection`` per image (empty where the board was not found), in the given order.

    ``frame_index`` is the image name's number (``frame_number``) when it has one.
    """
    detector = detector or BoardDetector(board)
    paths = [Path(p) for p in paths]
    out = []
    for path in tqdm(paths, desc=desc, unit="img", disable=not progress, leave=False):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DetectionError(f"cannot read image '{path}' (missing, not an image, or unsupported format)")
        out.append(detector.detection(image, str(path), frame_number(path)))
    return out


def detect_video(board: Board, path: str | Path, every: int = 1, detector: BoardDetector | None = None,
                 progress: bool = True, desc: str | None = None) -> list[Detection]:
    """One ``Detection`` per ``every``-th frame of a video, with frame index and timestamp (s)."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    path = Path(path)
    if not path.is_file():
        raise DetectionError(f"video '{path}' does not exist")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DetectionError(f"cannot open video '{path}' with OpenCV")
    detector = detector or BoardDetector(board)
    fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    out: list[Detection] = []
    bar = tqdm(total=total, desc=desc or f"detecting {path.name}", unit="frame", disable=not progress, leave=False)
    index = 0
    try:
        while True:
            if index % every:
                ok = cap.grab()
            else:
                ok, frame = cap.read()
                if ok:
                    msec = cap.get(cv2.CAP_PROP_POS_MSEC)
                    stamp = msec / 1e3 if msec > 0 or index == 0 else (index / fps if fps > 0 else float(index))
                    out.append(detector.detection(frame, str(path), index, stamp))
            if not ok:
                break
            index += 1
            bar.update(1)
    finally:
        bar.close()
        cap.release()
    if not out:
        raise DetectionError(f"video '{path}' has no readable frames")
    return out
