"""The per-tick bound on published motion: closed-form steps of the root, its turn and the pose (each
bounded apart), noise that passes unflagged, and the replay faults."""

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


LOCAL = np.linspace(0, 0.7, 24)[:, None] * [0.1, 0.2, 1.0]  # m: joints relative to the root, root frame


def _body(x: float, yaw: float = 0.0, pid: int = 0, local: np.ndarray = LOCAL, y: float = 0.0) -> PersonState:
    """A body with its root at ``(x, y, 0.9)``, turned ``yaw`` about z, joints at ``local`` in the root's frame."""
    rot = Rotation.from_rotvec([0, 0, yaw])
    root = np.array([x, y, 0.9])
    joints = root + rot.apply(local)
    return PersonState(pid, joints[0].copy(), rot.as_quat(scalar_first=True), root - [0, 0, 0.9], joints,
                       np.zeros((21, 3)), np.zeros(10), np.array([0.5, 0.5]))


def _local(p: PersonState) -> np.ndarray:
    """Joints relative to the root in the root's frame, ``[24, 3]`` m (an independent inverse of ``_body``)."""
    return Rotation.from_quat(p.root_quat_wxyz, scalar_first=True).inv().apply(p.joints - p.root_position)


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
    for bad in ({"max_step_m": -1.0}, {"max_joint_step_m": -0.1}):
        with pytest.raises(ValueError, match=">= 0"):
            StepLimit(**bad)


def test_noise_level_motion_is_never_flagged():
    """A body walking at 2 m/s and turning 400 deg/s (under the root bounds) with every joint jittering
    by up to 0.2 m per tick relative to the root (under the pose bound): every tick goes out as it is,
    although each moves some joint by far more than the root bound in the world (the old whole-body test)."""
    rng = np.random.default_rng(0)
    lim = StepLimiter(StepLimit(max_step_m=0.05, max_turn_rad=math.radians(10), max_joint_step_m=0.25))
    prev, world_steps = None, []
    for k in range(60):
        # Jitter of at most 0.1 m about the pose: consecutive ticks differ by at most 0.2 m per joint.
        jitter = rng.normal(size=(24, 3))
        jitter *= rng.uniform(0, 0.1, (24, 1)) / np.linalg.norm(jitter, axis=-1, keepdims=True)
        jitter[0] = 0.0
        body = _body(0.04 * k, math.radians(8) * k, local=LOCAL + jitter)
        out = lim((body,))[0]
        assert not out.blending
        for key, v in body.arrays().items():
            np.testing.assert_array_equal(out.arrays()[key], v)
        if prev is not None:
            world_steps.append(np.max(np.linalg.norm(body.joints - prev.joints, axis=-1)))
        prev = body
    assert min(world_steps) > 0.05 and not lim.trips


def test_a_limb_jump_is_spread_over_ticks_with_the_root_untouched():
    """A re-association moves the left hand by 0.6 m and the right by 0.3 m relative to the root: the
    pose goes one fraction for all joints (the farthest at the bound), the root does not move."""
    lim = StepLimiter(StepLimit(max_step_m=0.05, max_turn_rad=math.radians(10), max_joint_step_m=0.25))
    lim((_body(1.0, 0.3),))
    jumped = LOCAL.copy()
    jumped[22] += [0.6, 0.0, 0.0]
    jumped[23] += [0.0, -0.3, 0.0]
    shares, flags = [], []
    for _ in range(5):
        p = lim((_body(1.0, 0.3, local=jumped),))[0]
        flags.append(p.blending)
        np.testing.assert_allclose(p.root_position, [1.0, 0.0, 0.9], atol=1e-12)
        # One fraction for the whole pose: every joint the same share of its own way.
        share = (_local(p)[22, 0] - LOCAL[22, 0]) / 0.6
        np.testing.assert_allclose(_local(p), LOCAL + share * (jumped - LOCAL), atol=1e-12)
        shares.append(share)
    np.testing.assert_allclose(shares, [0.25 / 0.6, 0.5 / 0.6, 1.0, 1.0, 1.0], atol=1e-12)
    assert flags == [True, True, False, False, False] and lim.trips == {"pose": 2}


