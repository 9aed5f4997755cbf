"""``mvfuse capture check``: validate a capture and list every bad frame with its reason."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from multiview.capture.capture import cameras_not_in_rig, read_capture
from multiview.capture.layout import timestamps_path
from multiview.capture.packed import PACKED_FORMAT
from multiview.capture.track import BadEntry, CameraTrack

_CHUNK = 256  # frames per slice when scanning memory-mapped arrays


def scan_track(track: CameraTrack, file: str = "") -> list[BadEntry]:
    """Valid slots of a packed track holding NaN/inf or an unordered box (the file readers reject these on read)."""
    bad = []
    checks = ("vertices", "cam_t", "keypoints_3d", "keypoints_2d", "bbox")
    for start in range(0, track.num_frames, _CHUNK):
        sl = slice(start, start + _CHUNK)
        valid = np.asarray(track.valid[sl])
        for key in checks:
            arr = np.asarray(getattr(track, key)[sl])
            finite = np.isfinite(arr.reshape(*arr.shape[:2], -1)).all(-1)
            for t, p in zip(*np.nonzero(valid & ~finite)):
                bad.append(BadEntry(track.name, int(track.frame_ids[start + t]), int(p), file, key, "non-finite values"))
        box = np.asarray(track.bbox[sl])
        unordered = (box[..., 2] < box[..., 0]) | (box[..., 3] < box[..., 1])
        for t, p in zip(*np.nonzero(valid & unordered)):
            bad.append(BadEntry(track.name, int(track.frame_ids[start + t]), int(p), file, "bbox", "x2 < x1 or y2 < y1"))
    return bad


@dataclass
class CheckReport:
    """What ``mvfuse capture check`` found.

    Attributes:
        root: the capture directory.
        ok: no errors and no bad entries.
        errors: problems that stop the capture from being read (manifest, timestamps, rig, packed file).
        bad: frames or persons that cannot be used, each with file, key and reason.
        warnings: things that work but deserve a look (timestamps derived from fps, ...).
        cameras: per camera: frames, person slots, valid persons, first/last time (s).
    """

    root: str
    ok: bool = True
    errors: list[str] = field(default_factory=list)
    bad: list[BadEntry] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    cameras: dict[str, dict[str, Any]] = field(default_factory=dict)
    layout: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "root": self.root, "ok": self.ok, "layout": self.layout, "errors": self.errors,
            "warnings": self.warnings, "cameras": self.cameras,
            "bad": [{"camera": b.camera, "frame": b.frame, "person": b.person, "file": b.file, "key": b.key,
                     "reason": b.reason} for b in self.bad],
        }


def check_capture(root: str | Path) -> CheckReport:
    """Read the capture at ``root`` fully (rig included) and report everything wrong with it."""
    root = Path(root)
    report = CheckReport(str(root))
    try:
        cap = read_capture(root, progress=True)
    except (FileNotFoundError, ValueError) as exc:  # CaptureError, RigFormatError, CalibrationError
        report.errors.append(str(exc))
        report.ok = False
        return report
    report.layout = cap.meta.layout
    report.bad = list(cap.bad)
    for name, track in cap.tracks.items():
        if cap.meta.layout == "packed":
            report.bad.extend(scan_track(track, f"{root / 'cameras' / name}.npz ({PACKED_FORMAT})"))
        elif not timestamps_path(root, name).is_file():
            report.warnings.append(f"camera '{name}': no timestamps.csv; frame times derived from fps = {cap.meta.fps}")
        ts = np.asarray(track.timestamps)
        report.cameras[name] = {
            "frames": track.num_frames,
            "person_slots": track.num_persons,
            "persons": int(np.asarray(track.valid).sum()),
            "frames_with_persons": int(np.asarray(track.valid).any(1).sum()),
            "first_time_s": float(ts[0]) if len(ts) else None,
            "last_time_s": float(ts[-1]) if len(ts) else None,
        }
    if cap.rig is None:
        report.warnings.append("no rig: the capture is uncalibrated (capture.toml has no 'rig')")
    else:
        for name in cameras_not_in_rig(cap.camera_names, cap.rig):
            report.warnings.append(f"camera '{name}': not in the rig {root / str(cap.meta.rig)} (it has {cap.rig.names}); "
                                   "calibrated uses (reconstruct, view) leave it out")
    report.ok = not report.errors and not report.bad
    return report
