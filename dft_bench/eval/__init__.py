"""Evaluation harness: HOTA / CLEAR / Identity (TrackEval's metrics) and AB3DMOT's sAMOTA on KITTI
tracking, with 2D (official), BEV and 3D IoU similarity (``dft eval``)."""

from dft_bench.eval.config import CLASS_RULES, ClassRule, EvalConfig
from dft_bench.eval.runner import EvalResult, evaluate

__all__ = ["CLASS_RULES", "ClassRule", "EvalConfig", "EvalResult", "evaluate"]
