"""Body model, rotations, the fusion network, its training, data synthesis and metrics.

Knows nothing of capture files, sockets or viewers.
"""

from fusion_model.body import BodyModel as BodyModel
from fusion_model.body import BodyOutput as BodyOutput
from fusion_model.body import load_body_model as load_body_model
from fusion_model.checkpoint import load_fusion_model as load_fusion_model
from fusion_model.fused_body import FusedBody as FusedBody
from fusion_model.fusion import FusionModel as FusionModel
