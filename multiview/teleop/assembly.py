"""Assemble the teleop runtime from a :class:`~multiview.teleop.config.TeleopConfig`.

``mvfuse teleop`` and ``demos/teleop_two_cameras.py`` both call :func:`build_teleop`: sources and
estimator come from :mod:`multiview.teleop.registry` by name, then the fusion engine
(:class:`~multiview.teleop.fuse.PipelineEngine` on ``FusionConfig.runtime``), the fusion step (a fixed rig, or :class:`~multiview.teleop.autorig.LiveCalibration` for ``--rig auto``), the
publisher, the optional recorder and the :class:`~multiview.teleop.runtime.TeleopRuntime`.

Example:
    >>> from multiview.teleop.assembly import build_teleop
    >>> from multiview.teleop.config import PublishConfig, SourceConfig, TeleopConfig
    >>> setup = build_teleop(TeleopConfig(SourceConfig("synthetic:2"),
    ...                                   publish=PublishConfig("tcp://127.0.0.1:*")))  # doctest: +SKIP
    >>> summary = setup.runtime.run(duration_s=3.0)  # doctest: +SKIP
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from multiview.teleop.config import AutoRig, TeleopConfig
from multiview.teleop.registry import ESTIMATORS, SOURCES, lookup

if TYPE_CHECKING:
    from calib import Rig
    from multiview.teleop.autorig import CalibratedRig, LiveCalibration
    from multiview.teleop.recorder import SessionRecorder
    from multiview.teleop.runtime import TeleopRuntime


@dataclass
class TeleopSetup:
    """What :func:`build_teleop` assembled.

    Attributes:
        runtime: the runtime (``runtime.run(duration_s)`` runs it).
        rig: the rig it fuses with; ``None`` while ``--rig auto`` has not calibrated yet
            (then :attr:`live_calibration` holds the result when done).
        description: one line on what runs (cameras, source, estimator, stream).
        workdir: a temporary folder holding a simulated capture, kept alive with the runtime.
        recorder: the session recorder when ``config.record``.
        live_calibration: the ``--rig auto`` fusion step, else ``None``.
    """

    runtime: TeleopRuntime
    rig: Rig | None
    description: str
    workdir: tempfile.TemporaryDirectory | None = None
    recorder: SessionRecorder | None = None
    live_calibration: LiveCalibration | None = None


def build_teleop(config: TeleopConfig,
                 on_calibrated: Callable[[CalibratedRig], None] | None = None) -> TeleopSetup:
    """Sources, estimator, fusion, publisher and runtime from ``config`` (see module doc).

    Args:
        config: the configuration.
        on_calibrated: ``--rig auto``: called (from the runtime's work thread) with the calibrated
            rig when fusing with it starts.

    Raises:
        ValueError: a part of the configuration that cannot work, naming the option and value.
    """
    from calib import load_rig
    from multiview.teleop.fuse import PipelineEngine
    from multiview.teleop.motion import step_limit_or_none
    from multiview.teleop.publisher import PoseBuffer, StreamPublisher, default_endpoint
    from multiview.teleop.runtime import TeleopRuntime

    kind, _, args = config.source.spec.partition(":")
    open_sources = lookup(SOURCES, "source kind (--source KIND:ARGS)", kind)
    if config.estimator.name == "synthetic" and kind != "synthetic":
        raise ValueError("--estimator synthetic gives the simulator's predictions of a simulated scene: "
                         "use it with --source synthetic[:SECONDS]")
    auto = config.rig if isinstance(config.rig, AutoRig) else None
    rig = load_rig(config.rig) if config.rig is not None and auto is None else None
    src = open_sources(args, config.source, None if rig is None else rig.names)
    if rig is None and auto is None:
        if src.rig is None:
            raise ValueError("--rig is required (the capture names no rig; --rig auto calibrates from the person)")
        rig = src.rig
    names = [s.name for s in src.sources]
    intrinsics = load_rig(auto.intrinsics) if auto is not None and auto.intrinsics is not None else rig
    K = {n: (intrinsics[n].K if intrinsics is not None and n in intrinsics.names else None) for n in names}
    estimator_name = config.estimator.name or src.default_estimator
    estimator = lookup(ESTIMATORS, "estimator", estimator_name)(config.estimator, src, K)
    engine = PipelineEngine.load(config.fusion, src.topology)

    p = config.publish
    step_limit = step_limit_or_none(p.max_step_m, p.max_turn_deg, p.max_joint_step_m)
    pub = StreamPublisher(PoseBuffer(config.runtime.stale_after_s, config.runtime.hold_s),
                          p.endpoint or default_endpoint(p.protocol), rate_hz=p.rate_hz, lag_s=p.lag_s,
                          protocol=p.protocol, camera_names=tuple(names), person=p.person,
                          step_limit=step_limit, mode=p.mode, horizon_s=p.horizon_s)
    recorder = None
    if config.record:
        from multiview.teleop.recorder import SessionRecorder

        recorder = SessionRecorder(tuple(names), engine.body.kind, engine.body.fingerprint)
    live = None
    if auto is None:
        fuse, on_sample, on_frame_set = engine.fuse_fn(rig), recorder, None
    else:
        from multiview.teleop.autorig import LiveCalibration

        # A replay capture's own rig gives the image sizes (principal point at the centre), not the poses.
        sizes = {c.name: (c.width, c.height) for c in src.rig} if src.rig is not None else {}
        live = LiveCalibration(engine, names, src.topology, auto, intrinsics=intrinsics if auto.intrinsics else None,
                               image_sizes=sizes, stats=pub.stats)
        fuse, on_frame_set = live, live.observe
        # Only frames in the calibrated world go into the recording (one world per result file).
        on_sample = None if recorder is None else (lambda s: recorder(s) if live.last_fused else None)
    runtime = TeleopRuntime(src.sources, estimator, fuse, pub, config.runtime, on_sample=on_sample,
                            cam_from_world=None if rig is None else {c.name: c.R for c in rig},
                            on_frame_set=on_frame_set)
    if live is not None:
        def switched(cal: CalibratedRig) -> None:
            runtime.world_changed({c.name: c.R for c in cal.rig})
            if on_calibrated is not None:
                on_calibrated(cal)

        live.on_switch = switched
    rig_text = (f"rig from the person over the first {auto.seconds:g} s" if auto is not None else "rig "
                + str(config.rig if config.rig is not None else "of the capture"))
    how = (f"predicting up to {p.horizon_s * 1e3:.0f} ms ahead{', sending fresh frames at once' if pub.send_on_fresh else ''}"
           if p.mode == "predict" else f"interpolating, lag {'auto' if p.lag_s is None else f'{p.lag_s * 1e3:.0f} ms'}")
    desc = (f"{len(names)} cameras {names} from {config.source.spec}, {rig_text}, estimator {estimator_name}, "
            f"{p.protocol} at {p.rate_hz:g} Hz on {pub.endpoint} ({how})")
    return TeleopSetup(runtime, rig, desc, src.workdir, recorder, live)
