"""The live runtime end to end on replayed cameras: rate, accuracy, fault handling, flat memory.

Fusion here is a small test fuser (root = mean of the views' world-frame roots), so these
tests pin the runtime's own behaviour -- sync, faults, filter, publishing -- independently of
the fusion network; tests/test_teleop_pipeline.py runs the real per-frame pipeline.
"""

from __future__ import annotations

import resource
import threading
import time
from collections.abc import Sequence

import numpy as np
import pytest

from multiview.predictions import View
from multiview.teleop.estimator import ReplayEstimator
from multiview.teleop.fuse import person_state
from multiview.teleop.publisher import PoseBuffer, StreamPublisher
from multiview.teleop.runtime import RuntimeConfig, TeleopRuntime
from multiview.teleop.sources import Frame, ReplayFaults, ReplaySource
from multiview.teleop.subscriber import Received, StreamSubscriber

FPS = 30.0
CAMS = ("left", "right")
# cam_from_world of two cameras 3 m away, looking at the origin from -y and from +x.
R_CAM = {
    "left": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "right": np.array([[0.0, 1, 0], [0, 0, -1], [-1, 0, 0]]),
}
T_CAM = {"left": np.array([0.0, 1.0, 3.0]), "right": np.array([0.0, 1.0, 3.0])}


def truth(t: np.ndarray | float) -> np.ndarray:
    """World root trajectory, m: a slow sway along x."""
    t = np.asarray(t, float)
    return np.stack([0.4 * np.sin(1.5 * t), 0.1 * t, 0.9 + 0 * t], -1)


def make_view(cam: str, t: float, k: int) -> View:
    rng = np.random.default_rng(k)
    root_cam = R_CAM[cam] @ truth(t) + T_CAM[cam]
    verts = rng.normal(0, 0.2, (50, 3)).astype(np.float32)
    return View(vertices=verts, cam_t=root_cam.astype(np.float32), keypoints_3d=np.zeros((3, 3), np.float32),
                keypoints_2d=np.zeros((3, 2), np.float32), bbox=np.array([0, 0, 10, 10], np.float32),
                focal_length=1000.0, source=f"{cam}#{k}")


def test_fuse(views: Sequence[Sequence[View]], timestamp: float) -> list:
    """Mean of the views' world-frame roots (x_w = R^T (x_c - t)); one person, id 0."""
    roots, w = [], np.zeros(len(CAMS))
    for c, (cam, vs) in enumerate(zip(CAMS, views)):
        for v in vs:
            roots.append(R_CAM[cam].T @ (v.cam_t.astype(float) - T_CAM[cam]))
            w[c] = 1.0
    if not roots:
        return []
    root = np.mean(roots, 0)
    joints = np.tile(root, (24, 1)) + np.linspace(0, 0.7, 24)[:, None] * [0, 0, 1]
    return [person_state(0, np.zeros(3), np.zeros((21, 3)), np.zeros(10), root, joints, w / w.sum())]


test_fuse.__test__ = False  # a helper, not a test


