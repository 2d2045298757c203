"""Pictures of tracking results: BEV strips and animations with the ground truth and match events."""

from dft_bench.viz.events import FrameMatch, clear_matches
from dft_bench.viz.track_show import ShowConfig, ShowResult, track_show

__all__ = ["FrameMatch", "ShowConfig", "ShowResult", "clear_matches", "track_show"]
