"""A stream that never dies: every malformed message is refused by reason, counted, and listening goes on.

A garbage-sending test publisher (a raw ZMQ PUB socket) interleaves each failure mode of
issue 16 -- a topic that only starts with ``mvfuse``, a JSON list as header, a missing ``id``,
an unknown version, a deeply nested header, a field relabelled ``i64``, NaN header times, a
non-unit quaternion, and more -- with good messages from two publisher identities.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zmq
from scipy.spatial.transform import Rotation

from multiview.cli import main as cli_main
from multiview.cli.listen import listen
from multiview.teleop import schema
from multiview.teleop.publisher import FusedSample, PoseBuffer, StreamPublisher
from multiview.teleop.schema import PersonState, PublisherId, StreamFormatError, StreamMessage
from multiview.teleop.subscriber import StreamSubscriber

PUB_A = PublisherId("a" * 16, "host-a", 101, 1.7e9)
PUB_B = PublisherId("b" * 16, "host-b", 202, 1.7e9 + 60)


def _person() -> PersonState:
    q = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_quat(scalar_first=True)
    joints = np.linspace(0, 1, 72).reshape(24, 3)
    return PersonState(0, joints[0].copy(), q, np.zeros(3), joints, np.zeros((21, 3)), np.zeros(10), np.ones(2))


def good(seq: int = 0, publisher: PublisherId | None = PUB_A) -> list[bytes]:
    t = time.time()
    return schema.encode(StreamMessage(seq, 1.0 + seq / 50, t, t - 0.01, ("a", "b"), (_person(),), publisher=publisher))


def _edit_header(edit) -> list[bytes]:  # noqa: ANN001 - a dict -> None mutator
    topic, head, payload = good()
    h = json.loads(head)
    edit(h)
    return [topic, json.dumps(h).encode(), payload]


def _edit_field(name: str, **changes) -> list[bytes]:
    def edit(h: dict) -> None:
        for f in h["fields"]:
            if f["name"] == name:
                f.update(changes)
    return _edit_header(edit)


def _with_array(name: str, value: np.ndarray) -> list[bytes]:
    p = _person()
    msg = StreamMessage(0, 1.0, 2.0, 2.0, ("a", "b"), (p,), publisher=PUB_A)
    topic, head, _ = schema.encode(msg)
    arrays = {**p.arrays(), name: value}
    return [topic, head, b"".join(np.asarray(arrays[n], "<f8")[None].tobytes() for n, _ in schema._PERSON_FIELDS)]


# (reason, frames): every failure mode the issue measured, and the neighbouring ones.
GARBAGE: dict[str, tuple[str, list[bytes]]] = {
    "topic only starts with mvfuse": ("topic", [b"mvfuse-debug", *good()[1:]]),
    "single frame": ("frames", [b"mvfuse"]),
    "JSON list as header": ("header", [b"mvfuse", b"[1, 2, 3]", b""]),
    "not UTF-8": ("header", [b"mvfuse", b"\xff\xfe{", b""]),
    "deeply nested header": ("header", [b"mvfuse", b"[" * 20000 + b"]" * 20000, b""]),
    "huge header": ("header", [b"mvfuse", b" " * (schema.MAX_HEADER_BYTES + 1), b""]),
    "missing id": ("people", _edit_header(lambda h: h["people"][0].pop("id"))),
    "id is a string": ("people", _edit_header(lambda h: h["people"][0].update(id="0"))),
    "flag not a bool": ("people", _edit_header(lambda h: h["people"][0].update(stale="no"))),
    "unknown version": ("version", _edit_header(lambda h: h.update(version=9))),
    "version is a bool": ("version", _edit_header(lambda h: h.update(version=True))),
    "wrong format": ("format", _edit_header(lambda h: h.update(format="other"))),
    "missing seq": ("header_key", _edit_header(lambda h: h.pop("seq"))),
    "seq is a string": ("header_key", _edit_header(lambda h: h.update(seq="7"))),
    "camera names not strings": ("header_key", _edit_header(lambda h: h.update(camera_names=[1, 2]))),
    "NaN header time": ("time", [b"mvfuse", good()[1].replace(b'"timestamp":1.0', b'"timestamp":NaN'), good()[2]]),
    "inf source time": ("time", _edit_header(lambda h: h.update(source_time=float("inf")))),
    "field relabelled i64": ("dtype", _edit_field("root_position", dtype="i64")),
    "unknown dtype": ("field", _edit_field("joints", dtype="f16")),
    "joints of the wrong shape": ("shape", _edit_field("joints", shape=[1, 72])),
    "view weights not one per camera": ("shape", _edit_field("view_weights", shape=[1, 3])),
    "duplicate field": ("field", _edit_header(lambda h: h["fields"].append(dict(h["fields"][0])))),
    "payload too short": ("payload", good()[:2] + [good()[2][:-8]]),
    "trailing bytes": ("payload", good()[:2] + [good()[2] + b"\0" * 8]),
    "NaN joint": ("non_finite", _with_array("joints", np.full((24, 3), np.nan))),
    "non-unit quaternion": ("quaternion", _with_array("root_quat_wxyz", np.array([1.0, 0.1, 0.0, 0.0]))),
    "malformed publisher": ("publisher", _edit_header(lambda h: h.update(publisher={"id": 5}))),
}


@pytest.mark.parametrize("case", sorted(GARBAGE))
def test_decode_refuses_each_malformed_message_by_reason(case):
    reason, frames = GARBAGE[case]
    assert reason in schema.REASONS
    with pytest.raises(StreamFormatError) as err:
        schema.decode(frames)
    assert err.value.reason == reason, str(err.value)


def test_good_message_keeps_publisher_and_extra_fields_are_skipped():
    back = schema.decode(good(3))
    assert back.publisher == PUB_A and back.seq == 3 and not back.people[0].blending
    # A newer publisher may add a field: skipped by name, its bytes accounted for.
    topic, head, payload = good()
    h = json.loads(head)
    h["fields"].append({"name": "future_field", "dtype": "f32", "shape": [1, 2]})
    back = schema.decode([topic, json.dumps(h).encode(), payload + np.zeros(2, "<f4").tobytes()])
    np.testing.assert_array_equal(back.people[0].joints, _person().joints)


def _garbage_publisher(endpoint_box: list[str], ready: threading.Event, plan: list[list[bytes]]) -> threading.Thread:
    def run() -> None:
        sock = zmq.Context.instance().socket(zmq.PUB)
        sock.setsockopt(zmq.LINGER, 0)
        sock.bind("tcp://127.0.0.1:*")
        endpoint_box.append(sock.getsockopt_string(zmq.LAST_ENDPOINT))
        ready.set()
        time.sleep(0.5)  # let the listener's subscription arrive
        for frames in plan:
            sock.send_multipart(frames)
            time.sleep(0.002)
        time.sleep(0.5)
        sock.close()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_listen_survives_a_garbage_sending_publisher_and_sees_the_publisher_change():
    """Good messages from publisher A, every kind of garbage twice, then publisher B (restarted: seq from 0)."""
    plan = [good(k, PUB_A) for k in range(5)]
    for rep in range(2):
        for i, (_, frames) in enumerate(GARBAGE.values()):
            plan += [frames, good(5 + rep * len(GARBAGE) + i, PUB_A)]
    n_a = 5 + 2 * len(GARBAGE)
    plan += [good(k, PUB_B) for k in range(5)]
    box: list[str] = []
    ready = threading.Event()
    th = _garbage_publisher(box, ready, plan)
    ready.wait(2.0)
    problems: list[tuple[str, str]] = []
    s = listen(box[0], count=n_a + 5, timeout_s=3.0, on_problem=lambda k, d: problems.append((k, d)))
    th.join()
    assert s["received"] == n_a + 5 and s["end"] == "count"
    want: dict[str, int] = {}
    for reason, _ in GARBAGE.values():
        want[reason] = want.get(reason, 0) + 2
    assert s["bad_reasons"] == dict(sorted(want.items())) and s["bad_messages"] == 2 * len(GARBAGE)
    assert s["nan_messages"] == want["non_finite"] + want["time"]
    assert s["problems"]["bad_message"] == 2 * len(GARBAGE)
    # Reported once per reason, however often it happens.
    bad_told = [d.split(":")[0] for k, d in problems if k == "bad_message"]
    assert sorted(bad_told) == sorted(want)
    # The publisher change is reported, and B's restart from seq 0 is no sequence error.
    assert s["problems"]["publisher_changed"] == 1 and "seq_not_increasing" not in s["problems"]
    assert s["publishers"] == [PUB_A.describe(), PUB_B.describe()] and s["lost"] == 0


def test_subscriber_skips_garbage_within_its_timeout():
    box: list[str] = []
    ready = threading.Event()
    th = _garbage_publisher(box, ready, [f for _, f in GARBAGE.values()] + [good(7)])
    ready.wait(2.0)
    with StreamSubscriber(box[0], log_bad=False) as sub:
        got = sub.recv(3.0)
        assert got is not None and got.message.seq == 7
        assert sum(sub.rejected.counts.values()) == len(GARBAGE)
        assert sub.recv(0.2) is None  # nothing good after it: the timeout, not an exception
    th.join()


def test_timeout_tells_nothing_received_from_stream_stopped(capsys):
    assert listen("tcp://127.0.0.1:1", timeout_s=0.3)["end"] == "no_message"
    box: list[str] = []
    ready = threading.Event()
    th = _garbage_publisher(box, ready, [good(k) for k in range(4)])
    ready.wait(2.0)
    code = cli_main(["listen", box[0], "--count", "10", "--timeout", "0.8"])
    th.join()
    err = capsys.readouterr().err
    assert code == 2 and "the stream stopped: no message for 0.8 s after 4" in err and "stopped_early" in err
    assert cli_main(["listen", "tcp://127.0.0.1:1", "--timeout", "0.3"]) == 1
    assert "nothing received within 0.3 s" in capsys.readouterr().err


def test_stale_messages_after_the_source_ends_are_summarised_apart():
    """One fused frame, then nothing: fresh messages first, then held (stale) ones whose age grows."""
    buf = PoseBuffer(stale_after_s=0.1, hold_s=0.4)
    buf.push(FusedSample(time.monotonic(), 1.0, time.time(), (_person(),)))
    with StreamPublisher(buf, "tcp://127.0.0.1:*", rate_hz=100, lag_s=0.0, camera_names=("a", "b")) as pub:
        pub.start()
        s = listen(pub.endpoint, count=60, timeout_s=2.0)
    assert s["latency_ms"]["count"] + s["stale_messages"] + s["no_person_messages"] == 60
    assert s["stale_messages"] > 0 and s["stale_age_ms"]["count"] == s["stale_messages"]
    assert s["latency_ms"]["max"] < s["stale_age_ms"]["p50"]  # stale ages kept out of the live latency
    assert s["after_last_fresh"] == {"stale": s["stale_messages"], "no_person": s["no_person_messages"]}
    assert s["publishers"] == [pub.identity.describe()]