def replay_setup(duration_s: float, faults: dict[str, ReplayFaults] | None = None, loop: bool = False):
    ts = np.arange(int(duration_s * FPS)) / FPS
    faults = faults or {}
    sources = [ReplaySource(c, ts, loop=loop, faults=faults.get(c, ReplayFaults())) for c in CAMS]
    n = len(ts)
    lookups = {c: (lambda k, c=c: [make_view(c, ts[k % n] + (k // n) * n / FPS, k)]) for c in CAMS}
    return sources, lookups


def collect(sub: StreamSubscriber, stop: threading.Event, out: list[Received]) -> threading.Thread:
    def run() -> None:
        while not stop.is_set():
            r = sub.recv(0.1)
            if r is not None:
                out.append(r)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def run_runtime(sources, estimator, duration_s: float, config: RuntimeConfig = RuntimeConfig(), rate_hz=50.0,
                lag_s=0.05, probe=None):
    pub = StreamPublisher(PoseBuffer(config.stale_after_s, config.hold_s), "tcp://127.0.0.1:*", rate_hz=rate_hz,
                          lag_s=lag_s, camera_names=CAMS)
    rt = TeleopRuntime(sources, estimator, test_fuse, pub, config)
    sub = StreamSubscriber(pub.endpoint)
    time.sleep(0.25)
    got: list[Received] = []
    stop = threading.Event()
    th = collect(sub, stop, got)
    rt.start()
    t_end = time.monotonic() + duration_s
    while time.monotonic() < t_end:
        time.sleep(0.05)
        if probe is not None:
            probe(rt)
    rt.stop()
    time.sleep(0.1)
    stop.set()
    th.join()
    sub.close()
    return rt, got


def test_replay_through_runtime_streams_50hz_that_matches_truth():
    sources, lookups = replay_setup(2.5, {"right": ReplayFaults(jitter_s=0.005, seed=3)})
    rt, got = run_runtime(sources, ReplayEstimator(lookups, delay_s=0.005), 2.6,
                          RuntimeConfig(filter=None))
    msgs = [r.message for r in got if r.message.people]
    assert len(msgs) > 0 and not any(r.message.has_nan() for r in got)
    span = got[-1].recv_time - got[0].recv_time
    assert len(got) >= 0.95 * 50 * span
    seqs = [r.message.seq for r in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    # Poses interpolated at the message timestamp match the trajectory (no filter here).
    live = [m for m in msgs if not m.stale and m.timestamp > 0.1]
    err = np.array([np.linalg.norm(m.people[0].transl - truth(m.timestamp)) for m in live])
    assert len(live) > 80 and np.percentile(err, 95) < 0.003
    assert sum(m.people[0].single_view for m in live) < 0.05 * len(live)
    s = rt.stats.summary()
    assert s["counters"]["fused_frames"] >= 0.9 * 2.4 * FPS and s["faults"] == {}
    for stage in ("estimate", "fuse", "filter", "sync_wait", "publish", "added"):
        assert s["latency_ms"][stage]["count"] > 0


def test_filter_lag_is_bounded():
    sources, lookups = replay_setup(2.0)
    _, got = run_runtime(sources, ReplayEstimator(lookups), 2.1)
    live = [r.message for r in got if r.message.people and not r.message.stale and r.message.timestamp > 0.5]
    err = np.array([np.linalg.norm(m.people[0].transl - truth(m.timestamp)) for m in live])
    # Up to 0.6 m/s of sway: the One Euro filter trails by well under 3 cm.
    assert len(live) > 50 and err.max() < 0.03


class FaultyEstimator(ReplayEstimator):
    """Raises for t in [2.8, 3.1), NaN for the left camera in [3.4, 3.7), nobody from 4.3 s on."""

    def estimate(self, frames: Sequence[Frame | None]):
        t = min(f.timestamp for f in frames if f is not None)
        if 2.8 <= t < 3.1:
            raise RuntimeError("CUDA out of memory (injected)")
        out = super().estimate(frames)
        if t >= 4.3:
            return [None if v is None else [] for v in out]
        if 3.4 <= t < 3.7 and frames[0] is not None:
            v = out[0][0]
            out[0] = [View(np.full_like(v.vertices, np.nan), v.cam_t, v.keypoints_3d, v.keypoints_2d, v.bbox)]
        return out


@pytest.mark.slow
def test_faults_give_flags_and_never_nan():
    faults = {"right": ReplayFaults(stalls=((0.5, 2.0),)),  # right camera gone for 2 s, 0.5 s .. 2.5 s
              "left": ReplayFaults(timestamp_jumps=((3.9, 0.2),))}  # left clock jumps +200 ms
    sources, lookups = replay_setup(5.0, faults)
    cfg = RuntimeConfig(stale_after_s=0.15, hold_s=0.5, stall_s=0.2)
    rt, got = run_runtime(sources, FaultyEstimator(lookups), 5.3, cfg)
    assert got and not any(r.has_nan() for r in got)
    # Messages by phase of the recording (received time ~ capture time + start offset).
    start = sources[0].start_at + (time.time() - time.monotonic())

    def phase(a: float, b: float) -> list:
        return [r.message for r in got if a <= r.recv_time - start < b]

    assert all(m.people and m.single_view for m in phase(0.85, 2.45))  # one camera left: single-view
    assert all(m.people and not m.single_view for m in phase(0.25, 0.45) + phase(2.75, 2.85))
    raised = phase(3.0, 3.1)  # estimator raising for 300 ms: the last pose is held, stale
    assert raised and all(m.people and m.stale for m in raised)
    assert all(m.people and m.single_view for m in phase(3.55, 3.7))  # NaN views dropped: right only
    after_jump = phase(4.0, 4.25)
    assert after_jump and all(m.people and not m.single_view and not m.stale for m in after_jump)
    assert any(m.people and m.stale for m in phase(4.5, 4.8))  # nobody seen: held, stale ...
    assert all(not m.people for m in phase(4.9, 5.0))  # ... then, after hold_s, no person
    f = rt.stats.faults.counts
    assert f["camera_stalled:right"] == 1 and f["estimator_error"] >= 5
    assert f["nan_prediction:left"] >= 5 and f["timestamp_jump:left"] == 1


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20


@pytest.mark.slow
def test_soak_memory_stays_flat():
    """20 s of looping replay with jitter, drops and an estimator delay; memory must not grow."""
    faults = {c: ReplayFaults(jitter_s=0.004, drop_prob=0.02, seed=i) for i, c in enumerate(CAMS)}
    sources, lookups = replay_setup(3.0, faults, loop=True)
    rss: list[tuple[float, float]] = []
    t0 = time.monotonic()

    def probe(rt):
        if not rss or time.monotonic() - rss[-1][0] - t0 > 1.0:
            rss.append((time.monotonic() - t0, _rss_mb()))

    rt, got = run_runtime(sources, ReplayEstimator(lookups, delay_s=0.01), 20.0, probe=probe)
    assert not any(r.has_nan() for r in got)
    span = got[-1].recv_time - got[0].recv_time
    assert len(got) >= 0.95 * 50 * span
    early = np.median([m for t, m in rss if 4 < t < 7])
    late = np.median([m for t, m in rss if t > 16])
    assert late - early < 8.0, rss
    assert rt.stats.summary()["counters"]["fused_frames"] > 0.9 * 19 * FPS


def test_camera_disconnect_and_reconnect():
    sources, lookups = replay_setup(2.0, {"right": ReplayFaults(disconnects=((0.6, 0.6),))})
    rt, got = run_runtime(sources, ReplayEstimator(lookups), 2.1, RuntimeConfig(stall_s=0.15))
    start = sources[0].start_at + (time.time() - time.monotonic())
    phase = lambda a, b: [r.message for r in got if a <= r.recv_time - start < b]  # noqa: E731
    assert all(m.people and m.single_view for m in phase(0.85, 1.15))
    assert all(m.people and not m.single_view for m in phase(1.5, 1.9))  # back, two views again
    f, c = rt.stats.faults.counts, rt.stats.counters
    assert f["camera_disconnected:right"] == 1 and c["camera_opened:right"] >= 2
    assert not any(r.has_nan() for r in got)


def test_recorder_keeps_the_fused_frames():
    from multiview.teleop.recorder import SessionRecorder

    sources, lookups = replay_setup(1.0)
    rec = SessionRecorder(CAMS, "test-body")
    pub = StreamPublisher(PoseBuffer(), "tcp://127.0.0.1:*", camera_names=CAMS)
    rt = TeleopRuntime(sources, ReplayEstimator(lookups), test_fuse, pub, RuntimeConfig(filter=None), on_sample=rec)
    rt.run(duration_s=1.4)
    r = rec.result()
    assert r.num_frames == rt.stats.counters["fused_frames"] >= 27 and r.num_people == 1 and r.valid.all()
    np.testing.assert_allclose(r.transl[0], truth(r.timestamps), atol=1e-5)
    np.testing.assert_allclose(r.view_weights[0], 0.5)
    assert abs(r.fps - FPS) < 0.5 and r.body_model == "test-body"


def test_imu_gravity_checks_that_the_rig_is_level():
    sources, lookups = replay_setup(0.5)
    pub = StreamPublisher(PoseBuffer(), "tcp://127.0.0.1:*", camera_names=CAMS)
    rt = TeleopRuntime(sources, ReplayEstimator(lookups), test_fuse, pub, cam_from_world=R_CAM)
    try:
        # Left camera looks horizontally: world down (-z) is +y in its frame.
        level = Frame("left", 0, 0.0, 0.0, 0.0, gravity=np.array([0.0, 1.0, 0.0]))
        assert rt.check_gravity(level) == pytest.approx(0.0, abs=1e-9)
        tilt = np.radians(10.0)
        tilted = Frame("right", 0, 0.0, 0.0, 0.0, gravity=np.array([0.0, np.cos(tilt), np.sin(tilt)]))
        assert rt.check_gravity(tilted) == pytest.approx(10.0)
        assert rt.check_gravity(tilted) is None  # once per camera
        assert set(rt.stats.faults.counts) == {"gravity_tilt:right"}
    finally:
        pub.close()


class FlakyDriver(ReplaySource):
    """A replay camera whose driver throws an unexpected error once, 0.4 s in."""

    def read(self, timeout_s: float):
        if not getattr(self, "_thrown", False) and time.monotonic() - self.start_at > 0.4:
            self._thrown = True
            raise RuntimeError("USB transfer error (injected)")
        return super().read(timeout_s)


def test_driver_error_is_contained_and_the_camera_reopened():
    ts = np.arange(int(1.2 * FPS)) / FPS
    sources = [ReplaySource("left", ts), FlakyDriver("right", ts)]
    _, lookups = replay_setup(1.2)
    rt, got = run_runtime(sources, ReplayEstimator(lookups), 1.3, RuntimeConfig(reconnect_s=(0.05, 0.2)))
    assert rt.stats.faults.counts.get("camera_error:right") == 1
    assert rt.stats.counters["camera_opened:right"] == 2
    start = sources[0].start_at + (time.time() - time.monotonic())
    late = [r.message for r in got if 0.8 <= r.recv_time - start < 1.1]
    assert late and all(m.people and not m.single_view for m in late)  # both cameras again


def test_ctrl_c_ends_the_run_cleanly():
    sources, lookups = replay_setup(3.0)
    pub = StreamPublisher(PoseBuffer(), "tcp://127.0.0.1:*", camera_names=CAMS)
    rt = TeleopRuntime(sources, ReplayEstimator(lookups), test_fuse, pub)

    def interrupt(stats):
        raise KeyboardInterrupt

    t0 = time.monotonic()
    summary = rt.run(duration_s=5.0, on_second=interrupt)
    assert summary["interrupted"] and time.monotonic() - t0 < 2.5
    assert summary["counters"]["fused_frames"] > 20
    assert not any(t.is_alive() for t in rt._threads)
