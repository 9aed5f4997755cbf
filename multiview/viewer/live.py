"""Live mode: the viewer attached to the teleop stream, showing what the robot receives.

A background thread subscribes to ``mvfuse teleop``'s ZMQ stream (protocol ``mvfuse``),
decodes each message and moves one body per streamed person. The panel shows the
per-view weights, the stale / single-view flags, the message rate and the latency.
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np
import torch

from calib import Rig
from fusion_model.rotations import quat_wxyz_to_axis_angle
from multiview.teleop.schema import PersonState, StreamMessage
from multiview.teleop.subscriber import StreamSubscriber
from multiview.viewer.app import quiet_viser_server, stop_quietly
from multiview.viewer.content import person_color, weights_table
from multiview.viewer.scene import add_camera_nodes, bone_segments

MAX_PEOPLE = 8


class LiveViewer:
    """A viser server following the stream at ``endpoint`` (e.g. ``tcp://127.0.0.1:5556``).

    ``body_model`` (a ``fusion_model`` body model) draws meshes; without it, skeletons only.
    """

    def __init__(self, endpoint: str, *, rig: Rig | None = None, body_model: torch.nn.Module | None = None,
                 host: str = "127.0.0.1", port: int = 8080) -> None:
        self.server = quiet_viser_server(host, port)
        self.server.scene.set_up_direction("+z")
        self.body_model = body_model
        self.handles: dict[str, object] = {"/grid": self.server.scene.add_grid("/grid", 8.0, 8.0)}
        if rig is not None:
            self.handles.update(add_camera_nodes(self.server, rig))
        self.panel = self.server.gui.add_markdown("waiting for the stream ...")
        self.last: StreamMessage | None = None
        self.received = 0
        self._arrivals: deque[float] = deque(maxlen=100)
        self._latency_ms: deque[float] = deque(maxlen=100)
        self._sub = StreamSubscriber(endpoint)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def _loop(self) -> None:
        while not self._stop.is_set():
            got = self._sub.recv(timeout_s=0.1)  # malformed messages are skipped and counted (sub.rejected)
            if got is None or got.message is None:
                continue
            with self._lock:
                self._arrivals.append(got.recv_time)
                if got.latency_ms is not None:
                    self._latency_ms.append(got.latency_ms)
                self.received += 1
                self.show(got.message)

    def show(self, msg: StreamMessage) -> None:
        """Move the bodies to ``msg`` and refresh the panel."""
        self.last = msg
        shown = set()
        verts = self._vertices(msg.people)
        for slot, person in enumerate(msg.people[:MAX_PEOPLE]):
            shown.add(slot)
            base = f"/live/p{slot}"
            color = person_color(int(person.person_id))
            seg = bone_segments(np.asarray(person.joints))
            if (h := self.handles.get(base + "/skeleton")) is None:
                self.handles[base + "/skeleton"] = self.server.scene.add_line_segments(
                    base + "/skeleton", seg, colors=color, thickness=0.015)
            else:
                h.points, h.visible = seg, True
            if verts is not None:
                v = verts[slot].astype(np.float32)
                if (h := self.handles.get(base + "/mesh")) is None:
                    self.handles[base + "/mesh"] = self.server.scene.add_mesh_simple(
                        base + "/mesh", v, self.body_model.faces.astype(np.uint32), color=color, opacity=0.85)
                else:
                    h.vertices, h.visible = v, True
                # Stale (held) poses are drawn faint so an operator sees the robot is coasting.
                self.handles[base + "/mesh"].opacity = 0.3 if person.stale else (0.5 if person.single_view else 0.85)
        for slot in range(MAX_PEOPLE):
            if slot not in shown:
                for part in ("/skeleton", "/mesh"):
                    if (h := self.handles.get(f"/live/p{slot}{part}")) is not None:
                        h.visible = False
        self.panel.content = self.panel_markdown(msg)

    def _vertices(self, people: tuple[PersonState, ...]) -> np.ndarray | None:
        if self.body_model is None or not people:
            return None
        q = torch.tensor(np.stack([p.root_quat_wxyz for p in people]), dtype=torch.float32)
        with torch.no_grad():
            out = self.body_model(
                quat_wxyz_to_axis_angle(q), torch.tensor(np.stack([p.body_pose for p in people]), dtype=torch.float32),
                torch.tensor(np.stack([p.betas for p in people]), dtype=torch.float32),
                torch.tensor(np.stack([p.transl for p in people]), dtype=torch.float32), rotation="axis_angle",
            )
        return out.vertices.numpy()

    def panel_markdown(self, msg: StreamMessage) -> str:
        rate = 0.0
        if len(self._arrivals) > 1:
            rate = (len(self._arrivals) - 1) / max(self._arrivals[-1] - self._arrivals[0], 1e-9)
        lat = f"{np.median(self._latency_ms):.1f} ms" if self._latency_ms else "—"
        lines = [f"**seq {msg.seq}**, t = {msg.timestamp:.3f} s, {rate:.1f} Hz, latency p50 {lat}", ""]
        if not msg.people:
            lines.append("no person in the stream")
        else:
            rows = []
            for p in msg.people:
                flags = ", ".join(f for f, on in (("stale", p.stale), ("single view", p.single_view)) if on) or "—"
                rows.append((str(p.person_id), p.view_weights, flags))
            lines += weights_table(msg.camera_names, rows, "flags")
        return "\n".join(lines)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sub.close()
        stop_quietly(self.server)