def test_root_and_limb_bounds_are_independent():
    """A single-view fallback that moves the root by 0.4 m, turns it by 30 degrees and throws a hand by
    0.5 m: the pose arrives after two ticks (at 0.25 m a tick) while the root still walks in 5 cm steps
    and turns 10 degrees a tick; the limbs ride along with the bounded root."""
    lim = StepLimiter(StepLimit(max_step_m=0.05, max_turn_rad=math.radians(10), max_joint_step_m=0.25))
    lim((_body(0.0, 0.0),))
    jumped = LOCAL.copy()
    jumped[22] += [0.0, 0.0, -0.5]
    target = _body(0.0, math.radians(30), local=jumped, y=0.4)
    for k in range(1, 10):
        p = lim((target,))[0]
        np.testing.assert_allclose(p.root_position, [0.0, min(0.05 * k, 0.4), 0.9], atol=1e-12)
        np.testing.assert_allclose(Rotation.from_quat(p.root_quat_wxyz, scalar_first=True).as_rotvec(),
                                   [0, 0, math.radians(min(10 * k, 30))], atol=1e-12)
        np.testing.assert_allclose(_local(p), LOCAL + min(0.5 * k, 1.0) * (jumped - LOCAL), atol=1e-12)
        np.testing.assert_allclose(p.transl, p.root_position - [0, 0, 0.9], atol=1e-12)
        assert p.blending == (k < 8)
    assert lim.trips == {"root": 7, "turn": 2, "pose": 1}
    # Each bound alone: lifting the pose bound lets the hand arrive at once, the root still bounded.
    free = StepLimiter(StepLimit(max_step_m=0.05, max_turn_rad=0.0, max_joint_step_m=0.0))
    free((_body(0.0, 0.0),))
    p = free((target,))[0]
    np.testing.assert_allclose(_local(p), jumped, atol=1e-12)
    np.testing.assert_allclose(p.root_position, [0.0, 0.05, 0.9], atol=1e-12)
    assert free.trips == {"root": 1}


SINGLE_VIEW_BIAS = np.array([0.4, 0.0, 0.0])  # m: a one-camera estimate off by 0.4 m, as in the teleop demo
SINGLE_VIEW_HANDS = np.array([0.0, 0.5, 0.0])  # m: and its hands (joints 22, 23) off by 0.5 m more


def biased_fuse(views: Sequence[Sequence[View]], timestamp: float) -> list:
    """The runtime tests' fuser, with a single-view fallback 0.4 m off the two-view estimate (the hands 0.5 m more)."""
    people = test_fuse(views, timestamp)
    if people and people[0].single_view:
        p = people[0]
        joints = p.joints + SINGLE_VIEW_BIAS
        joints[22:] += SINGLE_VIEW_HANDS
        people = [replace(p, root_position=p.root_position + SINGLE_VIEW_BIAS, transl=p.transl + SINGLE_VIEW_BIAS,
                          joints=joints)]
    return people


