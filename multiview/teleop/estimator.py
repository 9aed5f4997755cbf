"""Estimators for the live runtime: one call per frame set, all cameras at once.

An :class:`Estimator` maps the frames of one set
(one per camera in rig order, ``None`` where a camera had no frame) to per-camera lists
of :class:`~multiview.predictions.View` (``None`` for a camera without a frame, ``[]``
when it saw nobody).

* :class:`ReplayEstimator`: the predictions recorded with a capture, looked up by
  camera and frame index (with an optional compute delay, to rehearse a real one).
* :class:`Sam3dBodyEstimator`: SAM 3D Body (or Fast SAM 3D Body) on the live images.
  Its package is imported only when built (:meth:`Sam3dBodyEstimator.from_package`).
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from multiview.predictions import View, view_from_dict
from multiview.teleop.sources import Frame

if TYPE_CHECKING:
    from multiview.capture import Capture

class Estimator(Protocol):
    """Per-camera body estimation for one frame set."""

    def estimate(self, frames: Sequence[Frame | None]) -> Sequence[Sequence[View] | None]:
        """One call per frame set, all cameras at once: per camera (rig order) the views it
        found, ``[]`` for nobody, ``None`` where the camera had no frame. May raise: the
        runtime then skips the set and counts an ``estimator_error``."""


ViewLookup = Callable[[int], Sequence[View]]
"""``frame_index -> views`` of one camera."""


class ReplayEstimator:
    """Recorded predictions: ``lookups[camera](frame.index)`` for each frame of a set.

    Args:
        lookups: per camera name, the views recorded for a frame index (``[]`` if none).
        delay_s: time each call takes (sleep), to rehearse a real estimator's latency.
    """

    def __init__(self, lookups: Mapping[str, ViewLookup], delay_s: float = 0.0) -> None:
        self.lookups = dict(lookups)
        self.delay_s = delay_s

    @classmethod
    def from_capture(cls, capture: "Capture", delay_s: float = 0.0) -> "ReplayEstimator":
        """The predictions of a :class:`~multiview.capture.Capture`, by camera and track position
        (the :attr:`Frame.index` of :func:`multiview.teleop.sources.capture_sources`)."""
        return cls({name: capture.tracks[name].views for name in capture.camera_names}, delay_s)

    def estimate(self, frames: Sequence[Frame | None]) -> list[list[View] | None]:
        t0 = time.perf_counter()
        out: list[list[View] | None] = []
        for f in frames:
            if f is None:
                out.append(None)
                continue
            if f.camera not in self.lookups:
                raise KeyError(f"no recorded predictions for camera '{f.camera}' (have {sorted(self.lookups)})")
            out.append(list(self.lookups[f.camera](f.index)))
        rest = self.delay_s - (time.perf_counter() - t0)
        if rest > 0:
            time.sleep(rest)
        return out


_SAM3D_HELP = (
    "the 'sam3d' estimator needs SAM 3D Body: install its package (github.com/facebookresearch/sam-3d-body, "
    "`pip install -e .` in a clone; its README lists torch/detectron2 needs), download a checkpoint "
    "(Hugging Face facebook/sam-3d-body-dinov3 or -vith, gated) and the MHR assets (github.com/facebookresearch/MHR), "
    "then pass --sam3d-checkpoint and --sam3d-mhr. A GPU is strongly advised."
)


class Sam3dBodyEstimator:
    """SAM 3D Body / Fast SAM 3D Body on live frames.

    Expects ``predict(image_rgb [H, W, 3] uint8, K [3, 3] | None) -> list[dict]``: the
    estimator's per-person dicts (``pred_vertices`` [18439, 3], ``pred_cam_t``,
    ``pred_keypoints_3d``, ``pred_keypoints_2d``, ``bbox``, ``focal_length``), as
    ``SAM3DBodyEstimator.process_one_image`` returns them. Passing the rig's
    intrinsics ``K`` makes the predictions use the calibrated focal length instead of
    a guessed field of view; ``None`` for a camera (``--rig auto`` without ``--intrinsics``) lets
    the estimator guess it, and the live calibration reads the ``focal_length`` it used. Each dict is validated (:func:`view_from_dict`); a
    malformed one (NaN, wrong shape) raises, and the runtime skips that frame set.

    The cameras of a set run one after the other on one model: the model holds the
    GPU, and its per-image cost dominates any batching gain at two views.

    Fast SAM 3D Body returns the same per-person dicts: wrap its call in ``predict``
    (``Sam3dBodyEstimator(lambda image, K: fast_model(image, K), intrinsics)``).
    """

    def __init__(self, predict: Callable[[np.ndarray, np.ndarray | None], Sequence[Mapping[str, Any]]],
                 intrinsics: Mapping[str, np.ndarray | None]) -> None:
        self.predict = predict
        self.intrinsics = {k: None if v is None else np.asarray(v, dtype=np.float64) for k, v in intrinsics.items()}

    @classmethod
    def from_package(cls, checkpoint: str, mhr_path: str, intrinsics: Mapping[str, np.ndarray | None],
                     device: str | None = None) -> "Sam3dBodyEstimator":
        """Load SAM 3D Body from its installed ``sam_3d_body`` package (see the module doc).

        Uses ``sam_3d_body.load_sam_3d_body(checkpoint, device=..., mhr_path=...)`` and
        ``sam_3d_body.SAM3DBodyEstimator(sam_3d_body_model=..., model_cfg=...)`` without a
        segmentor or field-of-view model: the rig gives the intrinsics (``cam_int``, a
        ``[1, 3, 3]`` tensor) and frames are RGB, as ``process_one_image`` expects of arrays.
        Without a human detector SAM 3D Body takes the whole image as the one person's box:
        fine for one operator filling the view; for several people or a small person, build
        the estimator with its ``human_detector`` and pass ``predict`` to the constructor.
        """
        try:
            sam = importlib.import_module("sam_3d_body")
        except ImportError:
            raise ValueError(_SAM3D_HELP) from None
        import torch

        dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
        model, cfg = sam.load_sam_3d_body(checkpoint, device=dev, mhr_path=mhr_path)
        est = sam.SAM3DBodyEstimator(sam_3d_body_model=model, model_cfg=cfg)

        def predict(image: np.ndarray, K: np.ndarray | None) -> Sequence[Mapping[str, Any]]:
            if K is None:  # its own field-of-view guess
                return est.process_one_image(image)
            cam_int = torch.as_tensor(K, dtype=torch.float32, device=dev)[None]
            return est.process_one_image(image, cam_int=cam_int)

        return cls(predict, intrinsics)

    def estimate(self, frames: Sequence[Frame | None]) -> list[list[View] | None]:
        out: list[list[View] | None] = []
        for f in frames:
            if f is None:
                out.append(None)
                continue
            if f.image is None:
                raise ValueError(f"camera '{f.camera}': frame {f.index} has no image (replay without media?)")
            if f.camera not in self.intrinsics:
                raise KeyError(f"no intrinsics for camera '{f.camera}'")
            dicts = self.predict(f.image, self.intrinsics[f.camera])
            # view_from_dict raises PredictionError (naming camera, frame and key) on a bad dict.
            out.append([view_from_dict(d, person=i, source=f"{f.camera}#{f.index}") for i, d in enumerate(dicts)])
        return out
