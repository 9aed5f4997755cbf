"""What users run: reading SAM 3D Body outputs and captures, fusion pipeline, teleop, viewer, CLI.

The public names below are imported on first use, so that ``mvfuse --help`` and
light commands do not pay for torch at start-up.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fusion_model._lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "TopologyBridge": "multiview.bridge",
    "PredictionError": "multiview.predictions",
    "View": "multiview.predictions",
    "load_prediction": "multiview.predictions",
    "Capture": "multiview.capture",
    "read_capture": "multiview.capture",
    "write_capture": "multiview.capture",
    "FusedPerson": "multiview.pipeline",
    "FusionPipeline": "multiview.pipeline",
}

__all__ = sorted(_EXPORTS)


__getattr__ = lazy_exports(__name__, _EXPORTS)


if TYPE_CHECKING:
    from multiview.bridge import TopologyBridge as TopologyBridge
    from multiview.capture import Capture as Capture
    from multiview.capture import read_capture as read_capture
    from multiview.capture import write_capture as write_capture
    from multiview.pipeline import FusedPerson as FusedPerson
    from multiview.pipeline import FusionPipeline as FusionPipeline
    from multiview.predictions import PredictionError as PredictionError
    from multiview.predictions import View as View
    from multiview.predictions import load_prediction as load_prediction
