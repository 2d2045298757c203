"""Default counts and sensor settings of the synthetic world, as plain numbers: ``SynthConfig`` defaults to
them, and the command line shows them in ``dft synth --help`` without importing the world (open3d)."""

N_SEQS = 2
N_FRAMES = 30
# Actor counts per sequence: None draws them per sequence (dft_data.synth.counts), a number is exact.
N_MOVING_CARS = None
N_PARKED_CARS = None
N_PEDESTRIANS = None
N_CYCLISTS = None
N_TURNING_CARS = 1
AZIMUTH_STEP_DEG = 0.17
RANGE_NOISE_M = 0.02
DROPOUT = 0.05
