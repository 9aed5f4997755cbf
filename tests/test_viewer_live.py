"""Live mode: the viewer follows the teleop stream and draws what the robot receives."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
import zmq

from fusion_model import load_body_model
from fusion_model.rotations import axis_angle_to_quat_wxyz
from fusion_model.skeleton import BONES
from multiview.teleop.schema import PersonState, StreamMessage, encode
from multiview.viewer.live import LiveViewer


def _truth_vertices(shift: float) -> np.ndarray:
    body = load_body_model("standin")
    out = body(torch.tensor([[0.3, -0.2, 0.1]]), torch.zeros(1, 21, 3), torch.zeros(1, 10),
               torch.tensor([[shift, 0.0, 1.0]]), rotation="axis_angle")
    return out.vertices[0].numpy()


def _message(seq: int, shift: float, stale: bool = False) -> StreamMessage:
    body = load_body_model("standin")
    go = torch.tensor([[0.3, -0.2, 0.1]])
    bp = torch.zeros(1, 21, 3)
    betas = torch.zeros(1, 10)
    transl = torch.tensor([[shift, 0.0, 1.0]])
    out = body(go, bp, betas, transl, rotation="axis_angle")
    j = out.joints[0].numpy()
    person = PersonState(7, j[0], axis_angle_to_quat_wxyz(go)[0].numpy(), transl[0].numpy(), j,
                         bp[0].numpy(), betas[0].numpy(), np.array([0.7, 0.3]), stale=stale)
    now = time.time()
    return StreamMessage(seq, seq / 50.0, now, now, ("left", "right"), (person,))


@pytest.fixture
def live():
    ctx = zmq.Context.instance()
    pub = ctx.socket(zmq.PUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    viewer = LiveViewer(f"tcp://127.0.0.1:{port}", body_model=load_body_model("standin"), port=0)
    yield pub, viewer
    viewer.stop()
    pub.close(linger=0)


def _publish_until(pub, viewer, msg, timeout_s=10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.send_multipart(encode(msg))  # PUB drops messages until the SUB has joined: resend
        time.sleep(0.05)
        if viewer.last is not None and viewer.last.seq == msg.seq:
            return
    raise AssertionError("the live viewer did not receive the message")


def test_live_viewer_draws_the_streamed_body_and_follows_it(live) -> None:
    pub, viewer = live
    first = _message(1, 0.0)
    _publish_until(pub, viewer, first)
    time.sleep(0.1)
    sk = np.array(viewer.handles["/live/p0/skeleton"].points)
    parents = [p for p, _ in BONES]
    np.testing.assert_allclose(sk[:, 0], first.people[0].joints[parents], atol=1e-5)
    mesh = np.array(viewer.handles["/live/p0/mesh"].vertices)
    # The mesh rebuilt from the streamed wxyz quaternion, pose and betas is the body that was posed.
    np.testing.assert_allclose(mesh, _truth_vertices(0.0), atol=1e-4)
    assert "0.70" in viewer.panel.content and "0.30" in viewer.panel.content

    moved = _message(2, 1.5, stale=True)
    _publish_until(pub, viewer, moved)
    time.sleep(0.1)
    sk2 = np.array(viewer.handles["/live/p0/skeleton"].points)
    np.testing.assert_allclose(sk2[:, 0] - sk[:, 0], np.broadcast_to([1.5, 0, 0], (23, 3)), atol=1e-4)
    assert "stale" in viewer.panel.content
    assert viewer.handles["/live/p0/mesh"].opacity < 0.5


def test_live_viewer_hides_people_who_leave_the_stream(live) -> None:
    pub, viewer = live
    _publish_until(pub, viewer, _message(1, 0.0))
    empty = StreamMessage(2, 0.04, time.time(), time.time(), ("left", "right"), ())
    _publish_until(pub, viewer, empty)
    time.sleep(0.1)
    assert viewer.handles["/live/p0/skeleton"].visible is False
    assert "no person" in viewer.panel.content
