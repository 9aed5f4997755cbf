"""Camera rigs for synthetic multi-view data, as plain arrays (OpenCV pinhole, ``cam_from_world``).

Random layouts put 2-4 cameras around the subject at 1.5-6 m, 0.5-2.5 m high, each looking
at the subject's torso with a few degrees of aim error, with realistic image sizes and fields of
view. A rig given by the caller passes through :func:`rig_arrays` unchanged but validated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion_model._checks import check_finite, check_shape

IMAGE_SIZES: tuple[tuple[int, int], ...] = ((1920, 1080), (1280, 720), (1280, 960), (640, 480), (1024, 1024))
"""(width, height) pixels of the cameras a random rig draws from."""


@dataclass(frozen=True)
class RigArrays:
    """Pinhole cameras without distortion, world frame z up, metres.

    Attributes:
        K: ``[C, 3, 3]`` intrinsics, pixels.
        R: ``[C, 3, 3]`` ``R_cam_from_world`` (``x_cam = R x_world + t``), OpenCV camera axes.
        t: ``[C, 3]`` metres.
        image_size: ``[C, 2]`` (width, height) pixels.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: np.ndarray

    @property
    def num_cameras(self) -> int:
        return int(self.K.shape[0])

    @property
    def centres(self) -> np.ndarray:
        """``[C, 3]`` camera centres ``-R^T t``, world frame."""
        return -np.einsum("cji,cj->ci", self.R, self.t)


def rig_arrays(K: np.ndarray, R: np.ndarray, t: np.ndarray, image_size: np.ndarray | None = None) -> RigArrays:
    """Validate a caller's rig (shapes as in :class:`RigArrays`); image size defaults to ``2 * (cx, cy)``."""
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (K, R, t))
    check_shape(K, ["C", 3, 3], "K")
    check_shape(R, [K.shape[0], 3, 3], "R")
    check_shape(t, [K.shape[0], 3], "t")
    for a, n in ((K, "K"), (R, "R"), (t, "t")):
        check_finite(a, n)
    err = np.abs(np.einsum("cij,ckj->cik", R, R) - np.eye(3)).max()
    if err > 1e-4 or np.any(np.linalg.det(R) < 0):
        raise ValueError(f"R: expected rotation matrices, max |R R^T - I| = {err:.2e}")
    if image_size is None:
        image_size = np.round(2 * K[:, :2, 2]).astype(np.int64)
    return RigArrays(K, R, t, np.asarray(image_size, dtype=np.int64))


def look_at(centre: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """``R_cam_from_world`` of an OpenCV camera at ``centre`` looking at ``target`` (world z up).

    The image's x axis stays horizontal (up to ``roll`` radians about the viewing direction),
    and its y axis points down.
    """
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-8:                   # looking straight down/up: any x
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    c, s = np.cos(roll), np.sin(roll)
    return np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) @ R


def random_rig(
    rng: np.random.Generator,
    num_cameras: int,
    subject: np.ndarray = np.array([0.0, 0.0, 0.9]),
    distance: tuple[float, float] = (1.5, 6.0),
    height: tuple[float, float] = (0.5, 2.5),
    hfov_deg: tuple[float, float] = (45.0, 90.0),
    min_separation_deg: float = 25.0,
    aim_error_m: float = 0.15,
) -> RigArrays:
    """A random rig of ``num_cameras`` cameras around ``subject`` (world metres).

    Azimuths are spread so that any two cameras are at least ``min_separation_deg`` apart
    around the subject (wide-baseline rigs are the ones worth fusing); each camera aims at
    ``subject`` plus a random offset of about ``aim_error_m``.
    """
    if not 1 <= num_cameras <= 8:
        raise ValueError(f"num_cameras: expected 1..8, got {num_cameras}")
    for _ in range(1000):
        az = rng.uniform(0, 2 * np.pi, num_cameras)
        d = np.abs((az[:, None] - az[None, :] + np.pi) % (2 * np.pi) - np.pi)
        np.fill_diagonal(d, np.inf)
        if d.min() >= np.deg2rad(min_separation_deg) or num_cameras == 1:
            break
    K, R, t, sizes = [], [], [], []
    for a in az:
        dist = rng.uniform(*distance)
        centre = subject + np.array([dist * np.cos(a), dist * np.sin(a), 0.0])
        centre[2] = rng.uniform(*height)
        target = subject + rng.normal(0, aim_error_m, 3)
        Rc = look_at(centre, target, roll=rng.normal(0, np.deg2rad(2)))
        w, h = IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
        f = (w / 2) / np.tan(np.deg2rad(rng.uniform(*hfov_deg)) / 2)
        K.append(np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]))
        R.append(Rc)
        t.append(-Rc @ centre)
        sizes.append((w, h))
    return RigArrays(np.stack(K), np.stack(R), np.stack(t), np.array(sizes, dtype=np.int64))
