"""SONIC protocols v2 and v3: SONIC's own packer's bytes, the stream checks, the live stream and `mvfuse listen`."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zmq
from scipy.spatial.transform import Rotation

from multiview.cli import main as cli_main
from multiview.cli.listen import _line, listen
from multiview.teleop import schema, sonic
from multiview.teleop.publisher import (
    SONIC_DEFAULT_ENDPOINT,
    FusedSample,
    PoseBuffer,
    StreamPublisher,
    default_endpoint,
)
from multiview.teleop.schema import PersonState, StreamMessage
from multiview.teleop.sonic_check import SonicStreamCheck, message_problems
from multiview.teleop.subscriber import StreamSubscriber

GOLDEN = Path(__file__).resolve().parents[1].parent / "shared" / "sonic" / "golden_messages.npz"
needs_golden = pytest.mark.skipif(not GOLDEN.exists(), reason=f"SONIC's golden messages not found at {GOLDEN}")
ENDPOINT = "tcp://127.0.0.1:*"


def _golden():
    return np.load(GOLDEN)


def _inputs(z, k: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return (int(z[f"in{k}_frame_index"][0]), z[f"in{k}_body_quat_wxyz"], z[f"in{k}_smpl_joints"],
            z[f"in{k}_smpl_pose"], z[f"in{k}_wrists"])


@needs_golden
@pytest.mark.parametrize("k", range(5))
def test_v2_bytes_equal_sonics_packer(k):
    z = _golden()
    idx, q, joints, pose, _ = _inputs(z, k)
    assert sonic.pack_sonic_v2(idx, q, joints, pose) == z[f"msg{k}_v2"].tobytes()


@needs_golden
@pytest.mark.parametrize("k", range(5))
def test_v3_bytes_equal_sonics_packer(k):
    z = _golden()
    idx, q, joints, pose, wrists = _inputs(z, k)
    assert sonic.pack_sonic_v3(idx, q, joints, pose, wrists) == z[f"msg{k}_v3"].tobytes()
    # And read back by SONIC's header rules: the inputs, cast to float32, wrists at 23..28.
    version, f = sonic.decode_sonic(z[f"msg{k}_v3"].tobytes())
    assert version == 3 and list(f) == ["smpl_joints", "smpl_pose", "joint_pos", "joint_vel", "body_quat", "frame_index"]
    np.testing.assert_array_equal(f["smpl_joints"][0], joints.astype(np.float32))
    np.testing.assert_array_equal(f["joint_pos"][0, 23:], wrists.astype(np.float32))
    assert not f["joint_pos"][0, :23].any() and not f["joint_vel"].any() and f["frame_index"].dtype == np.int64
    assert message_problems(version, f) == []


def _upright(pid: int = 0, yaw: float = 0.0, x: float = 0.0) -> PersonState:
    """Standing upright in the world, facing -y then turned by ``yaw`` about z."""
    world_from_smpl = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    r = Rotation.from_rotvec([0, 0, yaw]) * Rotation.from_matrix(world_from_smpl)
    pelvis = np.array([x, 0.0, 0.9])
    offsets = np.zeros((24, 3))
    offsets[1] = [0.1, 0.0, -0.1]  # left hip (the person's left is +x while facing -y)
    offsets[15] = [0.0, 0.0, 0.6]  # head
    joints = pelvis + Rotation.from_rotvec([0, 0, yaw]).apply(offsets)
    pose = np.zeros((21, 3))
    pose[17] = [0.0, 0.0, 0.4]
    return PersonState(pid, pelvis, r.as_quat(scalar_first=True), pelvis - [0, 0, 0.9], joints, pose, np.zeros(10),
                       np.array([0.5, 0.5]))


def test_v3_carries_what_v2_carries_as_float32():
    """smpl_joints, body_quat and smpl_pose mean the same in both versions; v3 adds zero joints."""
    people = (_upright(0, 0.7),)
    v2, f2 = sonic.decode_sonic(sonic.SonicEncoder(2).encode(people))
    v3, f3 = sonic.decode_sonic(sonic.SonicEncoder(3).encode(people))
    assert (v2, v3) == (2, 3)
    for name in ("smpl_joints", "smpl_pose", "body_quat"):
        assert f3[name].dtype == np.float32
        np.testing.assert_array_equal(f3[name], f2[name].astype(np.float32))
    assert f3["joint_pos"].shape == (1, 29) and not f3["joint_pos"].any() and not f3["joint_vel"].any()
    np.testing.assert_allclose(f3["smpl_joints"][0, 15], [0, 0, 0.6], atol=1e-6)  # head up
    np.testing.assert_allclose(f3["smpl_joints"][0, 1], [0, 0.1, -0.1], atol=1e-6)  # left hip: left, below
    assert message_problems(3, f3) == []


def test_encoder_version_is_fixed_and_frames_count_up():
    enc = sonic.SonicEncoder(3)
    with pytest.raises(AttributeError):
        enc.version = 2  # type: ignore[misc]
    with pytest.raises(ValueError, match="expected one of"):
        sonic.SonicEncoder(4)
    heads = set()
    for k in range(4):
        assert enc.encode(()) is None  # nobody tracked: nothing, and no frame number used
        data = enc.encode((_upright(0, 0.5 * k),))
        heads.add(data[:4 + sonic.HEADER_SIZE])
        assert int(sonic.decode_sonic(data)[1]["frame_index"][0]) == k
    assert len(heads) == 1  # the same header on every message of a session
    assert sonic.SonicV2Encoder().version == 2


def test_v3_refuses_what_float32_cannot_hold():
    ok = dict(frame_index=0, body_quat_wxyz=np.array([1.0, 0, 0, 0]), smpl_joints=np.zeros((24, 3)),
              smpl_pose=np.zeros((21, 3)))
    big = np.zeros((24, 3))
    big[3, 1] = 1e39  # finite as float64, inf as float32
    with pytest.raises(sonic.SonicFormatError, match="'smpl_joints'.*inf as float32"):
        sonic.pack_sonic_v3(**{**ok, "smpl_joints": big})
    sonic.pack_sonic_v2(**{**ok, "smpl_joints": big})  # float64 on the wire: fine
    with pytest.raises(sonic.SonicFormatError, match="'wrists'"):
        sonic.pack_sonic_v3(**ok, wrists=np.zeros(5))
    with pytest.raises(sonic.SonicFormatError, match="'smpl_pose': expected 63"):
        sonic.pack_sonic_v3(**{**ok, "smpl_pose": np.zeros((22, 3))})


def _raw(version, fields: dict[str, np.ndarray], topic: bytes = b"pose") -> bytes:
    """A message in SONIC's layout from any fields (as SONIC's fallback packer builds it)."""
    tags = {np.dtype(np.float32): "f32", np.dtype(np.float64): "f64", np.dtype(np.int32): "i32",
            np.dtype(np.int64): "i64"}
    head = {"v": version, "endian": "le", "count": 1,
            "fields": [{"name": n, "dtype": tags[a.dtype], "shape": list(a.shape)} for n, a in fields.items()]}
    return (topic + json.dumps(head, separators=(",", ":")).encode().ljust(1280, b"\0")
            + b"".join(np.ascontiguousarray(a).tobytes() for a in fields.values()))


def test_checks_follow_sonics_rules():
    q = np.array([[1.0, 0, 0, 0]], np.float32)
    idx = np.array([0], np.int64)
    v1 = {"joint_pos": np.zeros((1, 29), np.float32), "joint_vel": np.zeros((1, 29), np.float32), "body_quat": q,
          "frame_index": idx}
    assert message_problems(*sonic.decode_sonic(_raw(1, v1))) == []
    kinds = lambda v, f: [k for k, _ in message_problems(*sonic.decode_sonic(_raw(v, f)))]  # noqa: E731
    assert kinds(3, v1) == ["missing_field"]  # v3 also needs the SMPL fields
    assert kinds(9, v1) == ["unknown_version"]
    assert kinds(1, {**v1, "body_quat": q * 1.01}) == ["non_unit_quat"]
    assert kinds(1, {**v1, "joint_vel": np.zeros((2, 29), np.float32)}) == ["frame_count_mismatch"]
    assert kinds(1, {**v1, "joint_pos": np.zeros((1, 28), np.float32)}) == ["bad_shape"]
    assert kinds(1, {**v1, "frame_index": np.array([0.0])}) == ["bad_dtype"]
    joints = np.zeros((1, 24, 3), np.float32)
    joints[0, 0, 2] = 0.9  # world-frame joints sent by mistake: the pelvis row is not zero
    v2 = {"smpl_joints": joints, "smpl_pose": np.zeros((1, 21, 3)), "body_quat": q, "frame_index": idx}
    assert kinds(2, v2) == ["pelvis_not_zero"]
    assert kinds(4, {"token_state": np.zeros(64, np.float32)}) == []
    # Over a session: one version, frame_index increasing, gaps counted as lost.
    check = SonicStreamCheck(expect_version=1)
    for i in (0, 1, 4, 4):
        check.add(1, {**v1, "frame_index": np.array([i], np.int64)})
    check.add(3, {**v1, "frame_index": np.array([5], np.int64)})
    assert check.lost == 2
    assert dict(check.problems) == {"frame_index_not_increasing": 1, "wrong_version": 1, "version_change": 1,
                                    "missing_field": 1}
    assert "v1 -> v3" in check.first_detail["version_change"]


def test_decoders_raise_only_their_format_errors_on_any_bytes():
    rng = np.random.default_rng(0)
    good = sonic.SonicEncoder(3).encode((_upright(),))
    mv = schema.encode(StreamMessage(3, 1.0, 2.0, 2.0, ("a", "b"), (_upright(),)))
    for _ in range(3000):
        b = bytearray(good)
        if rng.integers(2):
            for _ in range(rng.integers(1, 6)):
                b[rng.integers(4, 400)] = rng.integers(256)
        else:
            b = b[:rng.integers(len(b))]
        try:
            sonic.decode_sonic(bytes(b))
        except sonic.SonicFormatError:
            pass
        frames = [bytearray(f) for f in mv]
        k = int(rng.integers(1, 3))
        for _ in range(rng.integers(1, 4)):
            frames[k][rng.integers(len(frames[k]))] = rng.integers(256)
        try:
            schema.decode([bytes(f) for f in frames])
        except schema.StreamFormatError:
            pass


def test_sonic_defaults_meet_sonics():
    assert default_endpoint("sonic-v3") == default_endpoint("sonic-v2") == SONIC_DEFAULT_ENDPOINT
    assert SONIC_DEFAULT_ENDPOINT == "tcp://127.0.0.1:5556" and sonic.TOPIC == b"pose"
    import argparse

    from multiview.cli import teleop as teleop_cli

    parser = argparse.ArgumentParser()
    teleop_cli.register(parser.add_subparsers())  # the teleop options alone (no torch import)
    args = parser.parse_args(["teleop", "--source", "synthetic:1", "--protocol", "sonic-v3"])
    assert args.publish is None  # resolved by default_endpoint(args.protocol) in build_teleop
    with StreamPublisher(PoseBuffer(), ENDPOINT, protocol="sonic-v3") as pub:
        with pytest.raises(AttributeError):
            pub.protocol = "sonic-v2"  # type: ignore[misc]
    with pytest.raises(ValueError, match="unknown protocol"):
        StreamPublisher(PoseBuffer(), ENDPOINT, protocol="sonic-v4")


def _listen_in_thread(endpoint: str, **kw) -> tuple[threading.Thread, dict]:
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(listen(endpoint, **kw)), daemon=True)
    th.start()
    time.sleep(0.3)  # let the subscription reach the publisher
    return th, out


def test_publisher_sends_v3_only_while_someone_is_tracked_and_listen_checks_it():
    buf = PoseBuffer(stale_after_s=0.1, hold_s=0.3)
    with StreamPublisher(buf, ENDPOINT, rate_hz=50, lag_s=0.0, protocol="sonic-v3") as pub:
        th, summary = _listen_in_thread(pub.endpoint, timeout_s=1.0, protocol="sonic")
        pub.start()
        time.sleep(0.3)  # nobody yet: the publisher ticks, nothing is sent
        assert pub.stats.summary()["counters"]["no_person_messages"] > 5
        buf.push(FusedSample(time.monotonic(), 0.0, time.time(), (_upright(),)))
        th.join(5.0)  # the pose is held (stale after 0.1 s), dropped after 0.3 s; then silence ends listen
    assert summary["versions"] == {"3": summary["received"]} and summary["problems"] == {}
    assert 0.25 * 50 <= summary["received"] <= 0.45 * 50  # the hold only, at 50 Hz
    assert summary["lost"] == 0 and summary["stale_messages"] is None


def test_listen_counts_bad_messages_and_goes_on(capsys):
    ctx = zmq.Context.instance()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    try:
        lines, problems = [], []
        th, summary = _listen_in_thread(f"tcp://127.0.0.1:{port}", count=4, timeout_s=2.0, protocol="sonic-v3",
                                        on_message=lambda got: lines.append(_line(got)),
                                        on_problem=lambda kind, detail: problems.append(kind))
        enc2, enc3 = sonic.SonicEncoder(2), sonic.SonicEncoder(3)
        for data in (enc3.encode((_upright(),)), b"pose garbage", enc3.encode((_upright(),)),
                     sonic.pack_sonic_v2(5, [1.0, 0, 0, 0], np.zeros((24, 3)), np.zeros((21, 3))),
                     b"pose" + b"{" * 1280, enc2.encode((_upright(),))):
            pub.send(data)
            time.sleep(0.02)
        th.join(5.0)
    finally:
        pub.close()
    # received: the good ones; the two bad ones counted apart, by reason.
    assert summary["received"] == 4 and summary["bad_messages"] == 2 and summary["bad_reasons"] == {"undecodable": 2}
    assert summary["versions"] == {"2": 2, "3": 2}
    assert summary["problems"]["version_change"] == 1 and summary["problems"]["wrong_version"] == 2
    assert summary["lost"] == 3  # frame_index 1 then 5
    assert lines[0].startswith("v3 frame 0 body_quat_wxyz") and "pelvis 0.000 mm" in lines[0]
    # Each kind reported once, however often it happens.
    assert problems.count("bad_message") == 1 and problems.count("wrong_version") == 1 and len(lines) == 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_runtime_streams_v3_at_50hz_with_unit_quaternions_and_the_pelvis_at_zero():
    """The live runtime on replayed cameras (tests/test_teleop_runtime.py's test fuser), sonic-v3, read as SONIC
    reads it: every message a v3 frame, consecutive frame_index, 50 Hz, nothing after the person is gone."""
    from test_teleop_runtime import CAMS, replay_setup, test_fuse

    from multiview.teleop.estimator import ReplayEstimator
    from multiview.teleop.runtime import RuntimeConfig, TeleopRuntime

    config = RuntimeConfig(filter=None, hold_s=0.3)
    sources, lookups = replay_setup(1.5)
    pub = StreamPublisher(PoseBuffer(config.stale_after_s, config.hold_s), ENDPOINT, rate_hz=50.0, lag_s=0.05,
                          protocol="sonic-v3", camera_names=CAMS)
    rt = TeleopRuntime(sources, ReplayEstimator(lookups, delay_s=0.005), test_fuse, pub, config)
    got = []
    with StreamSubscriber(pub.endpoint, protocol="sonic") as sub:
        time.sleep(0.25)
        rt.start()
        t_end, wall_end = time.monotonic() + 3.0, time.time() + 3.0
        while time.monotonic() < t_end:
            r = sub.recv(0.1)
            if r is not None:
                got.append(r)
        published = rt.stats.summary()["counters"]["published"]
        rt.stop()
    assert got and {r.sonic_version for r in got} == {3}
    check = SonicStreamCheck(expect_version=3)
    for r in got:
        check.add(r.sonic_version, r.sonic)
    assert dict(check.problems) == {} and check.lost == 0
    idx = [int(r.sonic["frame_index"][0]) for r in got]
    assert idx == list(range(len(idx)))
    span = got[-1].recv_time - got[0].recv_time
    assert len(got) - 1 >= 0.95 * 50 * span and span > 1.2
    q = np.stack([r.sonic["body_quat"][0] for r in got]).astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    assert all(not r.sonic["smpl_joints"][0, 0].any() for r in got)
    # The replay ended at 1.5 s: the stream stopped after the hold, while the publisher ticked on.
    assert got[-1].recv_time < wall_end - 0.5 and published > len(got) + 20


@pytest.mark.slow
def test_mvfuse_teleop_sonic_v3_to_mvfuse_listen(capsys):
    """`mvfuse teleop --protocol sonic-v3` (the real per-frame pipeline on a synthetic capture) read by
    `mvfuse listen --protocol sonic --json`: v3 by SONIC's header rules at 50 Hz, no problem found."""
    from test_teleop_pipeline import fusion_weights

    endpoint = f"tcp://127.0.0.1:{_free_port()}"
    th, summary = _listen_in_thread(endpoint, timeout_s=60.0, count=100, protocol="sonic")
    code = cli_main(["teleop", "--source", "synthetic:3", "--model", fusion_weights(), "--protocol", "sonic-v3",
                     "--publish", endpoint, "--duration", "4"])
    th.join(10.0)
    assert code == 0
    assert summary["received"] == 100 and summary["versions"] == {"3": 100}, summary
    assert summary["problems"] == {} and summary["lost"] == 0 and summary["rate_hz"] > 45


def test_listen_needs_an_endpoint_only_for_mvfuse(capsys):
    assert cli_main(["listen", "--timeout", "0.2"]) == 1
    assert "give the ENDPOINT" in capsys.readouterr().err
