"""Joint positions as CSV or JSON: world frame (z up), metres, SMPL's 24 joints.

CSV (one file, one row per person and valid frame; invalid frames have no row, never NaN):
``frame, time_s, person_id, single_view, filled, <joint>_x, <joint>_y, <joint>_z`` for the 24
joints in SMPL's order.

JSON (one object): ``{"format": "mvfuse-joints", "frame": "world z-up, metres", "fps",
"joint_names", "camera_names", "people": [{"id", "frames": [k...], "timestamps": [s...],
"single_view": [...], "filled": [...], "joints": [[[x, y, z] x 24] per frame]}]}``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from fusion_model.skeleton import JOINT_NAMES
from multiview.result import Result

CSV_HEADER = ["frame", "time_s", "person_id", "single_view", "filled"] + [
    f"{n}_{a}" for n in JOINT_NAMES for a in "xyz"
]


def write_csv(result: Result, out: str | Path) -> list[Path]:
    """Write the joints of every valid person-frame as CSV rows (see module doc)."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_HEADER)
        for t in range(result.num_frames):
            for p in np.flatnonzero(result.valid[:, t]):
                w.writerow([t, f"{result.timestamps[t]:.6f}", int(result.person_ids[p]),
                            int(result.single_view[p, t]), int(result.filled[p, t])]
                           + [f"{v:.6f}" for v in result.joints[p, t].reshape(-1)])
    return [path]


def write_json(result: Result, out: str | Path) -> list[Path]:
    """Write every person's valid frames as one JSON object (see module doc)."""
    path = Path(out)
    people = []
    for p in range(result.num_people):
        k = np.flatnonzero(result.valid[p])
        people.append({
            "id": int(result.person_ids[p]),
            "frames": k.tolist(),
            "timestamps": [round(float(t), 6) for t in result.timestamps[k]],
            "single_view": result.single_view[p, k].tolist(),
            "filled": result.filled[p, k].tolist(),
            "joints": np.round(result.joints[p, k].astype(np.float64), 6).tolist(),
        })
    doc = {"format": "mvfuse-joints", "frame": "world z-up, metres", "fps": result.fps,
           "joint_names": list(JOINT_NAMES), "camera_names": list(result.camera_names),
           "body_model": result.body_model, "people": people}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return [path]
