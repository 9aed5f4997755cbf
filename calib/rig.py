"""A rig: N calibrated cameras sharing one world frame (z up, metres)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from calib.camera import CalibrationError, Camera

WORLD_ORIGINS = ("floor", "gravity", "camera0", "unknown")


@dataclass(frozen=True)
class Rig:
    """Cameras in one world frame.

    Attributes:
        cameras: the cameras, in a fixed order (the view order everywhere else).
        world_origin: how the world frame was fixed: ``"floor"`` (a board on the floor:
            z up, floor at z = 0), ``"gravity"`` (z against measured gravity, origin
            arbitrary), ``"camera0"`` (the first camera's frame) or ``"unknown"``.
        metadata: free-form strings (source file, calibration date, RMS, ...).
    """

    cameras: tuple[Camera, ...]
    world_origin: str = "unknown"
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise CalibrationError("a rig needs at least one camera")
        names = [c.name for c in cams]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise CalibrationError(f"camera names must be unique, repeated: {dupes}")
        if self.world_origin not in WORLD_ORIGINS:
            raise CalibrationError(f"world_origin must be one of {WORLD_ORIGINS}, got '{self.world_origin}'")
        object.__setattr__(self, "cameras", cams)

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def index(self, name: str) -> int:
        """Position of camera ``name``; a clear error listing the rig's names otherwise."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no camera '{name}' in the rig; it has {self.names}") from None

    def __getitem__(self, key: int | str) -> Camera:
        return self.cameras[self.index(key) if isinstance(key, str) else key]

    @property
    def centers(self) -> np.ndarray:
        """``(N, 3)`` camera centres, world frame, metres."""
        return np.stack([c.center for c in self.cameras])

    @property
    def R_cam_from_world(self) -> np.ndarray:
        """``(N, 3, 3)`` rotations, camera from world."""
        return np.stack([c.R for c in self.cameras])

    @property
    def t_cam_from_world(self) -> np.ndarray:
        """``(N, 3)`` translations, camera from world, metres."""
        return np.stack([c.t for c in self.cameras])

    def relative_pose(self, a: int | str, b: int | str) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` of camera ``b`` from camera ``a``: ``x_b = R @ x_a + t``."""
        ca, cb = self[a], self[b]
        R = cb.R @ ca.R.T
        return R, cb.t - R @ ca.t

    def subset(self, names: Sequence[str]) -> "Rig":
        """A rig of the named cameras, in that order."""
        return Rig(tuple(self[n] for n in names), self.world_origin, dict(self.metadata))

    def transformed(self, R_new_from_world: np.ndarray, t_new_from_world: np.ndarray,
                    world_origin: str | None = None) -> "Rig":
        """The same cameras in a new world frame ``x_new = R x_world + t`` (rigid, metres)."""
        R0, t0 = np.asarray(R_new_from_world, float), np.asarray(t_new_from_world, float)
        cams = []
        for c in self.cameras:
            # x_cam = R_c x_w + t_c, x_w = R0^T (x_new - t0)
            R = c.R @ R0.T
            cams.append(c.with_pose(R, c.t - R @ t0))
        return Rig(tuple(cams), world_origin or self.world_origin, dict(self.metadata))
