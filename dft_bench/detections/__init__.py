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
    detections_by_frame,
    load_sequence_detections,
    read_detection_file,
    sequence_detection_path,
)

__all__ = [
    "DETECTED_CLASSES",
    "ClassModel",
    "FrameDetections",
    "SimulatorConfig",
    "detection_format",
    "detection_probability",
    "detections_by_frame",
    "load_sequence_detections",
    "read_detection_file",
    "sequence_detection_path",
    "simulate_frame",
    "simulate_sequence",
    "write_simulated_detections",
]
