"""Scene-flow label constants shown in ``dft --help``, in a module free of heavy imports (numba, the
geometry kernels); :mod:`dft_data.flow.labels` re-exports them."""

from __future__ import annotations

#: The label methods: the paper's rigid transformation, or PointTrackNet's translation.
METHODS: tuple[str, ...] = ("transformation", "translation")

# Grows the boxes' length and width (m on each side; the height is kept: the bottom face lies on the
# ground and growing it takes ground points). Measured by `benchmarks/bench_flow.py --margin-study`
# (README, "Scene-flow labels"): on the synthetic world a vertical margin of 5 cm triples the ground points
# taken into boxes while the horizontal one adds 10 %; on the real KITTI object frames the 5 cm side
# shell holds a pedestrian's arms (20 of 26 points 1.05-1.37 m above the ground) that tight labels
# (~1 cm precision) leave out.
DEFAULT_BOX_MARGIN = 0.05
