"""Turn the files a user points ``mvfuse view`` at into :class:`SceneContent`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calib import Rig, load_rig
from multiview.result import Result, load_result
from multiview.sync import nearest
from multiview.viewer.content import SceneContent, ViewsFn, body_fn_from_model

MAX_VIEW_POINTS = 1500
"""Input surfaces are thinned to about this many points per detection for drawing."""


def load_body_for(result: Result | None, body: str | None):
    """The body model a result was made with: ``body`` if given, the stand-in if the result says so.

    Returns ``None`` (skeletons only) when the result used a licensed model the user did not name.
    """
    from fusion_model import load_body_model

    if body is not None:
        return load_body_model(body)
    if result is not None and result.body_model == "mvfuse-standin":
        return load_body_model("standin")
    return None


def capture_views_fn(capture, rig: Rig) -> ViewsFn:
    """World-frame input surfaces of a capture's detections at a time, each camera's nearest frame.

    A camera contributes only when it has a frame within half a frame period of the time asked.
    """
    fps = capture.meta.fps or 30.0
    tracks = [capture.tracks[n] for n in capture.camera_names if n in rig.names]

    def views(t: float) -> dict[str, tuple[np.ndarray, ...]]:
        out: dict[str, tuple[np.ndarray, ...]] = {}
        for tr in tracks:
            if tr.num_frames == 0:
                continue
            pick, gap = nearest(tr.timestamps, np.array([t]))
            k = int(pick[0])
            if gap[0] > 0.5 / fps:
                out[tr.name] = ()
                continue
            cam = rig[tr.name]
            step = max(1, tr.num_vertices // MAX_VIEW_POINTS)
            out[tr.name] = tuple(
                cam.to_world(np.asarray(tr.vertices_cam(k, p)[::step], np.float64)).astype(np.float32)
                for p in range(tr.num_persons) if tr.valid[k, p]
            )
        return out

    return views


def content_from_paths(target: str | Path | None, *, rig: str | Path | None = None,
                       capture: str | Path | None = None, body: str | None = None) -> SceneContent:
    """Scene content from a result ``.npz`` or a capture directory, a rig file and/or a capture.

    * ``target`` a result: its bodies; with ``capture`` also the per-view inputs and, for a
      synthetic capture, the truth.
    * ``target`` a capture directory: its inputs (and truth) without a result.
    * ``target`` None: a rig-only view.
    The rig defaults to the capture's own.
    """
    from multiview.capture import read_capture
    from multiview.synth_capture import load_truth

    result = None
    if target is not None and Path(target).is_dir():
        capture = target
    elif target is not None:
        result = load_result(target)
    cap = read_capture(capture, progress=False) if capture is not None else None
    rig_obj: Rig | None = load_rig(rig) if rig is not None else (cap.rig if cap is not None else None)
    truth = None
    if cap is not None and cap.ground_truth_path is not None:
        truth = load_truth(capture)
    model = load_body_for(result or truth, body)
    if model is not None and result is not None and result.body_fingerprint \
            and model.fingerprint != result.body_fingerprint:
        raise ValueError(
            f"{target}: made with body model {result.body_model} ({result.body_fingerprint}), "
            f"but the body model given has fingerprint {model.fingerprint}; pass --body with the model it was made with"
        )
    times = None
    if cap is not None and result is None and truth is None:
        times = next(iter(cap.tracks.values())).timestamps
    return SceneContent(
        result, rig_obj,
        body_fn=body_fn_from_model(model) if model is not None else None,
        faces=model.faces if model is not None else None,
        views_fn=capture_views_fn(cap, rig_obj) if cap is not None and rig_obj is not None else None,
        truth=truth, times=times,
    )
