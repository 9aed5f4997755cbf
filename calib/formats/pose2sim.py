"""Pose2Sim's ``Calib*.toml``.

One table per camera, in file order (Pose2Sim uses the order of the tables): ``name``,
``size`` (floats, ``[width, height]``), ``matrix``, ``distortions`` (k1, k2, p1, p2; the
fisheye model's k1..k4 when ``fisheye = true``), ``rotation`` (Rodrigues, world -> camera),
``translation`` (world -> camera, metres), ``fisheye``; plus ``[metadata]`` with ``adjusted``
(bool) and ``error`` (float). A camera whose k3 (or later terms) is non-zero is written
with all its coefficients: Pose2Sim hands the list to OpenCV, which accepts 5, 8, 12 or 14.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from calib.formats import RigFormat, RigFormatError
from calib.formats._common import camera_error, dump_toml, load_toml, sniff_toml
from calib.formats._opencv_toml import camera_from_table, camera_to_table, is_camera_table, trim_dist
from calib.camera import CalibrationError
from calib.rig import Rig


def read(path: Path) -> Rig:
    doc = load_toml(path)
    cams = []
    for key, table in doc.items():
        if key == "metadata" or not is_camera_table(table):
            continue
        where = f"{path} [{key}]"
        cams.append(camera_from_table(table, str(table.get("name", key)), where))
    if not cams:
        raise RigFormatError(f"{path}: no camera tables (with 'matrix') found")
    meta_doc = doc.get("metadata", {})
    meta = {f"pose2sim_{k}": str(v).lower() if isinstance(v, bool) else str(v) for k, v in meta_doc.items()}
    try:
        return Rig(tuple(cams), "unknown", meta)
    except CalibrationError as exc:
        raise camera_error(exc, str(path)) from None


def write(rig: Rig, path: Path) -> None:
    doc: dict[str, Any] = {}
    for c in rig.cameras:
        t = camera_to_table(c, int_size=False, fisheye_key=True, min_dist=4)
        t["distortions"] = trim_dist(t["distortions"], 4)
        doc[c.name] = t
    error = rig.metadata.get("pose2sim_error", "0.0")
    try:
        error_value = float(error)
    except ValueError:
        error_value = 0.0
    doc["metadata"] = {"adjusted": rig.metadata.get("pose2sim_adjusted", "false") == "true", "error": error_value}
    dump_toml(doc, path)


def sniff(path: Path) -> bool:
    doc = sniff_toml(path)
    if doc is None:
        return False
    tables = [v for k, v in doc.items() if k != "metadata" and is_camera_table(v)]
    return bool(tables) and all("fisheye" in t for t in tables)


FORMAT = RigFormat("pose2sim", "Pose2Sim Calib.toml (Rodrigues world->cam, metres, fisheye flag)", "file",
                   (".toml",), read, write, sniff)
