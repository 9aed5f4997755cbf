"""Body model, rotations, the fusion network, its training, data synthesis and metrics.

Knows nothing of capture files, sockets or viewers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fusion_model._lazy import lazy_exports

# Lazy, like ``multiview``: importing a light submodule (``fusion_model.train_config``,
# ``fusion_model.skeleton``) must not pay for torch and the body model.
_EXPORTS: dict[str, str] = {
    "BodyModel": "fusion_model.body",
    "BodyOutput": "fusion_model.body",
    "load_body_model": "fusion_model.body",
    "load_fusion_model": "fusion_model.checkpoint",
    "FusedBody": "fusion_model.fused_body",
    "FusionModel": "fusion_model.fusion",
}


__getattr__ = lazy_exports(__name__, _EXPORTS)


if TYPE_CHECKING:
    from fusion_model.body import BodyModel as BodyModel
    from fusion_model.body import BodyOutput as BodyOutput
    from fusion_model.body import load_body_model as load_body_model
    from fusion_model.checkpoint import load_fusion_model as load_fusion_model
    from fusion_model.fused_body import FusedBody as FusedBody
    from fusion_model.fusion import FusionModel as FusionModel

__all__ = sorted(_EXPORTS)
