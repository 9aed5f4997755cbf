"""Convert between the file layouts and the packed form (``mvfuse capture pack`` / ``unpack``)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

from multiview.capture.capture import read_capture, relocate_meta
from multiview.capture.layout import FILE_FORMATS, MANIFEST, CaptureError, packed_path, write_meta
from multiview.capture.files import write_camera_files
from multiview.capture.packed import write_packed
from multiview.capture.track import BadEntry

BAD_ENTRIES_CSV = "bad_entries.csv"


def write_bad_entries(path: Path, bad: list[BadEntry] | tuple[BadEntry, ...]) -> None:
    """The entries a conversion left out, one CSV row each (camera, frame, person, file, key, reason)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("camera", "frame", "person", "file", "key", "reason"))
        w.writerows((b.camera, "" if b.frame is None else b.frame, "" if b.person is None else b.person,
                     b.file, b.key, b.reason) for b in bad)


def _check_target(src: Path, dst: Path, overwrite: bool) -> None:
    if dst.resolve() == src.resolve():
        raise CaptureError(f"{dst}: the output must be a new directory, not the input capture")
    if (dst / MANIFEST).exists() and not overwrite:
        raise CaptureError(f"{dst}: already holds a capture; pass overwrite (--force) to replace it")


def pack_capture(src: str | Path, dst: str | Path, *, vertex_dtype: str = "float32", drop_extra: Sequence[str] = (),
                 overwrite: bool = False, progress: bool = True) -> list[BadEntry]:
    """Read the capture at ``src`` (any layout) and write it packed at ``dst``.

    The rig, media and ground truth stay where they are; ``dst/capture.toml`` points at
    them. Bad entries of ``src`` are left out and listed in ``dst/bad_entries.csv``.
    ``drop_extra`` names extra keys to leave out (e.g. ``mask``: an image-sized array per
    person); ``capture.toml`` records them under ``metadata.dropped_extra``.

    Returns:
        The bad entries (empty for a clean capture).
    """
    src, dst = Path(src), Path(dst)
    _check_target(src, dst, overwrite)
    cap = read_capture(src, load_rig=False, progress=progress)
    for name, track in cap.tracks.items():
        present = [k for k in drop_extra if k in track.extra]
        write_packed(track.without_extra(present), packed_path(dst, name), vertex_dtype)
    meta = dict(cap.meta.metadata)
    if drop_extra:
        meta["dropped_extra"] = ",".join(drop_extra)
    write_meta(relocate_meta(cap.meta, src, dst, layout="packed", vertex_dtype=vertex_dtype, metadata=meta), dst)
    if cap.bad:
        write_bad_entries(dst / BAD_ENTRIES_CSV, cap.bad)
    return list(cap.bad)


def unpack_capture(src: str | Path, dst: str | Path, *, layout: str = "per_frame", file_format: str = "pkl",
                   overwrite: bool = False, progress: bool = True) -> list[BadEntry]:
    """Write the capture at ``src`` (any layout) as prediction files (``per_frame`` / ``per_person``) at ``dst``."""
    if layout not in ("per_frame", "per_person"):
        raise ValueError(f"unpack layout must be per_frame or per_person, got '{layout}'")
    if file_format not in FILE_FORMATS:
        raise ValueError(f"file format must be one of {FILE_FORMATS}, got '{file_format}'")
    src, dst = Path(src), Path(dst)
    _check_target(src, dst, overwrite)
    cap = read_capture(src, load_rig=False, progress=progress)
    for track in cap.tracks.values():
        write_camera_files(dst, track, layout, file_format, progress=progress)
    write_meta(relocate_meta(cap.meta, src, dst, layout=layout, file_format=file_format), dst)
    if cap.bad:
        write_bad_entries(dst / BAD_ENTRIES_CSV, cap.bad)
    return list(cap.bad)
