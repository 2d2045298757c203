"""Running a bundled tracker over a KITTI tracking root: detections in, TrackEval layout out
(``OUT/<key>/data/SSSS.txt``, KITTI result format, 18 columns), with tracking time measured around the
tracker's per-frame step only (reading scans, labels and files is excluded)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn, Protocol

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_bench.constants import TRACKERS
from dft_bench.detections.sources import load_sequence_detections, sequence_detection_paths
from dft_bench.records import Detections, FlowSource, FrameInput, GroundTruth, TrackOutput
from dft_bench.trackers.ab3dmot import AB3DMOT, AB3DMOTConfig
from dft_bench.trackers.detflowtrack import DetFlowTrackTracker
from dft_bench.trackers.flow_sources import FLOW_SOURCES, make_flow_source
from dft_bench.trackers.flow_tracker import FlowTrackerConfig
from dft_bench.trackers.translation import TranslationTracker
from dft_data.errors import DftInputError
from dft_data.kitti import Calib, TrackingRoot, ego_motion, labels_to_lidar_boxes, lidar_boxes_to_labels
from dft_data.kitti.labels import write_tracking_labels

FLOW_TRACKERS = ("translation", "detflowtrack")
#: Variants a tracker key may name after ``@``: ``ab3dmot@updated`` reports only the tracks updated this
#: frame (AB3DMOT itself also reports the coasting ones).
VARIANTS = {"ab3dmot": ("updated",)}


class Tracker(Protocol):
    name: str

    def step(self, frame: FrameInput) -> TrackOutput: ...


@dataclass(frozen=True)
class TrackerSpec:
    """A tracker by name, its flow source (flow-based trackers only), the detection score threshold and a
    variant (:data:`VARIANTS`).

    min_score None: the tracker's own default, which is no threshold for ``ab3dmot`` (AB3DMOT keeps every
    detection, PointRCNN's negative scores included) and ``FlowTrackerConfig.min_score`` (0) for the flow
    trackers.
    """

    name: str
    flow: str | None = None
    min_score: float | None = None
    variant: str | None = None

    def __post_init__(self) -> None:
        if self.name not in TRACKERS:
            raise ValueError(f"unknown tracker {self.name!r} ({', '.join(TRACKERS)})")
        if self.name in FLOW_TRACKERS and self.flow not in FLOW_SOURCES:
            raise ValueError(f"tracker {self.name} needs a flow source ({', '.join(FLOW_SOURCES)})")
        if self.name not in FLOW_TRACKERS and self.flow is not None:
            raise ValueError(f"tracker {self.name} takes no flow source")
        allowed = VARIANTS.get(self.name, ())
        if self.variant is not None and self.variant not in allowed:
            known = f"variants: {', '.join(allowed)}" if allowed else "no variants"
            raise ValueError(f"tracker {self.name} has no variant {self.variant!r} ({known})")

    @property
    def key(self) -> str:
        """The results key (SPEC): ``ab3dmot``, ``<tracker>+<flow>``, plus ``@<variant>`` for a variant."""
        key = self.name if self.flow is None else f"{self.name}+{self.flow}"
        return key if self.variant is None else f"{key}@{self.variant}"


def make_tracker(
    spec: TrackerSpec,
    flow_source: FlowSource | None = None,
    cam_from_lidar: NDArray[np.float64] | None = None,
) -> Tracker:
    """A fresh tracker for one sequence (``flow_source`` overrides the one named in the spec);
    ``cam_from_lidar`` (4, 4) is the sequence's calibration, the frame AB3DMOT filters in."""
    if spec.name == "ab3dmot":
        report = "updated" if spec.variant == "updated" else "all"
        return AB3DMOT(AB3DMOTConfig(min_score=spec.min_score, report=report), cam_from_lidar)
    source = flow_source or make_flow_source(str(spec.flow))
    cfg = FlowTrackerConfig() if spec.min_score is None else FlowTrackerConfig(min_score=spec.min_score)
    if spec.name == "translation":
        return TranslationTracker(source, cfg)
    return DetFlowTrackTracker(source, cfg)


