"""Synthetic multi-view training data: motions, rigs, the monocular error model, batches, file readers."""

from fusion_model.synth.amass import AmassMotion as AmassMotion
from fusion_model.synth.amass import amass_pose_source as amass_pose_source
from fusion_model.synth.amass import read_amass as read_amass
from fusion_model.synth.errors import DEFAULT_ERRORS as DEFAULT_ERRORS
from fusion_model.synth.errors import EMDB_LIKE_ERRORS as EMDB_LIKE_ERRORS
from fusion_model.synth.errors import ErrorModel as ErrorModel
from fusion_model.synth.generator import PoseSource as PoseSource
from fusion_model.synth.generator import SynthBatch as SynthBatch
from fusion_model.synth.generator import SynthConfig as SynthConfig
from fusion_model.synth.generator import SynthGenerator as SynthGenerator
from fusion_model.synth.motions import KINDS as MOTION_KINDS
from fusion_model.synth.motions import Motion as Motion
from fusion_model.synth.motions import make_motion as make_motion
from fusion_model.synth.pairs import TrainingPairs as TrainingPairs
from fusion_model.synth.pairs import read_training_pairs as read_training_pairs
from fusion_model.synth.pairs import write_training_pairs as write_training_pairs
from fusion_model.synth.rigs import RigArrays as RigArrays
from fusion_model.synth.rigs import random_rig as random_rig
from fusion_model.synth.rigs import rig_arrays as rig_arrays
