"""The teleop recorder: the fused, filtered frames of a live session as a result file.

``mvfuse teleop --record session.npz`` keeps every fused frame set (what the publisher
interpolates between, capture timestamps) and writes a :class:`~multiview.result.Result`
at exit, readable by ``mvfuse export`` and ``mvfuse view``. Memory grows with the session
(about 1 KB per person and frame: an hour at 30 fps is about 100 MB); without
``--record`` nothing is kept.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from multiview.result import Result
from multiview.teleop.publisher import FusedSample


class SessionRecorder:
    """Collects :class:`FusedSample` s (thread-safe) and turns them into a :class:`Result`."""

    def __init__(self, camera_names: tuple[str, ...], body_model: str = "unknown", body_fingerprint: str = "") -> None:
        self.camera_names = tuple(camera_names)
        self.body_model = body_model
        self.body_fingerprint = body_fingerprint
        self._samples: list[FusedSample] = []
        self._lock = threading.Lock()

    def __call__(self, sample: FusedSample) -> None:
        with self._lock:
            self._samples.append(sample)

    def __len__(self) -> int:
        return len(self._samples)

    def result(self) -> Result:
        """The session so far: one frame per fused frame set, one row per person id seen."""
        with self._lock:
            samples = sorted(self._samples, key=lambda s: s.timestamp)
        T, C = len(samples), len(self.camera_names)
        ids = sorted({p.person_id for s in samples for p in s.people})
        P = len(ids)
        row = {pid: i for i, pid in enumerate(ids)}
        S = next((len(p.betas) for s in samples for p in s.people), 0)
        valid = np.zeros((P, T), bool)
        single = np.zeros((P, T), bool)
        go = np.zeros((P, T, 3), np.float32)
        bp = np.zeros((P, T, 21, 3), np.float32)
        betas = np.zeros((P, T, S), np.float32)
        transl = np.zeros((P, T, 3), np.float32)
        joints = np.zeros((P, T, 24, 3), np.float32)
        weights = np.zeros((P, T, C), np.float32)
        for t, s in enumerate(samples):
            for p in s.people:
                i = row[p.person_id]
                valid[i, t], single[i, t] = True, p.single_view
                go[i, t] = Rotation.from_quat(p.root_quat_wxyz, scalar_first=True).as_rotvec()
                bp[i, t], betas[i, t], transl[i, t] = p.body_pose, p.betas, p.transl
                joints[i, t], weights[i, t] = p.joints, p.view_weights
        times = np.array([s.timestamp for s in samples], dtype=np.float64)
        fps = float(1.0 / np.median(np.diff(times))) if T > 1 else 0.0
        return Result(times, self.camera_names, np.array(ids, dtype=np.int64), valid, single, go, bp, betas, transl,
                      joints, weights, self.body_model, self.body_fingerprint, fps,
                      {"source": "mvfuse teleop (live, filtered)"})

    def save(self, path: str | Path) -> Path:
        return self.result().save(path)