def parse_tracker_key(key: str, min_score: float | None = None) -> TrackerSpec:
    """``detflowtrack+icp`` -> TrackerSpec("detflowtrack", "icp"); ``ab3dmot@updated`` ->
    TrackerSpec("ab3dmot", variant="updated")."""
    base, _, variant = key.partition("@")
    name, _, flow = base.partition("+")
    return TrackerSpec(name, flow or None, min_score, variant or None)


@dataclass(frozen=True)
class SequenceRun:
    """Tracker outputs of one sequence as KITTI result rows, and the tracking time (s) over its frames."""

    rows: pd.DataFrame
    frames: int
    seconds: float


def sequence_inputs(
    root: TrackingRoot,
    seq: str,
    detections: dict[int, Detections],
    points: bool,
    gt: bool,
) -> Callable[[int], FrameInput]:
    """A function frame -> FrameInput for one sequence: detections, ego motion from the poses when the
    root has oxts, the scan (when ``points`` and the frame has one) and labelled boxes (when ``gt``)."""
    poses = root.lidar_poses(seq)
    scans = set(root.scan_frames(seq)) if points and root.has_scans(seq) else set()
    gt_by_frame: dict[int, GroundTruth] = {}
    if gt:
        lab = root.labels(seq)
        lab = lab[lab["track_id"] >= 0].reset_index(drop=True)
        if len(lab):
            boxes = labels_to_lidar_boxes(lab, root.calib(seq))
            frames = lab["frame"].to_numpy(np.int64)
            ids = lab["track_id"].to_numpy(np.int64)
            for f in np.unique(frames):
                sel = frames == f
                gt_by_frame[int(f)] = GroundTruth(boxes[sel], ids[sel])
    empty_gt = GroundTruth(np.zeros((0, 7)), np.zeros(0, dtype=np.int64))

    def frame_input(frame: int) -> FrameInput:
        ego = None
        if poses is not None and 0 < frame < len(poses):
            ego = ego_motion(poses, frame - 1, frame)
        return FrameInput(
            frame=frame,
            detections=detections.get(frame, Detections.empty()),
            points=root.read_scan(seq, frame) if frame in scans else None,
            lidar_t_SE3_lidar_tm1=ego,
            gt=gt_by_frame.get(frame, empty_gt) if gt else None,
        )

    return frame_input


def track_sequence(
    root: TrackingRoot,
    seq: str,
    detections: dict[int, Detections],
    tracker: Tracker,
    needs_points: bool,
    needs_gt: bool,
    on_frame: Callable[[], None] | None = None,
    max_frames: int | None = None,
) -> SequenceRun:
    """Run ``tracker`` over every frame of ``seq`` in order (the first ``max_frames`` if given); outputs
    become label rows (camera frame)."""
    calib = root.calib(seq)
    make_input = sequence_inputs(root, seq, detections, needs_points, needs_gt)
    n = root.num_frames(seq) if max_frames is None else min(max_frames, root.num_frames(seq))
    seconds = 0.0
    parts = []
    for frame in range(n):
        fin = make_input(frame)
        t0 = time.perf_counter()
        out = tracker.step(fin)
        seconds += time.perf_counter() - t0
        if len(out):
            parts.append(output_rows(out, calib, frame))
        if on_frame is not None:
            on_frame()
    rows = (
        pd.concat(parts, ignore_index=True)
        if parts
        else lidar_boxes_to_labels(np.zeros((0, 7)), calib, [], scores=np.zeros(0))
    )
    return SequenceRun(rows, n, seconds)


