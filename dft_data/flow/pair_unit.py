"""One flow pair as a unit of :mod:`dft_data.jobs`: its payload (:class:`PairJob`), its labelling and the
npz it writes.

A spawned pool worker imports this module to unpickle the unit function and its payload, so it imports
only what labelling one pair needs (numpy, the numba kernels, the scan reader and the atomic writer):
not the planning side of :mod:`dft_data.flow.pipeline` (pandas for the label files, scipy for the poses),
which would add about half a second to every worker's start-up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dft_data.atomic import write_npz
from dft_data.flow.labels import FlowLabels, Method, compute_flow
from dft_data.geometry.se3 import SE3
from dft_data.kitti.velodyne import read_velodyne


@dataclass(frozen=True)
class PairJob:
    """Everything one pair needs; plain arrays so it travels to a process pool or a Dask worker.

    boxes_*: (M, 7) lidar boxes of frames t-1 / t; exclude_tm1: (L, 7) boxes of unlabelled classes;
    lidar_t_SE3_lidar_tm1: the ego motion, None when unknown.
    """

    seq: str
    frame_tm1: int
    frame_t: int
    scan_path: str
    out_path: str
    boxes_tm1: NDArray[np.float64]
    track_ids_tm1: NDArray[np.int64]
    boxes_t: NDArray[np.float64]
    track_ids_t: NDArray[np.int64]
    exclude_tm1: NDArray[np.float64]
    lidar_t_SE3_lidar_tm1: SE3 | None
    method: Method
    box_margin: float
    ground_clearance: float = 0.0


def pair_counts(labels: FlowLabels) -> dict[str, int]:
    """Counts of one pair's labels (the manifest's ``counts``)."""
    obj = labels.track_id >= 0
    return {"points": int(labels.valid.shape[0]), "valid": int(labels.valid.sum()),
            "object_points": int(obj.sum()), "object_valid": int((obj & labels.valid).sum())}


def flow_npz_arrays(labels: FlowLabels, frame_t: int, method: str, ego: SE3 | None) -> dict:
    """The arrays of a flow npz in SPEC's format (identity ego transform when unknown); arrays already of
    the file's dtype are not copied."""
    return {
        "flow": labels.flow.astype(np.float32, copy=False),
        "valid": labels.valid.astype(bool, copy=False),
        "track_id": labels.track_id.astype(np.int32, copy=False),
        "frame_to": np.int64(frame_t),
        "method": np.str_(method),
        "lidar_t_SE3_lidar_tm1": np.eye(4) if ego is None else ego.as_matrix(),
    }


def job_labels(job: PairJob, points_tm1: NDArray[np.floating]) -> FlowLabels:
    """The labels of a job's pair for the points (N, >=3) of frame t-1."""
    return compute_flow(points_tm1, job.boxes_tm1, job.track_ids_tm1, job.boxes_t, job.track_ids_t,
                        job.lidar_t_SE3_lidar_tm1,
                        method=job.method, box_margin=job.box_margin, exclude_boxes_tm1=job.exclude_tm1,
                        ground_clearance=job.ground_clearance)


def label_pair(job: PairJob) -> dict[str, int]:
    """Run one job: read the scan of t-1, label it, write the npz atomically; returns its counts."""
    labels = job_labels(job, read_velodyne(job.scan_path))
    write_npz(job.out_path, **flow_npz_arrays(labels, job.frame_t, job.method, job.lidar_t_SE3_lidar_tm1))
    return pair_counts(labels)
