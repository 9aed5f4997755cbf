"""Fixed-rate publisher: interpolation, lag, staleness, the ZMQ stream, the client and `mvfuse listen`."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multiview.cli import main as cli_main
from multiview.teleop.publisher import FusedSample, PoseBuffer, StreamPublisher, interpolate_person
from multiview.teleop.schema import PersonState
from multiview.teleop.subscriber import StreamSubscriber

ENDPOINT = "tcp://127.0.0.1:*"


def _person(x: float, yaw: float, pid: int = 0, single: bool = False) -> PersonState:
    q = Rotation.from_rotvec([0, 0, yaw]).as_quat(scalar_first=True)
    joints = np.zeros((24, 3)) + [x, 0.0, 0.9]
    pose = np.zeros((21, 3))
    pose[3] = [yaw, 0, 0]
    return PersonState(pid, joints[0].copy(), q, np.array([x, 0, 0]), joints, pose, np.full(10, x),
                       np.array([1.0 - x, x]), single_view=single)


def test_interpolation_is_linear_and_slerp():
    p = interpolate_person(_person(0.0, 0.0), _person(1.0, np.pi / 2), 0.25)
    np.testing.assert_allclose(p.root_position, [0.25, 0, 0.9])
    np.testing.assert_allclose(Rotation.from_quat(p.root_quat_wxyz, scalar_first=True).as_rotvec(), [0, 0, np.pi / 8])
    np.testing.assert_allclose(p.body_pose[3], [np.pi / 8, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p.view_weights, [0.75, 0.25])
    # Shortest arc: q and -q are the same rotation.
    q1 = _person(1.0, 0.2)
    q1 = PersonState(**{**q1.__dict__, "root_quat_wxyz": -q1.root_quat_wxyz})
    mid = interpolate_person(_person(0.0, 0.0), q1, 0.5)
    assert Rotation.from_quat(mid.root_quat_wxyz, scalar_first=True).magnitude() == pytest.approx(0.1)


def test_buffer_lag_hold_stale_and_no_person():
    buf = PoseBuffer(stale_after_s=0.15, hold_s=0.5)
    assert buf.query(10.0, now=10.0) is None
    buf.push(FusedSample(10.0, 100.0, 1e9, (_person(0.0, 0.0),)), arrival=10.02)
    buf.push(FusedSample(10.1, 100.1, 1e9 + 0.1, (_person(1.0, 0.0, single=True),)), arrival=10.12)
    assert not buf.push(FusedSample(10.05, 100.05, 1e9, ()), arrival=10.13)  # out of order: refused
    ts, src, people = buf.query(10.06, now=10.13)
    assert ts == pytest.approx(100.06) and people[0].root_position[0] == pytest.approx(0.6)
    assert people[0].single_view and not people[0].stale  # flags from the nearer frame
    _, _, people = buf.query(10.3, now=10.2)  # beyond the newest: hold it, fresh
    assert people[0].root_position[0] == 1.0 and not people[0].stale
    _, _, people = buf.query(10.3, now=10.4)  # nothing new for 0.28 s: stale
    assert people[0].root_position[0] == 1.0 and people[0].stale
    _, _, people = buf.query(10.5, now=10.7)  # after hold_s: no person
    assert people == ()


def test_person_missing_from_new_frames_is_held_stale():
    buf = PoseBuffer(stale_after_s=0.15, hold_s=0.5)
    buf.push(FusedSample(1.0, 1.0, 0.0, (_person(0.0, 0, pid=0), _person(0.5, 0, pid=1))), arrival=1.0)
    buf.push(FusedSample(1.1, 1.1, 0.0, (_person(0.1, 0, pid=0),)), arrival=1.1)
    buf.push(FusedSample(1.2, 1.2, 0.0, (_person(0.2, 0, pid=0),)), arrival=1.2)
    _, _, people = buf.query(1.15, now=1.2)
    assert [p.person_id for p in people] == [0, 1]
    assert not people[0].stale and people[1].stale and people[1].root_position[0] == 0.5


def test_fixed_rate_stream_reaches_a_subscriber():
    buf = PoseBuffer()
    with StreamPublisher(buf, ENDPOINT, rate_hz=50, lag_s=0.0, camera_names=("a", "b")) as pub:
        sub = StreamSubscriber(pub.endpoint)
        time.sleep(0.3)  # let the subscription reach the publisher
        stop = threading.Event()

        def feed() -> None:  # fused frames at 30 fps, moving at 1 m/s
            t0 = time.monotonic()
            while not stop.is_set():
                t = time.monotonic()
                buf.push(FusedSample(t, t - t0, time.time(), (_person(t - t0, 0.0),)))
                time.sleep(1 / 30)

        threading.Thread(target=feed, daemon=True).start()
        pub.start()
        got = []
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            r = sub.recv(0.5)
            if r is not None:
                got.append(r)
        stop.set()
        sub.close()
    msgs = [r.message for r in got]
    assert len(msgs) >= 0.95 * 1.5 * 50 - 2
    seqs = [m.seq for m in msgs]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost on loopback
    rate = (len(got) - 1) / (got[-1].recv_time - got[0].recv_time)
    assert 45 < rate < 55
    # The pose moves smoothly at 1 m/s (interpolated or held, never jumping back).
    xs = np.array([m.people[0].root_position[0] for m in msgs if m.people])
    assert np.all(np.diff(xs) >= -1e-9) and not any(m.has_nan() for m in msgs)


def test_listen_json_summary(capsys):
    buf = PoseBuffer()
    now = time.monotonic()
    buf.push(FusedSample(now, 5.0, time.time(), (_person(0.0, 0.0),)))
    with StreamPublisher(buf, ENDPOINT, rate_hz=100, lag_s=0.0, camera_names=("a", "b")) as pub:
        pub.start()
        code = cli_main(["listen", pub.endpoint, "--count", "30", "--timeout", "3", "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0 and len(out) == 1
    s = json.loads(out[0])
    assert s["received"] == 30 and s["nan_messages"] == 0
    assert 80 < s["rate_hz"] < 120
    assert s["stale_messages"] + s["no_person_messages"] > 0  # one frame, never refreshed
    # Its held copies are summarised apart from the live latency.
    ages = s["stale_age_ms"] if s["stale_messages"] else s["latency_ms"]
    assert ages["p50"] is not None and ages["p99"] >= ages["p50"]
    assert s["latency_ms"]["count"] + s["stale_age_ms"]["count"] == 30 - s["no_person_messages"]


def test_listen_times_out_without_publisher(capsys):
    code = cli_main(["listen", "tcp://127.0.0.1:1", "--timeout", "0.3", "--json"])
    assert code == 1 and json.loads(capsys.readouterr().out)["received"] == 0


def test_sonic_protocol_on_the_wire():
    buf = PoseBuffer()
    buf.push(FusedSample(time.monotonic(), 0.0, time.time(), (_person(0.0, 0.3),)))
    with StreamPublisher(buf, ENDPOINT, rate_hz=100, lag_s=0.0, protocol="sonic-v2", camera_names=("a", "b")) as pub:
        with StreamSubscriber(pub.endpoint, protocol="sonic-v2") as sub:
            time.sleep(0.2)
            pub.start()
            frames = [sub.recv(1.0) for _ in range(5)]
    idx = [int(f.sonic["frame_index"][0]) for f in frames]
    assert idx == list(range(idx[0], idx[0] + 5))
    assert frames[0].sonic["smpl_joints"].shape == (1, 24, 3) and frames[0].latency_ms is None


def test_latest_drops_the_backlog():
    buf = PoseBuffer()
    buf.push(FusedSample(time.monotonic(), 0.0, time.time(), (_person(0.0, 0.0),)))
    with StreamPublisher(buf, ENDPOINT, rate_hz=200, lag_s=0.0, camera_names=("a", "b")) as pub:
        with StreamSubscriber(pub.endpoint) as sub:
            time.sleep(0.2)
            for _ in range(10):
                pub.publish_once()
            time.sleep(0.1)
            got = sub.latest(1.0)
            assert got is not None and got.message.seq == 9 and sub.recv(0.05) is None


def _stream_with_delay(lag_s, delay_s=0.08, seconds=1.6):
    """Fused frames at 30 fps reaching the buffer delay_s after capture; the messages sent."""
    buf = PoseBuffer()
    stop = threading.Event()
    with StreamPublisher(buf, ENDPOINT, rate_hz=50, lag_s=lag_s, camera_names=("a", "b")) as pub:
        def feed() -> None:
            t0 = time.monotonic()
            k = 0
            while not stop.is_set():
                t_cap = t0 + k / 30
                wait = t_cap + delay_s - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                buf.push(FusedSample(t_cap, k / 30, time.time(), (_person(k / 30, 0.0),)))
                k += 1

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        msgs = []
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            msgs.append(pub.publish_once())
            time.sleep(0.02)
        stop.set()
        th.join()
        return msgs, pub.lag_s


def test_auto_lag_covers_the_pipeline_delay_so_ticks_interpolate():
    msgs, lag = _stream_with_delay(None)
    assert 0.09 < lag < 0.16  # 80 ms delay + one 33 ms period
    ts = np.array([m.timestamp for m in msgs[-40:]])
    assert np.mean(np.diff(ts) > 1e-9) > 0.9  # nearly every tick between two frames: time advances
    held, _ = _stream_with_delay(0.03)  # a lag shorter than the delay: ticks hold the newest frame
    ts = np.array([m.timestamp for m in held[-40:]])
    assert np.mean(np.diff(ts) > 1e-9) < 0.8
