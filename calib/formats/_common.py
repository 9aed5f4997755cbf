"""Helpers shared by the format modules: reading TOML, fetching keys with clear errors."""

from __future__ import annotations

import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tomli_w

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from calib.camera import CalibrationError
from calib.formats import RigFormatError


def load_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; FileNotFoundError / RigFormatError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rig file not found: {path}")
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise RigFormatError(f"{path}: not valid TOML: {exc}") from None


def sniff_toml(path: Path) -> dict[str, Any] | None:
    """The parsed TOML of ``path`` if it is a readable TOML file, else ``None`` (for sniffers)."""
    path = Path(path)
    if not path.is_file() or path.suffix.lower() != ".toml":
        return None
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError):
        return None


def dump_toml(data: Mapping[str, Any], path: Path) -> None:
    """Write ``data`` as TOML (tomli_w; floats are written with ``repr``, so they round-trip exactly)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        tomli_w.dump(data, f)


def need(table: Mapping[str, Any], key: str, where: str) -> Any:
    """``table[key]`` or a RigFormatError naming ``where`` (``"file.toml [cam_01]"``) and the key."""
    if key not in table:
        raise RigFormatError(f"{where}: missing key '{key}' (has {sorted(table)})")
    return table[key]


def array(value: Any, shape: tuple[int, ...] | None, where: str, key: str) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (``None``: any), or a RigFormatError naming the key."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise RigFormatError(f"{where}: '{key}' is not numeric: {value!r}") from None
    if shape is not None and arr.shape != shape:
        raise RigFormatError(f"{where}: '{key}' must have shape {list(shape)}, got {list(arr.shape)}")
    return arr


def rotation_from(value: Any, where: str, key: str) -> np.ndarray:
    """A ``(3, 3)`` rotation from a Rodrigues vector (3 numbers) or a 3x3 matrix."""
    arr = array(value, None, where, key)
    if arr.size == 3:
        return cv2.Rodrigues(arr.reshape(3, 1))[0]
    if arr.shape == (3, 3):
        return arr
    raise RigFormatError(f"{where}: '{key}' must be a Rodrigues vector (3) or a 3x3 matrix, got shape {list(arr.shape)}")


def rodrigues(R: np.ndarray) -> list[float]:
    """The Rodrigues vector (axis * angle, radians) of rotation ``R`` as a list of 3 floats."""
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0].reshape(3).tolist()


def camera_error(exc: CalibrationError, where: str) -> RigFormatError:
    """Re-raise a camera validation error with the file it came from."""
    return RigFormatError(f"{where}: {exc}")


_NUM = re.compile(r"(\d+)$")


def numeric_suffix_key(name: str) -> tuple[str, int, str]:
    """Sort key that orders ``cam_2`` before ``cam_10`` (prefix, trailing number, full name)."""
    m = _NUM.search(name)
    if not m:
        return (name, -1, name)
    return (name[: m.start()], int(m.group(1)), name)
