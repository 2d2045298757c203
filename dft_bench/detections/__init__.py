"""Detection sources (KITTI result / AB3DMOT files), matching to the ground truth, the fitted detector
model and the simulator drawing from it."""

from dft_bench.detections.batch import write_simulated_detections
from dft_bench.detections.fit import FitConfig, fit_model
from dft_bench.detections.matching import ClassMatch, SequenceMatch, match_class, match_sequence
from dft_bench.detections.model import (
    DetectorModel,
    bundled_model,
    bundled_model_path,
    load_model,
    model_from_dict,
    model_to_dict,
    save_model,
)
from dft_bench.detections.simulator import simulate_sequence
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
    "ClassMatch",
    "DetectorModel",
    "FitConfig",
    "SequenceMatch",
    "bundled_model",
    "bundled_model_path",
    "fit_model",
    "load_model",
    "match_class",
    "match_sequence",
    "model_from_dict",
    "model_to_dict",
    "save_model",
    "detection_format",
    "detections_by_frame",
    "detection_sequences",
    "has_sequence_detections",
    "load_sequence_detections",
    "per_class_folders",
    "read_sequence_detection_rows",
    "read_detection_file",
    "sequence_detection_path",
    "sequence_detection_paths",
    "simulate_sequence",
    "write_simulated_detections",
]
