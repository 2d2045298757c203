"""The synthetic KITTI world (``dft synth``): a street-grid town with a driving ego, moving and parked
cars, pedestrians and cyclists, scanned by an HDL-64E-like lidar, labelled as KITTI tracking, with the
simulator's true scene flow; and the replay of real label_02 tracklets."""

from dft_data.synth.config import SynthConfig, template_calib
from dft_data.synth.world import SequenceWorld, build_world
from dft_data.synth.writer import synthesize

__all__ = ["SequenceWorld", "SynthConfig", "build_world", "synthesize", "template_calib"]
