"""The per-tick bound on published motion: closed-form steps, whole-body blending, and the replay faults."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_teleop_runtime import CAMS, collect, replay_setup, test_fuse, truth

from multiview.predictions import View
from multiview.teleop.estimator import ReplayEstimator
from multiview.teleop.motion import StepLimit, StepLimiter, root_turn_rad
from multiview.teleop.publisher import PoseBuffer, StreamPublisher
from multiview.teleop.runtime import RuntimeConfig, TeleopRuntime
from multiview.teleop.schema import PersonState
from multiview.teleop.sources import ReplayFaults
from multiview.teleop.subscriber import StreamSubscriber


def _body(x: float, yaw: float = 0.0, pid: int = 0) -> PersonState:
    q = Rotation.from_rotvec([0, 0, yaw]).as_quat(scalar_first=True)
    joints = np.linspace(0, 0.7, 24)[:, None] * [0.1, 0.2, 1.0] + [x, 0.0, 0.9]
    return PersonState(pid, joints[0].copy(), q, np.array([x, 0, 0]), joints, np.zeros((21, 3)), np.zeros(10),
                       np.array([0.5, 0.5]))


def test_a_jump_is_closed_in_steps_of_the_bound():
    lim = StepLimiter(StepLimit(max_step_m=0.05, max_turn_rad=0.0))
    first = lim((_body(0.0),))[0]
    assert not first.blending
    xs, flags = [], []
    for _ in range(10):
        p = lim((_body(0.4),))[0]
        xs.append(p.root_position[0])
        flags.append(p.blending)
        # The whole body moves together: bone vectors unchanged.
        np.testing.assert_allclose(p.joints - p.joints[0], first.joints - first.joints[0], atol=1e-12)
    np.testing.assert_allclose(xs, [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.4, 0.4], atol=1e-12)
    assert flags == [True] * 7 + [False] * 3


def test_a_turn_is_bounded_and_small_motion_passes_unchanged():
    lim = StepLimiter(StepLimit(max_step_m=0.05, max_turn_rad=math.radians(10)))
    lim((_body(0.0, 0.0),))
    turns = []
    prev = _body(0.0, 0.0).root_quat_wxyz
    for _ in range(10):
        p = lim((_body(0.0, math.pi / 2),))[0]
        turns.append(root_turn_rad(prev, p.root_quat_wxyz))
        prev = p.root_quat_wxyz
    np.testing.assert_allclose(turns, [math.radians(10)] * 9 + [0.0], atol=1e-9)
    small = _body(0.03, math.pi / 2 + 0.1)
    out = lim((small,))[0]
    assert not out.blending
    for k, v in small.arrays().items():
        np.testing.assert_array_equal(out.arrays()[k], v)


def test_a_person_absent_for_a_tick_comes_back_unbounded():
    lim = StepLimiter()
    lim((_body(0.0, pid=0), _body(1.0, pid=1)))
    lim((_body(0.0, pid=0),))  # person 1 dropped (after the publisher's hold)
    back = lim((_body(0.0, pid=0), _body(2.0, pid=1)))
    assert back[1].root_position[0] == 2.0 and not back[1].blending
    with pytest.raises(ValueError, match=">= 0"):
        StepLimit(max_step_m=-1.0)


SINGLE_VIEW_BIAS = np.array([0.4, 0.0, 0.0])  # m: a one-camera estimate off by 0.4 m, as in the teleop demo


def biased_fuse(views: Sequence[Sequence[View]], timestamp: float) -> list:
    """The runtime tests' fuser, with a single-view fallback 0.4 m off the two-view estimate."""
    people = test_fuse(views, timestamp)
    if people and people[0].single_view:
        p = people[0]
        people = [replace(p, root_position=p.root_position + SINGLE_VIEW_BIAS, transl=p.transl + SINGLE_VIEW_BIAS,
                          joints=p.joints + SINGLE_VIEW_BIAS)]
    return people


def test_view_drop_out_and_in_never_jumps_the_published_body():
    """The right camera drops out for 0.6 s (single-view fallback, 0.4 m off) and comes back."""
    sources, lookups = replay_setup(2.2, {"right": ReplayFaults(stalls=((0.8, 0.6),))})
    cfg = RuntimeConfig(filter=None, stall_s=0.2)
    limit = StepLimit(max_step_m=0.05)
    pub = StreamPublisher(PoseBuffer(cfg.stale_after_s, cfg.hold_s), "tcp://127.0.0.1:*", rate_hz=50, lag_s=0.06,
                          camera_names=CAMS, step_limit=limit)
    rt = TeleopRuntime(sources, ReplayEstimator(lookups), biased_fuse, pub, cfg)
    sub = StreamSubscriber(pub.endpoint)
    time.sleep(0.25)
    got, stop = [], threading.Event()
    th = collect(sub, stop, got)
    rt.run(2.6)
    time.sleep(0.1)
    stop.set()
    th.join()
    sub.close()
    msgs = [r.message for r in got]
    assert msgs and sum(m.single_view for m in msgs) > 10  # the fallback happened
    steps = [np.max(np.linalg.norm(b.people[0].joints - a.people[0].joints, axis=-1))
             for a, b in zip(msgs, msgs[1:]) if a.people and b.people and b.seq == a.seq + 1]
    assert len(steps) > 80 and max(steps) <= limit.max_step_m + 1e-9
    # Both transitions were limited: blending after the drop-out and after the drop-in ...
    blend_seq = [m.seq for m in msgs if m.blending]
    single_seq = [m.seq for m in msgs if m.single_view]
    assert any(s < min(single_seq) + 15 for s in blend_seq) and any(s > max(single_seq) - 2 for s in blend_seq)
    # ... and the stream reached each estimate: the biased one mid-fallback, the truth after.
    mid = [m for m in msgs if m.single_view and not m.blending and not m.stale]
    assert mid and all(np.linalg.norm(m.people[0].transl - truth(m.timestamp) - SINGLE_VIEW_BIAS) < 0.01 for m in mid)
    after = [m for m in msgs if m.people and not m.single_view and not m.blending and not m.stale
             and m.seq > max(single_seq)]
    assert after and all(np.linalg.norm(m.people[0].transl - truth(m.timestamp)) < 0.01 for m in after)
    assert rt.stats.counters["blending_messages"] >= len(blend_seq)  # counted at the sender (some may be lost)
