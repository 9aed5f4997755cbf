"""The teleop runtime's configuration as typed dataclasses (what ``mvfuse teleop`` options fill in).

:func:`multiview.teleop.assembly.build_teleop` turns a :class:`TeleopConfig` into a running
:class:`~multiview.teleop.runtime.TeleopRuntime`; sources and estimators are
looked up by name in :mod:`multiview.teleop.registry`. Nothing here imports torch or the fusion
model, so the CLI's parsers stay fast.

Example:
    >>> from multiview.teleop.config import AutoRig, SourceConfig, TeleopConfig
    >>> cfg = TeleopConfig(SourceConfig("synthetic:2"), rig=AutoRig(seconds=5.0))
    >>> cfg.estimator.name is None  # the source's default (replay for replay and synthetic sources)
    True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from multiview.teleop.motion import StepLimit
from multiview.teleop.runtime import RuntimeConfig

DEFAULT_AUTO_SECONDS = 10.0
_STEP_LIMIT = StepLimit()  # PublishConfig's default bound, in the options' units


@dataclass(frozen=True)
class SourceConfig:
    """Where frames come from.

    Attributes:
        spec: ``KIND:ARGS`` (``replay:DIR``, ``camera:0,1``, ``video:A.mp4,B.mp4``,
            ``realsense:SERIAL0,SERIAL1``, ``synthetic[:SECONDS]``, or a kind added with
            :func:`multiview.teleop.registry.register_source`); cameras in rig order.
        speed: replay speed factor (1: the recording's real pace).
        loop: replay: start over at the end.
        jitter_s: replay: up to this many seconds of injected delivery jitter per frame.
        drop_prob: replay: probability of an injected frame drop.
        seed: seed of the injected faults and of the ``synthetic`` capture.
    """

    spec: str
    speed: float = 1.0
    loop: bool = False
    jitter_s: float = 0.0
    drop_prob: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.speed <= 0:
            raise ValueError(f"source speed must be > 0, got {self.speed}")


@dataclass(frozen=True)
class EstimatorConfig:
    """The per-camera body estimator.

    Attributes:
        name: a name in :data:`multiview.teleop.registry.ESTIMATORS` (``replay``, ``synthetic``,
            ``sam3d``); ``None``: the source's default (``replay`` for replay and synthetic
            sources, else ``sam3d``).
        delay_s: replay estimator: seconds each call takes, to rehearse a real estimator's latency.
        sam3d_checkpoint: SAM 3D Body checkpoint file. sam3d_mhr: the MHR model file it loads.
        device: torch device for SAM 3D Body (``None``: cuda if available).
    """

    name: str | None = None
    delay_s: float = 0.0
    sam3d_checkpoint: str | None = None
    sam3d_mhr: str | None = None
    device: str | None = None


@dataclass(frozen=True)
class FusionConfig:
    """The per-frame fusion.

    Attributes:
        runtime: the fusion's engine, one of ``fusion_model.runtimes.RUNTIMES``: ``"torch"`` (eager),
            ``"onnxruntime"`` (the exported ONNX graph; ``pip install 'mvfuse[onnx]'``) or ``"aoti"``
            (single frames compiled by AOTInductor); ``fusion_model.graph_runtime.with_runtime``.
        model: fusion weights (``"default"``: the shipped weights for the stand-in body).
        body: body model file the weights were trained for (``None``: the stand-in).
        mhr_mapping, mhr_mesh: MHR -> body bridge assets for MHR predictions (``None``: from
            ``$MVFUSE_MHR_ASSETS``, else the shipped MHR -> stand-in map).
    """

    runtime: str = "torch"
    model: str = "default"
    body: str | None = None
    mhr_mapping: str | None = None
    mhr_mesh: str | None = None

    def __post_init__(self) -> None:
        from fusion_model.runtimes import check_runtime

        check_runtime(self.runtime, "fusion runtime")


@dataclass(frozen=True)
class PublishConfig:
    """The fixed-rate stream (docs/stream_schema.md).

    Attributes:
        endpoint: ZMQ endpoint to bind (``None``: the protocol's default).
        protocol: ``mvfuse``, ``sonic-v3`` or ``sonic-v2``.
        rate_hz: publish rate, Hz.
        lag_s: interpolate mode: how far the stream trails capture, seconds (``None``: automatic).
        person: SONIC protocols: the person id to send (``None``: lowest id).
        mode: ``"predict"`` (the newest fused pose carried forward to the send time) or ``"interpolate"``.
        horizon_s: predict mode: the longest prediction past the newest fused frame, seconds.
        max_step_m, max_turn_deg, max_joint_step_m: the most the published root moves (metres), the
            root turns (degrees) and a joint moves relative to the root (metres, root frame) per tick,
            each bound apart (:class:`~multiview.teleop.motion.StepLimit`); a farther estimate is
            blended toward and flagged; 0: no bound.
    """

    endpoint: str | None = None
    protocol: str = "mvfuse"
    rate_hz: float = 50.0
    lag_s: float | None = None
    person: int | None = None
    mode: str = "predict"
    horizon_s: float = 0.1
    max_step_m: float = _STEP_LIMIT.max_step_m
    max_turn_deg: float = _STEP_LIMIT.max_turn_deg
    max_joint_step_m: float = _STEP_LIMIT.max_joint_step_m

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError(f"publish rate must be > 0, got {self.rate_hz}")


@dataclass(frozen=True)
class AutoRig:
    """Calibrate the rig from the person during the first seconds of the run (``--rig auto[:SECONDS]``).

    Until the calibration is done the stream carries camera 0's single-view bodies, flagged
    ``single_view``, in a provisional world (camera 0 taken as level); then the fused bodies in the
    person's own world (``calib.person``: z up, floor at z = 0).

    Attributes:
        seconds: capture time to collect, counted from the first frame set with a person, seconds.
        height_m: the person's standing height (sole to top of head), metres: the scale, matched to the
            height measured from the person's bone lengths
            (``None``: from the predictions' depth).
        intrinsics: a rig file whose intrinsics to use (poses ignored); ``None``: the predictions'
            focal length and the image centre.
        output: where the calibrated rig is written (``None``: not written).
    """

    seconds: float = DEFAULT_AUTO_SECONDS
    height_m: float | None = None
    intrinsics: str | None = None
    output: Path | None = None

    def __post_init__(self) -> None:
        if not 1.0 <= self.seconds <= 600.0:
            raise ValueError(f"--rig auto:SECONDS: seconds must be in [1, 600], got {self.seconds}")
        if self.height_m is not None and not 0.5 <= self.height_m <= 2.5:
            raise ValueError(f"--height must be a standing height in metres in [0.5, 2.5], got {self.height_m}")


def parse_rig_spec(text: str | None) -> str | AutoRig | None:
    """``--rig`` text: a rig file path (returned as is), ``auto`` or ``auto:SECONDS`` (an :class:`AutoRig`)."""
    if text is None or not (text == "auto" or text.startswith("auto:")):
        return text
    _, _, rest = text.partition(":")
    if not rest:
        return AutoRig()
    try:
        seconds = float(rest)
    except ValueError:
        raise ValueError(f"--rig {text!r}: expected auto or auto:SECONDS, e.g. auto:10") from None
    return AutoRig(seconds=seconds)


@dataclass(frozen=True)
class TeleopConfig:
    """Everything :func:`~multiview.teleop.assembly.build_teleop` needs.

    Attributes:
        source: the cameras. rig: a rig file (any format ``calib.io.load_rig`` reads), an
            :class:`AutoRig` (calibrate from the person), or ``None`` (a replay capture's own rig).
        estimator, fusion, publish: see their classes.
        runtime: timings and the live filter (:class:`~multiview.teleop.runtime.RuntimeConfig`).
        record: keep the fused frames for a result file (:class:`~multiview.teleop.recorder.SessionRecorder`).
    """

    source: SourceConfig
    rig: str | Path | AutoRig | None = None
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    publish: PublishConfig = field(default_factory=PublishConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    record: bool = False