def test_view_drop_out_and_in_never_jumps_the_published_body():
    """The right camera drops out for 0.6 s (single-view fallback, 0.4 m off, the hands 0.5 m more) and comes back."""
    sources, lookups = replay_setup(2.2, {"right": ReplayFaults(stalls=((0.8, 0.6),))})
    cfg = RuntimeConfig(filter=None, stall_s=0.2)
    limit = StepLimit(max_step_m=0.05, max_joint_step_m=0.2)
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
    pairs = [(a.people[0], b.people[0]) for a, b in zip(msgs, msgs[1:]) if a.people and b.people and b.seq == a.seq + 1]
    root_steps = [np.linalg.norm(b.root_position - a.root_position) for a, b in pairs]
    pose_steps = [np.max(np.linalg.norm((b.joints - b.root_position) - (a.joints - a.root_position), axis=-1))
                  for a, b in pairs]  # the root does not turn here: its frame is the world's
    assert len(pairs) > 80 and max(root_steps) <= limit.max_step_m + 1e-9
    assert max(pose_steps) <= limit.max_joint_step_m + 1e-9
    # Each bound did work at both transitions (how many ticks each trips depends on where the ticks
    # fall in the interpolated frame interval; the steps above bound them).
    assert rt.publisher.limiter.trips["root"] >= 10 and rt.publisher.limiter.trips["pose"] >= 2
    # Both transitions were limited: blending after the drop-out and after the drop-in ...
    blend_seq = [m.seq for m in msgs if m.blending]
    single_seq = [m.seq for m in msgs if m.single_view]
    assert any(s < min(single_seq) + 15 for s in blend_seq) and any(s > max(single_seq) - 2 for s in blend_seq)
    # ... and the stream reached each estimate (0.4 m at 5 cm a tick: 160 ms): the biased one in the
    # middle of the fallback (replay time 0.8 .. 1.4 s), the truth well after the camera is back.
    settled = [m for m in msgs if m.people and not m.blending and not m.stale]
    mid = [m for m in settled if 1.1 <= m.timestamp <= 1.35]
    assert mid and all(np.linalg.norm(m.people[0].transl - truth(m.timestamp) - SINGLE_VIEW_BIAS) < 0.01 for m in mid)
    after = [m for m in settled if m.timestamp >= 1.75]
    assert after and all(np.linalg.norm(m.people[0].transl - truth(m.timestamp)) < 0.01 for m in after)
    assert rt.stats.counters["blending_messages"] >= len(blend_seq)  # counted at the sender (some may be lost)


# --- the predicting publisher ------------------------------------------------------------------

def _moving(t: float, v: np.ndarray = np.array([0.8, -0.3, 0.1]), w: float = 2.0) -> PersonState:
    """A body translating at ``v`` m/s and turning at ``w`` rad/s about z (root and joint 4)."""
    rot = Rotation.from_rotvec([0, 0, w * t])
    joints = np.linspace(0, 0.7, 24)[:, None] * [0.1, 0.2, 1.0] + [0, 0, 0.9] + v * t
    pose = np.zeros((21, 3))
    pose[3] = [0, w * t, 0]
    return PersonState(0, joints[0].copy(), rot.as_quat(scalar_first=True), v * t, joints, pose, np.zeros(10),
                       np.array([0.5, 0.5]))


def _buffer(times: np.ndarray, **kw) -> PoseBuffer:
    from multiview.teleop.publisher import FusedSample

    buf = PoseBuffer(**kw)
    for t in times:
        buf.push(FusedSample(float(t), float(t), float(t), (_moving(float(t)),)), arrival=float(t) + 0.04)
    return buf


@pytest.mark.parametrize("velocity_frames", [1, 2, 3])
def test_prediction_is_exact_for_constant_velocity(velocity_frames):
    times = np.arange(6) / 30.0
    buf = _buffer(times)
    for ahead in (0.0, 0.02, 0.05, 0.09):
        t = times[-1] + ahead
        ts, src, (p,) = buf.query(t, now=times[-1] + 0.04, horizon_s=0.1, velocity_frames=velocity_frames)
        want = _moving(t)
        assert ts == pytest.approx(t) and src == times[-1]
        np.testing.assert_allclose(p.joints, want.joints, atol=1e-12)
        np.testing.assert_allclose(p.transl, want.transl, atol=1e-12)
        assert root_turn_rad(p.root_quat_wxyz, want.root_quat_wxyz) < 1e-9
        np.testing.assert_allclose(p.body_pose, want.body_pose, atol=1e-9)


