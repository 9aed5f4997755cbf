"""Teleop assembly in the library: the typed configuration, the registry by name, the CLI's mapping."""

from __future__ import annotations

from pathlib import Path

import pytest

from multiview.cli import build_parser
from multiview.cli.teleop import config_from_args
from multiview.teleop import registry
from multiview.teleop.config import AutoRig, PublishConfig, SourceConfig, TeleopConfig


def _args(*argv: str):
    return build_parser().parse_args(["teleop", *argv])


def test_publish_config_and_cli_default_to_the_step_limit_default():
    """One place for the per-tick bound's defaults: StepLimit's, in the options' units."""
    from multiview.teleop.motion import StepLimit, step_limit_or_none

    p = PublishConfig()
    assert step_limit_or_none(p.max_step_m, p.max_turn_deg, p.max_joint_step_m) == StepLimit()
    assert config_from_args(_args("--source", "synthetic")).publish == p


def test_cli_options_map_onto_the_typed_config():
    cfg = config_from_args(_args("--source", "replay:cap", "--rig", "auto:5", "--height", "1.8", "--stats-out",
                                 "run/s.json", "--speed", "2", "--estimator", "replay", "--rate", "25",
                                 "--no-filter", "--tolerance", "0.01", "--record", "x.npz", "--runtime", "onnxruntime",
                                 "--mode", "interpolate", "--lag", "0.08", "--max-step", "0"))
    assert cfg.rig == AutoRig(seconds=5.0, height_m=1.8, output=Path("run/s.rig.toml"))
    assert cfg.source == SourceConfig("replay:cap", speed=2.0)
    assert cfg.estimator.name == "replay" and cfg.fusion.runtime == "onnxruntime"
    assert cfg.publish == PublishConfig(None, "mvfuse", 25.0, 0.08, None, mode="interpolate", max_step_m=0.0)
    assert cfg.runtime.filter is None and cfg.runtime.tolerance_s == 0.01 and cfg.record
    assert config_from_args(_args("--source", "synthetic", "--rig", "auto")).rig.output == Path("teleop_stats.rig.toml")
    assert config_from_args(_args("--source", "synthetic", "--rig", "r.toml")).rig == "r.toml"
    with pytest.raises(ValueError, match="--height and --intrinsics are for --rig auto"):
        config_from_args(_args("--source", "synthetic", "--rig", "r.toml", "--height", "1.7"))
    with pytest.raises(ValueError, match="synthetic:SECONDS needs a number"):
        config_from_args(_args("--source", "synthetic:x"))


def test_unknown_names_say_what_is_registered():
    from multiview.teleop.assembly import build_teleop
    from multiview.teleop.config import FusionConfig

    with pytest.raises(ValueError, match=r"unknown source kind .*'webcam'.*camera, realsense, replay"):
        build_teleop(TeleopConfig(SourceConfig("webcam:0")))
    with pytest.raises(ValueError, match="already registered"):
        registry.register_estimator("replay", lambda *a: None)
    with pytest.raises(ValueError, match="without ':'"):
        registry.register_source("a:b", lambda *a: None)
    with pytest.raises(ValueError, match="fusion runtime: expected one of 'torch', 'onnxruntime', 'aoti'"):
        FusionConfig(runtime="tensorrt")


def test_registered_source_and_estimator_are_used_by_name():
    """A kind and an estimator added through the registry reach the runtime (the CLI and the demos
    get them the same way)."""
    from multiview.teleop.assembly import build_teleop
    from multiview.teleop.config import EstimatorConfig, FusionConfig
    from multiview.teleop.estimator import ReplayEstimator
    from test_teleop_pipeline import fusion_weights

    seen = {}

    def twice_as_fast(args, cfg, names):
        seen["source"] = (args, names)
        return registry.SOURCES["synthetic"](args, SourceConfig(cfg.spec, speed=2.0), names)

    class Counting(ReplayEstimator):
        pass

    def counting(cfg, src, K):
        seen["K"] = K
        return Counting.from_capture(src.capture)

    registry.register_source("fast", twice_as_fast)
    registry.register_estimator("counting", counting)
    try:
        setup = build_teleop(TeleopConfig(SourceConfig("fast:1"), estimator=EstimatorConfig("counting"),
                                          fusion=FusionConfig(model=fusion_weights()),
                                          publish=PublishConfig("tcp://127.0.0.1:*")))
    finally:
        del registry.SOURCES["fast"], registry.ESTIMATORS["counting"]
    try:
        rt = setup.runtime
        assert seen["source"] == ("1", None) and isinstance(rt.estimator, Counting)
        assert [s.speed for s in rt.sources] == [2.0, 2.0] and rt.cameras == ("cam0", "cam1")
        # The capture's rig: its intrinsics reach the estimator, its rotations the IMU check.
        assert set(seen["K"]) == {"cam0", "cam1"} and seen["K"]["cam0"].shape == (3, 3)
        assert set(rt.cam_from_world) == {"cam0", "cam1"} and setup.rig.names == ["cam0", "cam1"]
        assert "estimator counting" in setup.description
    finally:
        setup.runtime.publisher.close()
