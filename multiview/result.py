"""The reconstruction result: world-frame body motion of every person, one ``.npz`` file.

Written by ``mvfuse reconstruct`` (offline) and by the teleop recorder; read by
``mvfuse export`` and ``mvfuse view``. Layout (P people, T frames, C cameras):

=====================  ===================  ==============================================
key                    shape, dtype         meaning
=====================  ===================  ==============================================
``format``             str                  ``"mvfuse-result"``
``version``            int                  1
``timestamps``         [T] float64          seconds, the frame times of the capture
``camera_names``       [C] str              view order of ``view_weights``
``person_ids``         [P] int64            stable identities over time
``valid``              [P, T] bool          a body was estimated for that person and frame
``single_view``        [P, T] bool          only one camera saw the person
``filled``             [P, T] bool          no camera saw the person; interpolated over a short gap
``global_orient``      [P, T, 3] float32    root rotation, axis-angle, **world frame** (z up)
``body_pose``          [P, T, 21, 3] f32    joints 1..21 relative to their parents, axis-angle
``betas``              [P, T, S] float32    shape coefficients of the body model
``transl``             [P, T, 3] float32    SMPL translation, world, metres (root = J0 + transl)
``joints``             [P, T, 24, 3] f32    SMPL joints, world frame, metres
``view_weights``       [P, T, C] float32    fusion weight of each view (0 for missing views)
``body_model``         str                  body model kind (``smpl``, ``mvfuse-standin``, ...)
``body_fingerprint``   str                  fingerprint of the body model used
``fps``                float                nominal frame rate of the capture
=====================  ===================  ==============================================

Rows where ``valid`` is False hold zeros (never NaN). ``filled`` frames are valid (their
values interpolated by :mod:`multiview.smoothing`); files without ``filled`` (written
before it existed) read as all False. ``metadata`` (saved as ``metadata_keys`` /
``metadata_values`` string arrays) carries provenance and the problems a run reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

FORMAT = "mvfuse-result"
VERSION = 1


class ResultFileError(ValueError):
    """A result file is missing a key, has a wrong shape or holds NaN; names file and key."""


@dataclass(frozen=True)
class Result:
    """World-frame body motion of P people over T frames seen by C cameras (see module doc)."""

    timestamps: np.ndarray  # [T] s
    camera_names: tuple[str, ...]  # C
    person_ids: np.ndarray  # [P]
    valid: np.ndarray  # [P, T]
    single_view: np.ndarray  # [P, T]
    global_orient: np.ndarray  # [P, T, 3] axis-angle, world
    body_pose: np.ndarray  # [P, T, 21, 3] axis-angle
    betas: np.ndarray  # [P, T, S]
    transl: np.ndarray  # [P, T, 3] m, world
    joints: np.ndarray  # [P, T, 24, 3] m, world
    view_weights: np.ndarray  # [P, T, C]
    body_model: str = "unknown"
    body_fingerprint: str = ""
    fps: float = 0.0
    metadata: dict[str, str] = field(default_factory=dict)
    filled: np.ndarray | None = None  # [P, T] bool; None reads as all False

    def __post_init__(self) -> None:
        P, T = np.asarray(self.valid).shape
        C = len(self.camera_names)
        if self.filled is None:
            object.__setattr__(self, "filled", np.zeros((P, T), dtype=bool))
        want = {
            "timestamps": (T,), "person_ids": (P,), "single_view": (P, T), "filled": (P, T),
            "global_orient": (P, T, 3), "body_pose": (P, T, 21, 3), "transl": (P, T, 3),
            "joints": (P, T, 24, 3), "view_weights": (P, T, C),
        }
        for key, shape in want.items():
            got = np.shape(getattr(self, key))
            if got != shape:
                raise ResultFileError(f"result '{key}': expected shape {list(shape)}, got {list(got)}")
        if np.shape(self.betas)[:2] != (P, T) or np.ndim(self.betas) != 3:
            raise ResultFileError(f"result 'betas': expected shape [{P}, {T}, S], got {list(np.shape(self.betas))}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray) and v.dtype.kind == "f" and not np.all(np.isfinite(v)):
                raise ResultFileError(f"result '{f.name}': holds NaN or inf")

    @property
    def num_people(self) -> int:
        return int(np.shape(self.valid)[0])

    @property
    def num_frames(self) -> int:
        return int(np.shape(self.valid)[1])

    def save(self, path: str | Path) -> Path:
        """Write the ``.npz`` (compressed); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "metadata"}
        arrays["camera_names"] = np.array(self.camera_names, dtype=str)
        arrays["metadata_keys"] = np.array(list(self.metadata), dtype=str)
        arrays["metadata_values"] = np.array(list(self.metadata.values()), dtype=str)
        np.savez_compressed(path, format=FORMAT, version=VERSION, **arrays)
        return path


def load_result(path: str | Path) -> Result:
    """Read a result ``.npz`` written by :meth:`Result.save`; clear errors name file and key."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such result file")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # zipfile/ValueError for truncated or foreign files
        raise ResultFileError(f"{path}: not a readable .npz ({exc})") from exc
    with data:
        if "format" not in data or str(data["format"]) != FORMAT:
            raise ResultFileError(f"{path}: key 'format' must be '{FORMAT}' (is this an mvfuse result?)")
        if int(data["version"]) > VERSION:
            raise ResultFileError(f"{path}: result version {int(data['version'])} is newer than this mvfuse reads ({VERSION})")
        kw = {}
        for f in fields(Result):
            if f.name == "metadata":
                continue
            if f.name not in data:
                if f.name == "filled":
                    continue
                raise ResultFileError(f"{path}: missing key '{f.name}'")
            kw[f.name] = data[f.name]
        kw["camera_names"] = tuple(str(n) for n in kw["camera_names"])
        for k in ("body_model", "body_fingerprint"):
            kw[k] = str(kw[k])
        kw["fps"] = float(kw["fps"])
        kw["metadata"] = dict(zip((str(k) for k in data["metadata_keys"]), (str(v) for v in data["metadata_values"])))
    try:
        return Result(**kw)
    except ResultFileError as exc:
        raise ResultFileError(f"{path}: {exc}") from None
