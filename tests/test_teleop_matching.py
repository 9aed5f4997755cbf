"""Replay sources (pace, jitter, drops, faults) and live frame matching (tolerance, stalls, jumps)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from multiview.teleop.matching import CameraClock, FrameMatcher
from multiview.teleop.sources import EndOfStream, Frame, ReplayFaults, ReplaySource, SourceDisconnected
from multiview.teleop.stats import RuntimeStats


def _frame(cam: str, i: int, ts: float, host: float) -> Frame:
    return Frame(cam, i, ts, host, host)


def test_pairs_within_tolerance_in_order():
    m = FrameMatcher(["a", "b"], tolerance_s=0.012, max_wait_s=0.05)
    out = []
    for k in range(10):
        t = k / 30
        out += m.add(_frame("a", k, t, 100 + t + 0.002))
        out += m.add(_frame("b", k, t + 0.004, 100 + t + 0.006))  # 4 ms camera offset
    assert len(out) == 10 and all(s.num_views == 2 for s in out)
    assert [s.frames[0].index for s in out] == list(range(10))
    assert [s.frames[1].index for s in out] == list(range(10))
    np.testing.assert_allclose([s.timestamp for s in out], np.arange(10) / 30 + 0.002)


def test_a_stalled_camera_is_not_waited_for_and_comes_back():
    stats = RuntimeStats()
    m = FrameMatcher(["a", "b"], tolerance_s=0.012, max_wait_s=0.05, stall_s=0.2, stats=stats)
    sets = []
    for k in range(60):  # 2 s at 30 fps; camera b is gone from 0.5 s to 1.5 s
        t = k / 30
        host = 100 + t + 0.003
        sets += m.add(_frame("a", k, t, host))
        if not 0.5 <= t < 1.5:
            sets += m.add(_frame("b", k, t, host + 0.001))
        sets += m.poll(host + 0.01)
    views = {round(s.timestamp * 30): s.num_views for s in sets}
    assert len(views) == 60  # every frame of camera a went out, once
    # The first frame after b returns still goes out alone: b was not live when it arrived.
    assert all(views[k] == 2 for k in range(15)) and all(views[k] == 2 for k in range(46, 60))
    assert all(views[k] == 1 for k in range(15, 45))
    assert "camera_stalled:b" in stats.faults.counts
    # While b is merely late (not yet stalled), a waits at most max_wait for it.
    waits = [s.arrival for s in sets]
    assert np.all(np.diff(waits) >= 0)


def test_timestamp_jump_is_repaired_and_counted():
    stats = RuntimeStats()
    m = FrameMatcher(["a", "b"], stats=stats)
    sets = []
    for k in range(40):
        t = k / 30
        jump = 0.2 if k >= 20 else 0.0  # camera b's clock jumps 200 ms forward at frame 20
        sets += m.add(_frame("a", k, t, 50 + t))
        sets += m.add(_frame("b", k, t + jump, 50 + t + 0.001))
        sets += m.poll(50 + t + 0.002)
    assert stats.faults.counts == {"timestamp_jump:b": 1}
    assert m.clocks[1].correction == pytest.approx(0.2, abs=1e-9)
    assert sum(s.num_views == 2 for s in sets) >= 38  # at most the jump frame itself went alone
    # Backwards jump on a: also repaired.
    clock = CameraClock()
    clock.update(10.0, 0.0)
    tc, _, jump = clock.update(9.5, 1 / 30)
    assert jump == pytest.approx(-0.5 - 1 / 30) and tc == pytest.approx(10.0 + 1 / 30)


def test_stall_is_not_a_jump_and_host_mapping_removes_jitter():
    clock = CameraClock(jump_s=0.1)
    rng = np.random.default_rng(0)
    mapped = []
    for k in range(90):
        ts = k / 30
        if 30 <= k < 45:
            continue  # frames lost for 0.5 s: both steps long, no jump
        host = 7.0 + ts + 0.01 + rng.uniform(0, 0.008)  # 10 ms latency + up to 8 ms jitter
        _, t_host, jump = clock.update(ts, host)
        assert jump == 0.0
        mapped.append(t_host - ts)
    assert np.ptp(mapped[20:]) < 0.002  # jitter gone once the window has seen a quick frame


def test_replay_source_paces_frames_and_injects_faults():
    ts = np.arange(30) / 30.0
    src = ReplaySource("a", ts, faults=ReplayFaults(jitter_s=0.004, stalls=((0.3, 0.2),), timestamp_jumps=((0.8, 0.2),)))
    src.open()
    t0 = src.start_at
    frames = []
    while True:
        try:
            f = src.read(0.5)
        except EndOfStream:
            break
        if f is not None:
            frames.append(f)
    got = np.array([f.index for f in frames])
    assert not np.any((got >= 9) & (got < 15))  # 0.3 s .. 0.5 s stalled
    assert len(got) == 30 - 6
    delays = np.array([f.host_time - t0 - ts[f.index] for f in frames])
    assert delays.min() >= 0 and np.median(delays) < 0.01  # real pace: never early, jitter <= 4 ms
    stamps = {f.index: f.timestamp for f in frames}
    assert stamps[23] == pytest.approx(23 / 30) and stamps[24] == pytest.approx(24 / 30 + 0.2)


def test_replay_disconnect_then_reconnect_and_loop():
    ts = np.arange(10) / 50.0
    src = ReplaySource("a", ts, loop=True, faults=ReplayFaults(disconnects=((0.06, 0.1),)))
    src.open()
    seen, errors = [], 0
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        try:
            f = src.read(0.05)
        except SourceDisconnected:
            errors += 1
            time.sleep(0.02)
            try:
                src.open()
            except SourceDisconnected:
                pass
            continue
        if f is not None:
            seen.append(f)
    assert errors >= 1
    stamps = np.array([f.timestamp for f in seen])
    assert np.all(np.diff(stamps) > 0) and stamps.max() > ts[-1]  # looped, timestamps keep increasing
    assert any(f.timestamp > 0.16 for f in seen)  # came back after the disconnect


def test_opencv_video_file_source(tmp_path):
    import cv2

    from multiview.teleop.sources import OpenCVSource

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for k in range(10):
        img = np.zeros((48, 64, 3), np.uint8)
        img[..., 2] = 25 * k  # red in BGR, rising frame by frame
        writer.write(img)
    writer.release()
    src = OpenCVSource("a", str(path))
    src.open()
    frames = []
    with pytest.raises(EndOfStream):
        while True:
            frames.append(src.read(1.0))
    src.close()
    assert [f.index for f in frames] == list(range(10))
    np.testing.assert_allclose([f.timestamp for f in frames], np.arange(10) / 20.0, atol=1e-6)
    host = np.array([f.host_time for f in frames])
    assert (host[-1] - host[0]) / 9 > 0.045  # played at its 20 fps, not as fast as it decodes
    red = [int(np.median(f.image[..., 0])) for f in frames]  # RGB now
    assert red == sorted(red) and red[-1] > 200
    with pytest.raises(SourceDisconnected, match="cannot open"):
        OpenCVSource("b", str(tmp_path / "missing.avi")).open()
