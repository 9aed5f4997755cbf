"""A whole multi-camera capture: read and write any layout (docs/capture_format.md)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from calib import Rig
from multiview.capture.files import read_camera_files, write_camera_files
from multiview.capture.layout import (
    LAYOUTS,
    CameraEntry,
    CaptureError,
    CaptureMeta,
    packed_path,
    read_meta,
    write_meta,
)
from multiview.capture.packed import read_packed, write_packed
from multiview.capture.track import BadEntry, CameraTrack
from multiview.predictions import View


@dataclass(frozen=True, eq=False)
class Capture:
    """A multi-camera recording: per camera every good prediction, plus every bad one with its reason.

    Attributes:
        root: the capture directory (``None`` for one built in memory).
        meta: the ``capture.toml`` contents.
        tracks: per camera name, in view order, its :class:`CameraTrack`.
        bad: frames or persons that could not be used (file, key, reason); nothing is dropped silently.
        rig: the rig, or ``None`` for an uncalibrated capture.
    """

    root: Path | None
    meta: CaptureMeta
    tracks: Mapping[str, CameraTrack]
    bad: tuple[BadEntry, ...] = ()
    rig: Rig | None = None

    @property
    def camera_names(self) -> list[str]:
        return self.meta.camera_names

    def views(self, camera: str | int, t: int) -> list[View]:
        """Persons seen by ``camera`` (name or view index) in its frame index ``t``."""
        name = self.camera_names[camera] if isinstance(camera, int) else camera
        return self.tracks[name].views(t)

    @property
    def ground_truth_path(self) -> Path | None:
        """Where the synthetic ground truth lives (``[ground_truth] path``), or ``None``."""
        gt = self.meta.ground_truth or {}
        if "path" not in gt or self.root is None:
            return None
        return (self.root / str(gt["path"])).resolve()

    def media_path(self, camera: str, kind: str) -> Path | None:
        """``kind`` = ``"images"`` or ``"video"`` of ``camera``, resolved against the root, or ``None``."""
        entry = self.meta.cameras[self.camera_names.index(camera)]
        rel = getattr(entry, kind)
        return None if rel is None or self.root is None else (self.root / rel).resolve()


def _rig_path(root: Path, meta: CaptureMeta) -> Path | None:
    return None if meta.rig is None else (root / meta.rig)


def load_capture_rig(root: str | Path, meta: CaptureMeta) -> Rig | None:
    """The rig ``capture.toml`` names (any format ``calib.io.load_rig`` reads), as it is.

    A rig lacking some capture cameras is not an error here: those cameras have no pose, so
    the calibrated uses leave them out and say so (:func:`cameras_not_in_rig`), the same policy
    as for a rig given on the command line.
    """
    from calib.io import load_rig

    path = _rig_path(Path(root), meta)
    if path is None:
        return None
    if not path.exists():
        raise FileNotFoundError(f"{path}: rig file named by {Path(root) / 'capture.toml'} (key 'rig') not found")
    return load_rig(path)


def cameras_not_in_rig(camera_names: Sequence[str], rig: Rig) -> list[str]:
    """The capture cameras (in view order) that ``rig`` has no camera of that name for."""
    return [n for n in camera_names if n not in rig.names]


def read_capture(root: str | Path, *, mmap: bool = True, load_rig: bool = True, progress: bool = True) -> Capture:
    """Read a capture directory in any layout.

    Args:
        root: the directory holding ``capture.toml``.
        mmap: packed layout: memory-map the arrays instead of reading them.
        load_rig: load and check the rig file (``False``: leave ``rig`` as ``None``).
        progress: show a progress bar per camera (file layouts, on a terminal).

    Returns:
        The capture. Corrupt prediction files or persons do not stop the read: they are
        left out of the tracks and listed in ``Capture.bad`` with file, key and reason.

    Raises:
        FileNotFoundError: no ``capture.toml``, a missing rig or packed file.
        CaptureError: an unreadable manifest, timestamps file, packed file or rig.
    """
    root = Path(root)
    meta = read_meta(root)
    tracks: dict[str, CameraTrack] = {}
    bad: list[BadEntry] = []
    for name in meta.camera_names:
        if meta.layout == "packed":
            track = read_packed(packed_path(root, name), mmap=mmap)
            if track.name != name:
                raise CaptureError(f"{packed_path(root, name)}: key 'name' is '{track.name}', expected '{name}'")
        else:
            track, b = read_camera_files(root, meta, name, progress=progress)
            bad.extend(b)
        tracks[name] = track
    rig = load_capture_rig(root, meta) if load_rig else None
    return Capture(root, meta, tracks, tuple(bad), rig)


def _relative(path: str | Path, root: Path) -> str:
    return os.path.relpath(Path(path).resolve(), root.resolve())


def write_capture(
    root: str | Path,
    tracks: Sequence[CameraTrack] | Mapping[str, CameraTrack],
    *,
    layout: str = "per_frame",
    file_format: str = "pkl",
    vertex_dtype: str = "float32",
    fps: float | None = None,
    rig: Rig | str | Path | None = None,
    topology: str = "mhr",
    cameras: Sequence[CameraEntry] | None = None,
    ground_truth: Mapping[str, object] | None = None,
    metadata: Mapping[str, str] | None = None,
    progress: bool = True,
) -> CaptureMeta:
    """Write a capture directory that :func:`read_capture` reads back identically.

    Args:
        root: the directory (created).
        tracks: one :class:`CameraTrack` per camera, in view order.
        layout: ``per_frame`` (one file per image holding all persons, as the estimator's
            list), ``per_person`` (one file per person) or ``packed`` (one ``.npz`` per camera).
        file_format: ``pkl``, ``json`` or ``npz`` for the file layouts.
        vertex_dtype: ``float32`` or ``float16`` for the packed layout (docs: precision).
        fps: nominal frame rate, recorded in ``capture.toml``.
        rig: a :class:`calib.Rig` (saved as ``rig.toml`` in mvfuse's format) or the path of
            an existing rig file in any format (recorded relative to ``root``, not copied).
        topology: ``"mhr"`` or ``"body"`` (vertices already in the body model's topology).
        cameras: camera entries with media paths (relative to ``root``); default: names only.
        ground_truth: the ``[ground_truth]`` table for synthetic captures (``path``, ``format``, ...).
        metadata: free-form strings.
    """
    from calib.io import save_rig

    root = Path(root)
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got '{layout}'")
    tracks = list(tracks.values()) if isinstance(tracks, Mapping) else list(tracks)
    entries = tuple(cameras) if cameras is not None else tuple(CameraEntry(t.name) for t in tracks)
    if [e.name for e in entries] != [t.name for t in tracks]:
        raise ValueError(f"camera entries {[e.name for e in entries]} do not match tracks {[t.name for t in tracks]}")
    root.mkdir(parents=True, exist_ok=True)
    rig_rel: str | None = None
    if isinstance(rig, Rig):
        save_rig(rig, root / "rig.toml")
        rig_rel = "rig.toml"
    elif rig is not None:
        rig_rel = _relative(rig, root)
    first = next((t for t in tracks if t.num_frames and t.valid.any()), None)
    meta = CaptureMeta(
        cameras=entries, layout=layout, file_format=file_format, fps=fps, rig=rig_rel, topology=topology,
        num_vertices=first.num_vertices if first else None,
        num_keypoints=int(first.keypoints_3d.shape[2]) if first else None,
        vertex_dtype=vertex_dtype, ground_truth=dict(ground_truth) if ground_truth else None,
        metadata=dict(metadata or {}),
    )
    for track in tracks:
        if layout == "packed":
            write_packed(track, packed_path(root, track.name), vertex_dtype)
        else:
            write_camera_files(root, track, layout, file_format, progress=progress)
    write_meta(meta, root)
    return meta


def relocate_meta(meta: CaptureMeta, src: Path, dst: Path, **changes: object) -> CaptureMeta:
    """``meta`` for a copy of the capture at ``dst``: relative rig, media and ground-truth paths re-pointed at ``src``."""
    def moved(rel: str | None) -> str | None:
        return None if rel is None else _relative(src / rel, dst)

    cams = tuple(CameraEntry(c.name, moved(c.images), moved(c.video)) for c in meta.cameras)
    gt = dict(meta.ground_truth) if meta.ground_truth else None
    if gt and isinstance(gt.get("path"), str):
        gt["path"] = moved(gt["path"])
    return replace(meta, cameras=cams, rig=moved(meta.rig), ground_truth=gt, **changes)  # type: ignore[arg-type]
