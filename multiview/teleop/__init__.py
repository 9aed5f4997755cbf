"""Live two-camera teleop: capture -> sync -> estimate -> fuse -> filter -> fixed-rate ZMQ stream.

Assembled from a typed :class:`TeleopConfig` by :func:`build_teleop`; sources and estimators by
name (:func:`register_source`, :func:`register_estimator`); the fusion on torch or ONNX Runtime.

See docs/stream_schema.md for the message format and ``mvfuse teleop --help``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fusion_model._lazy import lazy_exports

# Lazy: the CLI's argument parsers need the endpoint and protocol constants, not the estimator,
# torch and the fusion model behind it (``mvfuse --help`` would pay seconds for them).
_EXPORTS: dict[str, str] = {
    "AutoRig": "multiview.teleop.config",
    "EstimatorConfig": "multiview.teleop.config",
    "FusionConfig": "multiview.teleop.config",
    "PublishConfig": "multiview.teleop.config",
    "SourceConfig": "multiview.teleop.config",
    "TeleopConfig": "multiview.teleop.config",
    "TeleopSetup": "multiview.teleop.assembly",
    "build_teleop": "multiview.teleop.assembly",
    "LiveCalibration": "multiview.teleop.autorig",
    "FusionEngine": "multiview.teleop.fuse",
    "PipelineEngine": "multiview.teleop.fuse",
    "register_estimator": "multiview.teleop.registry",
    "register_source": "multiview.teleop.registry",
    "Estimator": "multiview.teleop.estimator",
    "ReplayEstimator": "multiview.teleop.estimator",
    "Sam3dBodyEstimator": "multiview.teleop.estimator",
    "BodyFilterParams": "multiview.teleop.filters",
    "LiveFilter": "multiview.teleop.filters",
    "OneEuroFilter": "multiview.teleop.filters",
    "OneEuroParams": "multiview.teleop.filters",
    "FuseFn": "multiview.teleop.fuse",
    "person_state": "multiview.teleop.fuse",
    "pipeline_fuse": "multiview.teleop.fuse",
    "FrameMatcher": "multiview.teleop.matching",
    "FrameSet": "multiview.teleop.matching",
    "PoseBuffer": "multiview.teleop.publisher",
    "SessionRecorder": "multiview.teleop.recorder",
    "StreamPublisher": "multiview.teleop.publisher",
    "RuntimeConfig": "multiview.teleop.runtime",
    "TeleopRuntime": "multiview.teleop.runtime",
    "PersonState": "multiview.teleop.schema",
    "StreamMessage": "multiview.teleop.schema",
    "SonicEncoder": "multiview.teleop.sonic",
    "SonicStreamCheck": "multiview.teleop.sonic_check",
    "Frame": "multiview.teleop.sources",
    "OpenCVSource": "multiview.teleop.sources",
    "RealSenseSource": "multiview.teleop.sources",
    "ReplayFaults": "multiview.teleop.sources",
    "ReplaySource": "multiview.teleop.sources",
    "StreamSubscriber": "multiview.teleop.subscriber",
}


__getattr__ = lazy_exports(__name__, _EXPORTS)


if TYPE_CHECKING:
    from multiview.teleop.config import AutoRig as AutoRig
    from multiview.teleop.config import EstimatorConfig as EstimatorConfig
    from multiview.teleop.config import FusionConfig as FusionConfig
    from multiview.teleop.config import PublishConfig as PublishConfig
    from multiview.teleop.config import SourceConfig as SourceConfig
    from multiview.teleop.config import TeleopConfig as TeleopConfig
    from multiview.teleop.assembly import TeleopSetup as TeleopSetup
    from multiview.teleop.assembly import build_teleop as build_teleop
    from multiview.teleop.autorig import LiveCalibration as LiveCalibration
    from multiview.teleop.fuse import FusionEngine as FusionEngine
    from multiview.teleop.fuse import PipelineEngine as PipelineEngine
    from multiview.teleop.registry import register_estimator as register_estimator
    from multiview.teleop.registry import register_source as register_source
    from multiview.teleop.estimator import Estimator as Estimator
    from multiview.teleop.estimator import ReplayEstimator as ReplayEstimator
    from multiview.teleop.estimator import Sam3dBodyEstimator as Sam3dBodyEstimator
    from multiview.teleop.filters import BodyFilterParams as BodyFilterParams
    from multiview.teleop.filters import LiveFilter as LiveFilter
    from multiview.teleop.filters import OneEuroFilter as OneEuroFilter
    from multiview.teleop.filters import OneEuroParams as OneEuroParams
    from multiview.teleop.fuse import FuseFn as FuseFn
    from multiview.teleop.fuse import person_state as person_state
    from multiview.teleop.fuse import pipeline_fuse as pipeline_fuse
    from multiview.teleop.matching import FrameMatcher as FrameMatcher
    from multiview.teleop.matching import FrameSet as FrameSet
    from multiview.teleop.publisher import PoseBuffer as PoseBuffer
    from multiview.teleop.recorder import SessionRecorder as SessionRecorder
    from multiview.teleop.publisher import StreamPublisher as StreamPublisher
    from multiview.teleop.runtime import RuntimeConfig as RuntimeConfig
    from multiview.teleop.runtime import TeleopRuntime as TeleopRuntime
    from multiview.teleop.schema import PersonState as PersonState
    from multiview.teleop.schema import StreamMessage as StreamMessage
    from multiview.teleop.sonic import SonicEncoder as SonicEncoder
    from multiview.teleop.sonic_check import SonicStreamCheck as SonicStreamCheck
    from multiview.teleop.sources import Frame as Frame
    from multiview.teleop.sources import OpenCVSource as OpenCVSource
    from multiview.teleop.sources import RealSenseSource as RealSenseSource
    from multiview.teleop.sources import ReplayFaults as ReplayFaults
    from multiview.teleop.sources import ReplaySource as ReplaySource
    from multiview.teleop.subscriber import StreamSubscriber as StreamSubscriber

__all__ = sorted(_EXPORTS)
