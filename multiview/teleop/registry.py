"""Sources and estimators of the teleop runtime, by name.

:func:`~multiview.teleop.assembly.build_teleop` looks each part of a
:class:`~multiview.teleop.config.TeleopConfig` up here, so a new camera kind, estimator (e.g.
Fast SAM 3D Body) plugs in with one call and the CLI and the demos get it too:

* :data:`SOURCES`: ``KIND`` of ``--source KIND:ARGS`` -> :data:`SourceFactory`;
* :data:`ESTIMATORS`: ``--estimator NAME`` -> :data:`EstimatorFactory`.

The fusion's engine is ``FusionConfig.runtime`` (torch or ONNX Runtime).

Example:
    >>> from multiview.teleop.registry import ESTIMATORS, register_estimator
    >>> register_estimator("mine", lambda cfg, sources, K: my_estimator)  # doctest: +SKIP
    >>> sorted(ESTIMATORS)[:3]
    ['replay', 'sam3d', 'synthetic']
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from multiview.teleop.config import EstimatorConfig, SourceConfig

if TYPE_CHECKING:
    from calib import Rig
    from multiview.capture import Capture
    from multiview.teleop.estimator import Estimator
    from multiview.teleop.sources import FrameSource


@dataclass
class SourceSet:
    """What a source factory opened.

    Attributes:
        sources: one per camera, in rig order (their names are the rig's camera names).
        topology: the predictions' mesh topology, ``"mhr"`` (SAM 3D Body) or ``"body"``.
        default_estimator: the estimator used when the configuration names none.
        capture: a replayed capture (its recorded predictions), else ``None``.
        rig: the capture's own rig, else ``None``.
        workdir: a temporary folder to keep alive with the sources (a simulated capture), else ``None``.
    """

    sources: list[FrameSource]
    topology: str
    default_estimator: str
    capture: Capture | None = None
    rig: Rig | None = None
    workdir: tempfile.TemporaryDirectory | None = None


SourceFactory = Callable[[str, SourceConfig, "Sequence[str] | None"], SourceSet]
"""``factory(args, config, camera_names) -> SourceSet``: ``args`` is the text after ``KIND:``;
``camera_names`` the rig's cameras in order, ``None`` when the rig is calibrated live (the source
then names its cameras)."""

EstimatorFactory = Callable[[EstimatorConfig, SourceSet, "Mapping[str, np.ndarray | None]"], "Estimator"]
"""``factory(config, sources, intrinsics) -> Estimator``; ``intrinsics``: per camera its ``K``
``[3, 3]`` (pixels), ``None`` where it is not known yet (the rig is calibrated live)."""

def _replay(args: str, cfg: SourceConfig, names: Sequence[str] | None) -> SourceSet:
    from multiview.capture import read_capture
    from multiview.teleop.sources import ReplayFaults, capture_sources

    capture = read_capture(args, progress=False)
    names = list(capture.camera_names if names is None else names)
    missing = [n for n in names if n not in capture.camera_names]
    if missing:
        raise ValueError(f"{args}: the rig's cameras {missing} are not in the capture ({capture.camera_names})")
    faults = ReplayFaults(jitter_s=cfg.jitter_s, drop_prob=cfg.drop_prob, seed=cfg.seed)
    by_name = {s.name: s for s in capture_sources(capture, speed=cfg.speed, loop=cfg.loop,
                                                    faults={n: faults for n in capture.camera_names})}
    return SourceSet([by_name[n] for n in names], capture.meta.topology, "replay", capture, capture.rig)


def _synthetic(args: str, cfg: SourceConfig, names: Sequence[str] | None) -> SourceSet:
    from multiview.synth_capture import SynthCaptureConfig, synth_capture
    from multiview.teleop.sources import parse_source_spec

    _, (seconds,) = parse_source_spec(f"synthetic:{args}" if args else "synthetic")
    workdir = tempfile.TemporaryDirectory(prefix="mvfuse_teleop_synthetic_")
    frames = max(2, int(round(float(seconds) * 30.0)))
    root = Path(workdir.name) / "capture"
    synth_capture(root, SynthCaptureConfig(cameras=2, people=1, frames=frames, fps=30.0, seed=cfg.seed))
    out = _replay(str(root), cfg, names)
    out.workdir = workdir
    return out


def _live(kind: str) -> SourceFactory:
    def factory(args: str, cfg: SourceConfig, names: Sequence[str] | None) -> SourceSet:
        from multiview.teleop.sources import live_sources, parse_source_spec

        _, items = parse_source_spec(f"{kind}:{args}")
        names = [f"cam{i}" for i in range(len(items))] if names is None else names
        return SourceSet(live_sources(kind, items, names), "mhr", "sam3d")

    return factory


def _replay_estimator(cfg: EstimatorConfig, src: SourceSet, intrinsics: Mapping[str, np.ndarray | None]) -> Estimator:
    from multiview.teleop.estimator import ReplayEstimator

    if src.capture is None:
        raise ValueError("--estimator replay needs --source replay:DIR (recorded predictions)")
    return ReplayEstimator.from_capture(src.capture, delay_s=cfg.delay_s)


def _sam3d_estimator(cfg: EstimatorConfig, src: SourceSet, intrinsics: Mapping[str, np.ndarray | None]) -> Estimator:
    from multiview.teleop.estimator import Sam3dBodyEstimator

    if cfg.sam3d_checkpoint is None:
        raise ValueError("--estimator sam3d needs --sam3d-checkpoint (and --sam3d-mhr)")
    return Sam3dBodyEstimator.from_package(cfg.sam3d_checkpoint, cfg.sam3d_mhr, intrinsics, device=cfg.device)


SOURCES: dict[str, SourceFactory] = {
    "replay": _replay,
    "synthetic": _synthetic,
    "camera": _live("camera"),
    "video": _live("video"),
    "realsense": _live("realsense"),
}
ESTIMATORS: dict[str, EstimatorFactory] = {
    "replay": _replay_estimator,
    "sam3d": _sam3d_estimator,
    # The simulator's SAM 3D Body-like predictions, recorded with the simulated capture.
    "synthetic": _replay_estimator,
}


def _register(table: dict, what: str, name: str, factory: Callable, replace: bool) -> None:
    if not name or ":" in name or "," in name:
        raise ValueError(f"{what} name {name!r}: must be non-empty, without ':' or ','")
    if name in table and not replace:
        raise ValueError(f"{what} '{name}' is already registered (pass replace=True to override it)")
    table[name] = factory


def register_source(kind: str, factory: SourceFactory, *, replace: bool = False) -> None:
    """Make ``--source KIND:ARGS`` open ``factory(ARGS, config, camera_names)``."""
    _register(SOURCES, "source", kind, factory, replace)


def register_estimator(name: str, factory: EstimatorFactory, *, replace: bool = False) -> None:
    """Make ``--estimator NAME`` build ``factory(config, sources, intrinsics)``."""
    _register(ESTIMATORS, "estimator", name, factory, replace)


def lookup(table: Mapping[str, Callable], what: str, name: str) -> Callable:
    """``table[name]``, or a ``ValueError`` naming what is registered."""
    try:
        return table[name]
    except KeyError:
        raise ValueError(f"unknown {what} '{name}' (registered: {', '.join(sorted(table))})") from None
