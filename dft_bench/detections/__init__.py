"""Detection sources: KITTI result / AB3DMOT files, and the detection simulator."""

from dft_bench.detections.simulator import (
    ClassModel,
    FrameDetections,
    SimulatorConfig,
    detection_probability,
    simulate_frame,
    simulate_sequence,
    write_simulated_detections,
)
from dft_bench.detections.sources import (
    DETECTED_CLASSES,
    detection_format,
    detection_sequences,
    detections_by_frame,
    has_sequence_detections,
    load_sequence_detections,
    per_class_folders,
    read_detection_file,
    read_sequence_detection_rows,
    sequence_detection_path,
    sequence_detection_paths,
)

__all__ = [
    "DETECTED_CLASSES",
    "ClassModel",
    "FrameDetections",
    "SimulatorConfig",
    "detection_format",
    "detection_probability",
    "detections_by_frame",
    "detection_sequences",
    "has_sequence_detections",
    "load_sequence_detections",
    "per_class_folders",
    "read_sequence_detection_rows",
    "read_detection_file",
    "sequence_detection_path",
    "sequence_detection_paths",
    "simulate_frame",
    "simulate_sequence",
    "write_simulated_detections",
]
