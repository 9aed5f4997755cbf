"""caliscope's ``camera_array.toml``.

Current caliscope writes ``[cameras.<cam_id>]`` tables with ``cam_id``, ``size``
``[width, height]``, ``matrix``, ``distortions`` (5, OpenCV order), ``rotation`` (Rodrigues,
world -> camera; older files hold a 3x3 matrix, which is also read), ``translation``
(world -> camera, metres), ``fisheye``, and bookkeeping (``error``, ``rotation_count``,
``exposure``, ``grid_count``, ``ignore``). Older sessions kept ``[cam_<port>]`` tables with
``port`` in ``config.toml``; those are read too. Cameras are ordered by id; they are named
``cam_<id>``. Cameras without a pose (no rotation/translation) cannot be part of a rig.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from calib.camera import CalibrationError
from calib.formats import RigFormat, RigFormatError
from calib.formats._common import camera_error, dump_toml, load_toml, sniff_toml
from calib.formats._opencv_toml import camera_from_table, camera_to_table, is_camera_table, trim_dist
from calib.rig import Rig

_ID = re.compile(r"^(?:cam_)?(\d+)$")


def _camera_tables(doc: Mapping[str, Any]) -> list[tuple[int, str, Mapping[str, Any]]]:
    """``(id, section, table)`` for each camera, sorted by id."""
    out = []
    cameras = doc.get("cameras")
    if isinstance(cameras, Mapping):
        for key, t in cameras.items():
            m = _ID.match(str(key))
            if m and is_camera_table(t):
                out.append((int(t.get("cam_id", m.group(1))), f"cameras.{key}", t))
    for key, t in doc.items():  # legacy config.toml
        m = _ID.match(key)
        if m and key.startswith("cam_") and is_camera_table(t) and "port" in t:
            out.append((int(t["port"]), key, t))
    return sorted(out, key=lambda x: x[0])


def read(path: Path) -> Rig:
    doc = load_toml(path)
    tables = _camera_tables(doc)
    if not tables:
        raise RigFormatError(f"{path}: no caliscope camera tables ([cameras.N] with 'matrix') found")
    cams = []
    for cam_id, section, t in tables:
        where = f"{path} [{section}]"
        missing = [k for k in ("rotation", "translation") if t.get(k) is None]
        if missing:
            raise RigFormatError(f"{where}: camera {cam_id} has no pose (missing {missing}); calibrate its extrinsics first")
        cams.append(camera_from_table(t, f"cam_{cam_id}", where))
    try:
        return Rig(tuple(cams), "unknown", {})
    except CalibrationError as exc:
        raise camera_error(exc, str(path)) from None


def _cam_id(name: str, index: int, used: set[int]) -> int:
    m = re.search(r"(\d+)$", name)
    cid = int(m.group(1)) if m else index
    return max(used) + 1 if cid in used else cid


def write(rig: Rig, path: Path) -> None:
    cameras: dict[str, Any] = {}
    used: set[int] = set()
    for i, c in enumerate(rig.cameras):
        cid = _cam_id(c.name, i, used)
        used.add(cid)
        t = camera_to_table(c, int_size=True, fisheye_key=True, min_dist=4 if c.model == "fisheye" else 5)
        if c.model != "fisheye":
            t["distortions"] = trim_dist(t["distortions"], 5)
        cameras[str(cid)] = {
            "cam_id": cid, "size": t["size"], "rotation_count": 0, "matrix": t["matrix"],
            "distortions": t["distortions"], "translation": t["translation"], "rotation": t["rotation"],
            "fisheye": t["fisheye"],
        }
    dump_toml({"cameras": cameras}, path)


def sniff(path: Path) -> bool:
    doc = sniff_toml(path)
    return doc is not None and bool(_camera_tables(doc))


FORMAT = RigFormat("caliscope", "caliscope camera_array.toml ([cameras.N], Rodrigues or 3x3 world->cam)", "file",
                   (".toml",), read, write, sniff)