def test_prediction_stops_at_the_horizon_and_needs_recent_frames():
    times = np.arange(4) / 30.0
    buf = _buffer(times)
    far = times[-1] + 0.5
    ts, _, (p,) = buf.query(far, now=times[-1] + 0.05, horizon_s=0.1)
    np.testing.assert_allclose(p.joints, _moving(times[-1] + 0.1).joints, atol=1e-12)  # held at the horizon
    assert ts == pytest.approx(times[-1] + 0.1)
    # Without a horizon the newest frame is held (the interpolating mode's behaviour).
    _, _, (p,) = buf.query(far, now=times[-1] + 0.05)
    np.testing.assert_allclose(p.joints, _moving(times[-1]).joints, atol=1e-12)
    # Two frames further apart than stale_after_s give no velocity: the newest is held.
    gap = _buffer(np.array([0.0, 0.3]), stale_after_s=0.15, hold_s=0.5)
    _, _, (p,) = gap.query(0.35, now=0.34, horizon_s=0.1)
    np.testing.assert_allclose(p.joints, _moving(0.3).joints, atol=1e-12)


def test_predicting_publisher_sends_the_pose_at_the_send_time():
    times = np.arange(5) / 30.0
    with StreamPublisher(_buffer(times), "tcp://127.0.0.1:*", mode="predict", horizon_s=0.1, step_limit=None,
                         camera_names=("a", "b")) as pub:
        assert pub.send_on_fresh  # the mvfuse protocol: fresh frames go out at once
        msg = pub.message_at(times[-1] + 0.03)
        assert msg.timestamp == pytest.approx(times[-1] + 0.03)
        np.testing.assert_allclose(msg.people[0].joints, _moving(times[-1] + 0.03).joints, atol=1e-12)
        pub.publish_once(times[-1] + 0.03)
        pub.publish_once(times[-1] + 0.5)
        h = pub.stats.histograms["horizon"]  # how far each message was predicted, capped at horizon_s
        assert h.n == 2 and h.min == pytest.approx(30.0) and h.max == pytest.approx(100.0)
    with StreamPublisher(PoseBuffer(), "tcp://127.0.0.1:*", mode="predict", protocol="sonic-v3") as pub:
        assert not pub.send_on_fresh  # SONIC counts one frame per 50 Hz step: the fixed rate stays
    with pytest.raises(ValueError, match="mode"):
        StreamPublisher(PoseBuffer(), "tcp://127.0.0.1:*", mode="guess")


def test_send_schedule():
    from multiview.teleop.publisher import next_send

    assert next_send(1.0, 0.98, None, 0.005) == 1.0  # nothing fresh: the tick
    assert next_send(1.0, 0.98, 0.983, 0.005) == pytest.approx(0.985)  # fresh, but min gap after the last send
    assert next_send(1.0, 0.97, 0.99, 0.005) == 0.99  # fresh, gap satisfied: at once
    assert next_send(1.0, 0.998, 0.999, 0.005) == 1.0  # the tick comes first