def output_rows(out: TrackOutput, calib: Calib, frame: int) -> pd.DataFrame:
    """KITTI result rows of one frame's tracks: the 3D box in the camera frame, and the tracker's own image
    box and alpha where it gives them (AB3DMOT: the last matched detection's), else the 3D box's."""
    rows = lidar_boxes_to_labels(
        out.boxes, calib, out.classes, track_ids=out.track_ids, frames=frame, scores=out.scores
    )
    if out.boxes_2d is not None:
        given = np.isfinite(out.boxes_2d).all(axis=1)
        rows.loc[given, ["x1", "y1", "x2", "y2"]] = out.boxes_2d[given]
    if out.alpha is not None:
        given = np.isfinite(out.alpha)
        rows.loc[given, "alpha"] = out.alpha[given]
    return rows


def refuse_frames_outside(dets_dir: str | Path, seq: str, num_frames: int) -> NoReturn:
    """Raise DftInputError for the first detection line of ``seq`` at a frame outside
    ``0 .. num_frames - 1`` (file and line), for detections known to have one."""
    paths = [p for p in sequence_detection_paths(dets_dir, seq) if p.is_file()]
    frames = f"sequence {seq} has frames 0-{num_frames - 1}"
    for path in paths:
        with open(path, encoding="utf-8") as fh:
            for k, line in enumerate(fh, start=1):
                first = line.replace(",", " ").split(maxsplit=1)
                try:
                    frame = int(float(first[0])) if first else 0
                except ValueError:
                    continue
                if not 0 <= frame < num_frames:
                    raise DftInputError(path, f"detection at frame {frame}, but {frames}", k)
    raise DftInputError(paths[0], f"detections outside the sequence's frames: {frames}")


@dataclass(frozen=True)
class RunSummary:
    """Where the outputs went, frames tracked and tracking seconds (excluding I/O)."""

    key: str
    out_dir: Path
    frames: int
    seconds: float

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


def run_tracker(
    root: TrackingRoot,
    dets_dir: str | Path,
    out: str | Path,
    spec: TrackerSpec,
    sequences: Sequence[str],
    flow_source: FlowSource | None = None,
    progress: Callable[[int, int], None] | None = None,
    warm_up: int = 3,
    before_sequence: Callable[[str], None] | None = None,
) -> RunSummary:
    """Track every sequence and write ``OUT/<key>/data/SSSS.txt``; ``progress(done, total)`` hears of
    every tracked frame (total: the frames of all sequences). A throw-away run over the first ``warm_up``
    frames of the first sequence loads the compiled kernels before anything is timed.
    ``before_sequence(seq)`` runs (untimed) before a sequence's detections are read, e.g. to write them."""
    out_dir = Path(out) / spec.key / "data"
    total = sum(root.num_frames(s) for s in sequences)
    done = 0
    frames = 0
    seconds = 0.0
    source = None
    if spec.name in FLOW_TRACKERS:
        source = flow_source or make_flow_source(str(spec.flow))
    needs_points = source is not None
    needs_gt = bool(source is not None and source.needs_gt)
    for k, seq in enumerate(sequences):
        if not root.has_calib(seq):
            raise DftInputError(root.calib_path(seq), "calibration missing")
        if needs_gt and not root.has_labels(seq):
            raise DftInputError(root.label_path(seq), "the oracle flow source needs the ground-truth labels")
        calib = root.calib(seq)
        if before_sequence is not None:
            before_sequence(seq)
        dets = load_sequence_detections(dets_dir, seq, calib)
        if dets and not 0 <= min(dets) <= max(dets) < root.num_frames(seq):
            refuse_frames_outside(dets_dir, seq, root.num_frames(seq))
        cam = calib.cam_from_lidar
        if k == 0 and warm_up > 0:
            warm = make_tracker(spec, source, cam)
            track_sequence(root, seq, dets, warm, needs_points, needs_gt, None, warm_up)
        tracker = make_tracker(spec, source, cam)

        def advance() -> None:
            nonlocal done
            done += 1
            if progress is not None:
                progress(done, total)

        run = track_sequence(root, seq, dets, tracker, needs_points, needs_gt, advance)
        write_tracking_labels(out_dir / f"{seq}.txt", run.rows)
        frames += run.frames
        seconds += run.seconds
    return RunSummary(spec.key, out_dir.parent, frames, seconds)
