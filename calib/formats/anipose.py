"""anipose / aniposelib ``calibration.toml``.

Tables ``[cam_0]``, ``[cam_1]``, ... with ``name``, ``size`` (ints, ``[width, height]``),
``matrix``, ``distortions`` (OpenCV order, usually 5), ``rotation`` (Rodrigues,
world -> camera) and ``translation`` (world -> camera; anipose's unit is the board's, which
mvfuse takes as metres), plus ``[metadata]``.

Ordering: aniposelib sorts the table names as strings, so with 10+ cameras ``cam_10`` comes
before ``cam_2``. mvfuse orders cameras by the number in the table name instead
(``cam_0, cam_1, ..., cam_9, cam_10``), which is the order they were written in.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from calib.camera import CalibrationError
from calib.formats import RigFormat, RigFormatError
from calib.formats._common import camera_error, dump_toml, load_toml, numeric_suffix_key, sniff_toml
from calib.formats._opencv_toml import camera_from_table, camera_to_table, is_camera_table
from calib.rig import Rig

_OWN_META = ("source", "source_format")


def read(path: Path) -> Rig:
    doc = load_toml(path)
    keys = sorted((k for k, v in doc.items() if k != "metadata" and is_camera_table(v)), key=numeric_suffix_key)
    if not keys:
        raise RigFormatError(f"{path}: no camera tables (with 'matrix') found")
    cams = [camera_from_table(doc[k], str(doc[k].get("name", k)), f"{path} [{k}]") for k in keys]
    meta = {f"anipose_{k}": str(v) for k, v in doc.get("metadata", {}).items()}
    try:
        return Rig(tuple(cams), "unknown", meta)
    except CalibrationError as exc:
        raise camera_error(exc, str(path)) from None


def write(rig: Rig, path: Path) -> None:
    doc: dict[str, Any] = {}
    for i, c in enumerate(rig.cameras):
        doc[f"cam_{i}"] = camera_to_table(c, int_size=True, fisheye_key=c.model == "fisheye",
                                          min_dist=4 if c.model == "fisheye" else 5)
    doc["metadata"] = {k.removeprefix("anipose_"): v for k, v in rig.metadata.items() if k not in _OWN_META}
    dump_toml(doc, path)


def sniff(path: Path) -> bool:
    doc = sniff_toml(path)
    if doc is None:
        return False
    tables = [v for k, v in doc.items() if k != "metadata" and is_camera_table(v)]
    return bool(tables) and all("rotation" in t for t in tables) and not any("fisheye" in t or "port" in t for t in tables)


FORMAT = RigFormat("anipose", "anipose calibration.toml ([cam_N], Rodrigues world->cam; ordered by N)", "file",
                   (".toml",), read, write, sniff)
