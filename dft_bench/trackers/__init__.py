"""The bundled online trackers (AB3DMOT, box translation, DetFlowTrack) and their flow sources; the records
they read and write are in :mod:`dft_bench.records`."""

from dft_bench.trackers.ab3dmot import AB3DMOT, AB3DMOTClassConfig, AB3DMOTConfig
from dft_bench.trackers.common import associate
from dft_bench.trackers.detflowtrack import DetFlowTrackTracker
from dft_bench.trackers.flow_sources import FLOW_SOURCES, IcpFlow, ModelFlow, OracleFlow, make_flow_source
from dft_bench.trackers.flow_tracker import FlowTrackerConfig
from dft_bench.trackers.translation import TranslationTracker

__all__ = [
    "AB3DMOT",
    "FLOW_SOURCES",
    "AB3DMOTClassConfig",
    "AB3DMOTConfig",
    "DetFlowTrackTracker",
    "FlowTrackerConfig",
    "IcpFlow",
    "ModelFlow",
    "OracleFlow",
    "TranslationTracker",
    "associate",
    "make_flow_source",
]