def test_predicting_stream_on_the_wire_follows_constant_velocity_exactly():
    """Fused frames at 30 fps of a body at constant velocity, 40 ms late; the threaded publisher
    sends on its clock and on fresh frames: every message is the exact pose at its own timestamp."""
    from multiview.teleop.publisher import FusedSample

    buf = PoseBuffer()
    stop = threading.Event()
    with StreamPublisher(buf, "tcp://127.0.0.1:*", mode="predict", horizon_s=0.1, step_limit=None,
                         camera_names=("a", "b")) as pub, StreamSubscriber(pub.endpoint) as sub:
        time.sleep(0.3)
        t0 = time.monotonic()

        def feed() -> None:
            k = 0
            while not stop.is_set():
                t_cap = t0 + k / 30
                wait = t_cap + 0.04 - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                buf.push(FusedSample(t_cap, t_cap - t0, time.time(), (_moving(t_cap - t0),)))
                k += 1

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        pub.start()
        got = []
        while time.monotonic() < t0 + 1.2:
            r = sub.recv(0.5)
            if r is not None and r.message.people and not r.message.stale:
                got.append(r.message)
        stop.set()
        th.join()
    assert len(got) > 30
    seqs = [m.seq for m in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    for m in got[3:]:  # past the first frames (no velocity yet)
        np.testing.assert_allclose(m.people[0].joints, _moving(m.timestamp).joints, atol=1e-9)


def test_bench_percentiles_of_known_values():
    from multiview.bench import percentiles

    assert percentiles([]) == {"p50": None, "p99": None, "max": None}
    # 0..100: the p-th percentile is p; a fifth decimal is rounded away.
    assert percentiles(np.arange(101) + 1e-5) == {"p50": 50.0, "p99": 99.0, "max": 100.0}


def test_bench_publish_keeps_each_fused_frame_set_with_its_own_cost():
    """Frame sets that fuse nobody are left out with their cost: the kept sets' compute times are
    theirs (each kept set sleeps 5 ms in the fusion; the empty ones return at once)."""
    from types import SimpleNamespace

    from multiview.bench.publish import fuse_timed
    from multiview.teleop.filters import LiveFilter

    stamps = np.arange(12) / 30.0
    empty = {0, 1, 2, 7}
    tracks = [SimpleNamespace(num_frames=12 + c, timestamps=np.append(stamps, 1.0)[: 12 + c] + 1e-3 * c,
                              views=lambda k: [k]) for c in range(2)]

    def fuse(views: Sequence[Sequence[int]], t: float) -> list[PersonState]:
        if views[0][0] in empty:
            return []
        time.sleep(0.005)
        return [_moving(t)]

    times, people, compute = fuse_timed(tracks, fuse, LiveFilter(params=None))
    kept = [k for k in range(12) if k not in empty]
    np.testing.assert_allclose(times, stamps[kept] + 5e-4)  # the cameras' mean time
    assert len(people) == len(compute) == len(kept) and np.all(compute >= 0.005), compute
    np.testing.assert_allclose([p[0].joints for p in people], [_moving(t).joints for t in times])


def test_bench_publish_scores_modes_against_a_closed_form_truth():
    """Constant velocity: the predicting stream is exact at its send time, the interpolating one
    trails by its lag (error = speed x lag); the predicting mode's added latency is the fusion time."""
    from multiview.bench.publish import FusedRun, simulate

    times = np.arange(90) / 30.0
    run = FusedRun(times, [(_moving(t, w=0.0),) for t in times], np.full(90, 0.002), times,
                   np.stack([_moving(t, w=0.0).joints for t in times]))
    pred = simulate(run, "predict", 0.03, 0.0, 50.0, 0, 0.1, None)
    interp = simulate(run, "interpolate", 0.03, 0.0, 50.0, 0, 0.1, None)
    assert pred["error_at_send_mm"]["joints_mean"] < 1e-6 and pred["pose_age_at_send_ms"]["p50"] == pytest.approx(0.0)
    # Only the start-up blends (the first frame is held until a second gives a velocity).
    assert pred["added_latency_ms"]["p99"] == pytest.approx(2.0) and pred["blending_messages"] == 1
    assert pred["limited_by"] == {"root": 1}  # the root caught up at 5 cm; the pose never moved
    free = simulate(run, "predict", 0.03, 0.0, 50.0, 0, 0.1, None, step_limit=None)
    assert free["blending_messages"] == 0 and free["limited_by"] == {}
    speed_mm_per_ms = np.linalg.norm([0.8, -0.3, 0.1])
    age = interp["pose_age_at_send_ms"]["p50"]
    assert age > 30  # the lag: the 30 ms delay plus about a period
    assert interp["error_at_send_mm"]["joints_mean"] == pytest.approx(speed_mm_per_ms * age, rel=0.05)
    assert interp["error_at_timestamp_mm"]["joints_mean"] < 1e-6
