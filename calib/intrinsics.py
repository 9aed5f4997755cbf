"""Intrinsic calibration of one camera from board detections (OpenCV ``calibrateCamera``).

What it adds to OpenCV: a safe default for few views (``k3`` fixed), rejection of views whose
reprojection error is far above the others (then a re-run), and feedback on which parts of
the image never saw a corner (the distortion model is only trustworthy where there were
corners).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.camera import Camera
from calib.detect import Detection

_CELL_NAMES = (("top-left", "top", "top-right"), ("left", "centre", "right"),
               ("bottom-left", "bottom", "bottom-right"))


class IntrinsicsError(ValueError):
    """Too few usable views, or inconsistent image sizes; names the camera and the views."""


@dataclass(frozen=True)
class Coverage:
    """Where in the image the corners fell, on a 3 x 3 grid of cells.

    Attributes:
        counts: ``(3, 3)`` corners per cell, rows top to bottom, columns left to right.
        fine_fraction: fraction of the cells of a finer 12 x 12 grid that hold a corner.
    """

    counts: np.ndarray
    fine_fraction: float

    @property
    def empty_cells(self) -> list[str]:
        """Names of the 3 x 3 cells without any corner (``"top-left"``, ``"centre"``, ...)."""
        return [_CELL_NAMES[r][c] for r in range(3) for c in range(3) if self.counts[r, c] == 0]

    def message(self) -> str:
        """One line of advice for the user."""
        empty = self.empty_cells
        pct = f"{100 * self.fine_fraction:.0f}% of the image"
        if not empty:
            return f"corners cover all regions ({pct})"
        return f"no corners in the {', '.join(empty)} region(s) ({pct} covered): add views with the board there"


def coverage(points: np.ndarray, image_size: tuple[int, int]) -> Coverage:
    """Coverage of ``(N, 2)`` pixel coordinates over an image of ``(width, height)`` pixels."""
    w, h = image_size
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)

    def hist(n: int) -> np.ndarray:
        ix = np.clip((pts[:, 0] / w * n).astype(int), 0, n - 1)
        iy = np.clip((pts[:, 1] / h * n).astype(int), 0, n - 1)
        out = np.zeros((n, n), dtype=np.int64)
        np.add.at(out, (iy, ix), 1)
        return out

    return Coverage(hist(3), float((hist(12) > 0).mean()))


@dataclass(frozen=True)
class IntrinsicsResult:
    """Outcome of ``calibrate_intrinsics``.

    Attributes:
        camera: the calibrated camera (identity pose).
        rms_px: overall RMS reprojection error over the views used, pixels.
        view_rms_px: per used view, its label and RMS error (pixels).
        rejected: views dropped as outliers, with their RMS error before dropping (pixels).
        skipped: views not used because the board was not found or too few corners.
        coverage: where the used corners fell in the image.
        n_points: number of corners used.
        fix_k3: whether ``k3`` was held at zero.
        std_px: ``(4,)`` standard deviations of fx, fy, cx, cy estimated by OpenCV (pixels;
            ``None`` for fisheye): large values mean the views do not pin the intrinsics down.
    """

    camera: Camera
    rms_px: float
    view_rms_px: list[tuple[str, float]]
    rejected: list[tuple[str, float]] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    coverage: Coverage | None = None
    n_points: int = 0
    fix_k3: bool = True
    std_px: np.ndarray | None = None

    @property
    def warnings(self) -> list[str]:
        """Advice when the result is weak: poorly constrained focal length, uncovered image regions."""
        out = []
        if self.std_px is not None:
            f = float(self.camera.K[0, 0])
            if self.std_px[0] > 0.01 * f:
                out.append(f"focal length poorly constrained (fx = {f:.1f} +- {self.std_px[0]:.1f} px): "
                           "add views with the board tilted and closer to the image edges")
        if self.coverage is not None and self.coverage.empty_cells:
            out.append(self.coverage.message())
        if self.rejected:
            out.append(f"dropped {len(self.rejected)} outlier view(s): " + ", ".join(f"{n} ({e:.2f} px)" for n, e in self.rejected))
        return out


def _usable(det: Detection, min_corners: int) -> bool:
    return len(det) >= min_corners and det.spans_area


def _calibrate_once(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int], fisheye: bool,
                    flags: int, K0: np.ndarray | None
                    ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray], np.ndarray | None]:
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    if fisheye:
        o = [np.ascontiguousarray(p.reshape(-1, 1, 3)) for p in obj]
        i = [np.ascontiguousarray(p.reshape(-1, 1, 2)) for p in img]
        _, K, dist, rvecs, tvecs = cv2.fisheye.calibrate(o, i, size, K0, np.zeros(4), flags=flags, criteria=criteria)
        std = None
    else:
        o = [np.ascontiguousarray(p.astype(np.float32)) for p in obj]
        i = [np.ascontiguousarray(p.astype(np.float32)) for p in img]
        _, K, dist, rvecs, tvecs, std_int, _, _ = cv2.calibrateCameraExtended(
            o, i, size, K0, None, flags=flags, criteria=criteria)
        std = np.asarray(std_int, float).reshape(-1)[:4]
    return np.asarray(K, float), np.asarray(dist, float).reshape(-1), list(rvecs), list(tvecs), std


def _view_errors(cam: Camera, obj: list[np.ndarray], img: list[np.ndarray], rvecs: list[np.ndarray],
                 tvecs: list[np.ndarray]) -> list[np.ndarray]:
    out = []
    for o, i, r, t in zip(obj, img, rvecs, tvecs):
        R, _ = cv2.Rodrigues(np.asarray(r, float).reshape(3))
        out.append(np.linalg.norm(cam.project_cam(o @ R.T + np.asarray(t, float).reshape(3)) - i, axis=1))
    return out


def outlier_threshold(view_rms: np.ndarray, floor_px: float = 0.5) -> float:
    """RMS above which a view counts as an outlier: ``median + 3 * 1.4826 * MAD``, at least ``floor_px``
    and at least twice the median (pixels)."""
    med = float(np.median(view_rms))
    mad = float(np.median(np.abs(view_rms - med)))
    return max(med + 3.0 * 1.4826 * mad, 2.0 * med, floor_px)


def calibrate_intrinsics(detections: Sequence[Detection], name: str = "cam0", *, fix_k3: bool = True,
                         fisheye: bool = False, reject_outliers: bool = True, min_corners: int = 6,
                         min_views: int = 3, extra_flags: int = 0) -> IntrinsicsResult:
    """Calibrate ``K`` and distortion of one camera from its board detections.

    Args:
        detections: one per image/frame of this camera (empty ones are skipped).
        name: camera name in the result.
        fix_k3: hold ``k3`` at zero (OpenCV's 5-coefficient model overfits ``k3`` with few
            views); ignored for fisheye.
        fisheye: fit ``cv2.fisheye``'s equidistant model (k1..k4) instead of the pinhole one.
        reject_outliers: drop views whose RMS error exceeds ``outlier_threshold`` and re-run
            (at most three rounds, never below ``min_views`` views).
        min_corners: views with fewer corners are skipped.
        extra_flags: more ``cv2.CALIB_*`` (or ``cv2.fisheye.CALIB_*``) flags, OR-ed in.

    Returns:
        ``IntrinsicsResult``; its camera has the identity pose. Errors are in pixels.
    """
    if not detections:
        raise IntrinsicsError(f"camera '{name}': no images given")
    sizes = {d.image_size for d in detections}
    if len(sizes) > 1:
        raise IntrinsicsError(f"camera '{name}': images differ in size {sorted(sizes)}; calibrate each size apart")
    size = detections[0].image_size
    used = [d for d in detections if _usable(d, min_corners)]
    skipped = [d.label for d in detections if not _usable(d, min_corners)]
    if len(used) < min_views:
        raise IntrinsicsError(
            f"camera '{name}': the board was found in {len(used)} of {len(detections)} views "
            f"(at least {min_corners} corners), need at least {min_views}"
        )
    if fisheye:
        flags = (cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
                 | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS | extra_flags)
    else:
        flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | extra_flags
    rejected: list[tuple[str, float]] = []
    for _round in range(4):
        obj = [d.object_points for d in used]
        img = [d.image_points for d in used]
        K0 = _initial_fisheye_K(obj, img, size) if fisheye else None
        K, dist, rvecs, tvecs, std = _calibrate_once(obj, img, size, fisheye, flags, K0)
        cam = Camera(name, size[0], size[1], K, dist, model="fisheye" if fisheye else "pinhole")
        errors = _view_errors(cam, obj, img, rvecs, tvecs)
        view_rms = np.array([np.sqrt(np.mean(e**2)) for e in errors])
        if not reject_outliers or _round == 3:
            break
        thr = outlier_threshold(view_rms)
        bad = view_rms > thr
        if not bad.any() or len(used) - bad.sum() < min_views:
            break
        rejected += [(d.label, float(r)) for d, r, b in zip(used, view_rms, bad) if b]
        used = [d for d, b in zip(used, bad) if not b]
    all_err = np.concatenate(errors)
    return IntrinsicsResult(
        camera=cam,
        rms_px=float(np.sqrt(np.mean(all_err**2))),
        view_rms_px=[(d.label, float(r)) for d, r in zip(used, view_rms)],
        rejected=rejected,
        skipped=skipped,
        coverage=coverage(np.concatenate(img), size),
        n_points=int(all_err.size),
        fix_k3=fix_k3 and not fisheye,
        std_px=std,
    )


def _initial_fisheye_K(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int]) -> np.ndarray:
    # cv2.fisheye.calibrate starts poorly from its own guess on wide lenses: start from a
    # pinhole fit of the same views (focal length and centre only).
    o = [np.ascontiguousarray(p.astype(np.float32)) for p in obj]
    i = [np.ascontiguousarray(p.astype(np.float32)) for p in img]
    flags = cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    _, K, _, _, _ = cv2.calibrateCamera(o, i, size, None, None, flags=flags)
    return np.asarray(K, float)
