"""Default counts and sensor settings of the synthetic world, as plain numbers: ``SynthConfig`` defaults to
them, and the command line shows them in ``dft synth --help`` without importing the world (open3d)."""

N_SEQS = 2
N_FRAMES = 30
N_MOVING_CARS = 4
N_PARKED_CARS = 2
N_PEDESTRIANS = 6
N_CYCLISTS = 4
N_TURNING_CARS = 1
AZIMUTH_STEP_DEG = 0.17
RANGE_NOISE_M = 0.02
DROPOUT = 0.05
