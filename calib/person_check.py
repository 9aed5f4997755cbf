"""How accurate is a rig from the person? The walk's two halves, calibrated apart, compared.

A person calibration's error comes from the monocular errors in the frames it used, and how many
*independent* looks at the rig those frames hold depends on how fast the estimator's errors
change: frame to frame, or persisting over many frames (docs/calibration.md, "When the
estimator's errors persist"). No reprojection residual says which. Two halves of the walk, each
calibrated alone, share no frames, so how far their rigs differ measures the calibration's
spread from the data itself, persistence included. For independent errors a half holds half the
samples and the whole walk's error would be about half the halves' difference; measured
(``benchmarks/person_calib.py``: 2 and 4 cameras, three motions, errors independent or
persisting 0.5 s), the whole walk's worst relative rotation was 0.25-1.0x the halves' worst
difference (0.43-0.58x on 2 cameras with independent errors, 0.80-1.0x with persisting ones;
the maximum over 4 cameras' six pairs spreads more). A coarse check, then, but one that tells a
rig good to a degree from one off by several.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from calib.camera import Camera
from calib.person import PersonCalibration, PersonDetections, calibrate_from_people, rig_errors


@dataclass(frozen=True)
class SplitHalfCheck:
    """Two halves of a person calibration compared (module doc).

    Attributes:
        frames: ``(first, second)`` timeline frames of each half.
        rotation_deg: the halves' largest disagreement of a camera pair's relative rotation.
        centre_m: the largest camera-centre difference after a rigid alignment of the halves' rigs
            (each half at its own scale), metres.
        scale_ratio: the second half's mean baseline over the first's.
        gravity_deg: the angle between the halves' world up.
    """

    frames: tuple[int, int]
    rotation_deg: float
    centre_m: float
    scale_ratio: float
    gravity_deg: float

    def as_dict(self) -> dict[str, object]:
        """The fields, JSON-ready."""
        return {**asdict(self), "frames": list(self.frames)}


def _frames(det: PersonDetections, sl: slice) -> PersonDetections:
    """``det`` restricted to the timeline frames ``sl`` (every field is per frame, first axis)."""
    return replace(det, **{f.name: getattr(det, f.name)[sl] for f in fields(det) if getattr(det, f.name) is not None})


def split_half_check(cameras: Sequence[Camera], detections: Mapping[str, PersonDetections],
                     **calibrate_kw) -> tuple[SplitHalfCheck, tuple[PersonCalibration, PersonCalibration]]:
    """Calibrate the first and the second half of the timeline apart (``calibrate_from_people``
    with ``calibrate_kw``) and compare them (module doc).

    Returns:
        the comparison and the two halves' calibrations. A half that cannot be calibrated raises
        :class:`calib.person.PersonCalibrationError` (say so: the walk is too short to check).
    """
    T = next(iter(detections.values())).valid.shape[0]
    half = T // 2
    a, b = (calibrate_from_people(cameras, {n: _frames(d, s) for n, d in detections.items()}, **calibrate_kw)
            for s in (slice(0, half), slice(half, T)))
    e = rig_errors(b.rig, a.rig)
    check = SplitHalfCheck(frames=(half, T - half),
                           rotation_deg=float(max(e["relative_rotation_deg"].values(), default=0.0)),
                           centre_m=float(max(e["center_m"].values(), default=0.0)),
                           scale_ratio=float(e["scale"]), gravity_deg=float(e["gravity_deg"]))
    return check, (a, b)


__all__ = ["SplitHalfCheck", "split_half_check"]
