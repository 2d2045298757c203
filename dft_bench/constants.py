"""Names of the choices the commands offer (trackers, flow sources, similarities, metric families, KITTI
subsets), in a module free of heavy imports so that ``dft --help`` can show them without loading the
machinery; the modules that use them import them from here."""

from __future__ import annotations

#: The bundled trackers (:mod:`dft_bench.trackers.runner`).
TRACKERS = ("ab3dmot", "translation", "detflowtrack")
#: Flow sources of the flow trackers (:mod:`dft_bench.trackers.flow_sources`).
FLOW_SOURCES = ("oracle", "icp", "model")
#: Similarities of `dft eval` (:mod:`dft_bench.eval.config`).
SIMS = ("2d", "bev", "3d")
#: Metric families `dft eval` computes by default.
DEFAULT_METRICS = ("hota", "clear", "identity")
#: The sequences of each KITTI tracking subset, as the test server expects them
#: (:mod:`dft_bench.export_kitti`).
SUBSETS = {
    "testing": tuple(f"{i:04d}" for i in range(29)),
    "training": tuple(f"{i:04d}" for i in range(21)),
}
