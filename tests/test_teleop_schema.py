"""Stream message encoding (mvfuse protocol) and SONIC protocol-v2 bytes."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from multiview.teleop import schema, sonic
from multiview.teleop.schema import PersonState, StreamFormatError, StreamMessage


def _person(pid: int = 0, rng: np.random.Generator | None = None, S: int = 10) -> PersonState:
    rng = rng or np.random.default_rng(pid)
    q = Rotation.random(random_state=int(rng.integers(1 << 30))).as_quat(scalar_first=True)
    joints = rng.normal(size=(24, 3))
    return PersonState(pid, joints[0].copy(), q, rng.normal(size=3), joints, rng.normal(0, 0.3, (21, 3)),
                       rng.normal(size=S), np.array([0.7, 0.3]), single_view=bool(pid % 2), stale=False)


def test_mvfuse_roundtrip_is_bit_exact():
    rng = np.random.default_rng(1)
    msg = StreamMessage(seq=41, timestamp=12.345678901234, publish_time=1.7e9 + 0.123456789, source_time=1.7e9,
                        camera_names=("left", "right"), people=(_person(0, rng), _person(3, rng)))
    frames = schema.encode(msg)
    assert frames[0] == b"mvfuse" and len(frames) == 3
    back = schema.decode(frames)
    assert (back.seq, back.timestamp, back.publish_time, back.source_time) == (41, msg.timestamp, msg.publish_time, 1.7e9)
    assert back.camera_names == ("left", "right")
    for a, b in zip(msg.people, back.people):
        assert (a.person_id, a.single_view, a.stale) == (b.person_id, b.single_view, b.stale)
        for k, v in a.arrays().items():
            np.testing.assert_array_equal(v, b.arrays()[k])
    # The header describes the payload: 7 fields, sizes add up.
    h = json.loads(frames[1])
    assert [f["name"] for f in h["fields"]][:2] == ["root_position", "root_quat_wxyz"]
    assert sum(8 * np.prod(f["shape"]) for f in h["fields"]) == len(frames[2])


def test_empty_message_means_no_person():
    msg = StreamMessage(seq=0, timestamp=0.0, publish_time=1.0, source_time=1.0, camera_names=("a", "b"))
    back = schema.decode(schema.encode(msg))
    assert back.people == () and not back.stale and not back.has_nan()


def test_nan_is_never_encoded_and_bad_input_is_named():
    p = _person()
    bad = PersonState(**{**p.__dict__, "joints": np.full((24, 3), np.nan)})
    msg = StreamMessage(0, 0.0, 1.0, 1.0, ("a", "b"), (bad,))
    with pytest.raises(StreamFormatError, match="'joints'.*NaN"):
        schema.encode(msg)
    frames = schema.encode(StreamMessage(0, 0.0, 1.0, 1.0, ("a", "b"), (p,)))
    with pytest.raises(StreamFormatError, match="trailing"):
        schema.decode([frames[0], frames[1], frames[2] + b"\0" * 8])
    with pytest.raises(StreamFormatError, match="version"):
        schema.decode([frames[0], frames[1].replace(b'"version":1', b'"version":9'), frames[2]])
    with pytest.raises(StreamFormatError, match="'view_weights'"):
        schema.encode(StreamMessage(0, 0.0, 1.0, 1.0, ("a", "b", "c"), (p,)))


# --- SONIC protocol v2 ----------------------------------------------------------------------

WORLD_FROM_SMPL = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def _upright_person() -> PersonState:
    """SMPL rest orientation placed in the world: stands along +z, faces -y, left is +x."""
    q = Rotation.from_matrix(WORLD_FROM_SMPL).as_quat(scalar_first=True)
    pelvis = np.array([1.0, 2.0, 0.9])
    joints = np.tile(pelvis, (24, 1))
    joints[1] += [0.1, 0.0, -0.1]  # left hip: to the person's left (+x world), below
    joints[15] += [0.0, 0.0, 0.6]  # head: up
    joints[10] += [0.0, -0.2, -0.9]  # left foot: forward (-y world) and down
    pose = np.arange(63, dtype=float).reshape(21, 3) / 100
    return PersonState(0, pelvis, q, np.zeros(3), joints, pose, np.zeros(10), np.ones(2))


HEADER = (b'{"v":2,"endian":"le","count":1,"fields":['
          b'{"name":"frame_index","dtype":"i64","shape":[1]},'
          b'{"name":"body_quat","dtype":"f64","shape":[1,4]},'
          b'{"name":"smpl_joints","dtype":"f64","shape":[1,24,3]},'
          b'{"name":"smpl_pose","dtype":"f64","shape":[1,21,3]}]}')


def _expected(frame: int, quat: list[float], local: np.ndarray, pose: np.ndarray) -> bytes:
    return (b"pose" + HEADER + b"\x00" * (1280 - len(HEADER)) + struct.pack("<q", frame)
            + struct.pack("<4d", *quat) + struct.pack("<72d", *local.ravel()) + struct.pack("<63d", *pose.ravel()))


@pytest.mark.parametrize("root_quat, body_quat, to_local", [
    # Root = SMPL's base rotation: the body frame is the world frame (faces +x, left +y, up +z).
    ([0.5, 0.5, 0.5, 0.5], [1.0, 0.0, 0.0, 0.0], lambda d: d),
    # Identity root: body frame = R_base^T, so a world offset (a, b, c) reads (c, a, b).
    ([1.0, 0.0, 0.0, 0.0], [0.5, -0.5, -0.5, -0.5], lambda d: d[:, [2, 0, 1]]),
])
def test_sonic_v2_bytes_equal_a_hand_built_message(root_quat, body_quat, to_local):
    pelvis = np.array([1.0, 2.0, 0.75])
    offsets = np.zeros((24, 3))
    offsets[1:] = np.arange(69).reshape(23, 3) / 64.0  # exactly representable
    pose = np.arange(63, dtype=float).reshape(21, 3) / 128.0
    p = PersonState(0, pelvis, np.array(root_quat), np.zeros(3), pelvis + offsets, pose, np.zeros(10), np.ones(2))
    enc = sonic.SonicV2Encoder()
    enc.frame_index = 7
    got = enc.encode((p,))
    assert got == _expected(7, body_quat, to_local(offsets), pose)
    assert len(got) == 4 + 1280 + 8 + 8 * (4 + 72 + 63)
    assert enc.encode(()) is None and enc.frame_index == 8


def test_sonic_body_frame_is_forward_left_up():
    """A body standing upright in the world, facing -y: +x body is -y world, +y body (left) is +x world."""
    version, fields = sonic.decode_sonic(sonic.SonicV2Encoder().encode((_upright_person(),)))
    assert version == 2
    h = np.sqrt(0.5)
    np.testing.assert_allclose(fields["body_quat"][0], [h, 0, 0, -h], atol=1e-15)  # -90 deg about z
    local = fields["smpl_joints"][0]
    np.testing.assert_allclose(local[1], [0.0, 0.1, -0.1], atol=1e-12)  # left hip: left, below
    np.testing.assert_allclose(local[15], [0.0, 0.0, 0.6], atol=1e-12)  # head: up
    np.testing.assert_allclose(local[10], [0.2, 0.0, -0.9], atol=1e-12)  # left foot: forward, down
    np.testing.assert_array_equal(local[0], 0.0)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def test_sonic_fields_follow_sonics_own_quaternion_formulas():
    """SONIC: body_quat = q_root * conj(0.5,0.5,0.5,0.5); joints_local = inv(body_quat) (j - pelvis)."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        p = _person(0, rng)
        q_ref = _qmul(p.root_quat_wxyz, np.array([0.5, -0.5, -0.5, -0.5]))
        q_ref = q_ref if q_ref[0] >= 0 else -q_ref
        inv = q_ref * [1, -1, -1, -1]
        local_ref = np.array([_qmul(_qmul(inv, np.r_[0.0, v]), q_ref)[1:] for v in p.joints - p.joints[0]])
        q, local, pose = sonic.sonic_fields(p)
        np.testing.assert_allclose(q, q_ref, atol=1e-12)
        np.testing.assert_allclose(local, local_ref, atol=1e-12)
        np.testing.assert_array_equal(pose, p.body_pose)


def test_sonic_quaternion_stays_on_one_hemisphere_and_rejects_nan():
    enc = sonic.SonicV2Encoder()
    p = _upright_person()
    qs = []
    for angle in np.linspace(0, 2 * np.pi, 9):  # a full turn: w changes sign halfway
        r = Rotation.from_rotvec([0, 0, angle]) * Rotation.from_matrix(WORLD_FROM_SMPL)
        p2 = PersonState(**{**p.__dict__, "root_quat_wxyz": r.as_quat(scalar_first=True)})
        qs.append(sonic.decode_sonic(enc.encode((p2,)))[1]["body_quat"][0])
    assert all(float(a @ b) > 0 for a, b in zip(qs, qs[1:]))
    with pytest.raises(sonic.SonicFormatError, match="NaN"):
        sonic.pack_sonic_v2(0, np.full(4, np.nan), np.zeros((24, 3)), np.zeros((21, 3)))
