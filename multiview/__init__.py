"""What users run: reading SAM 3D Body outputs and captures, fusion pipeline, teleop, viewer, CLI."""

from multiview.bridge import TopologyBridge as TopologyBridge
from multiview.predictions import PredictionError as PredictionError
from multiview.predictions import View as View
from multiview.predictions import load_prediction as load_prediction
from multiview.capture import Capture as Capture
from multiview.capture import read_capture as read_capture
from multiview.capture import write_capture as write_capture
from multiview.pipeline import FusedPerson as FusedPerson
from multiview.pipeline import FusionPipeline as FusionPipeline
