"""Camera-frame labels of perturbed boxes: location, ry, alpha, the re-projected 2D box and the truncation.

Only the rows whose box moved change; every other row (DontCare, other classes, targets left in place)
is kept as it was read.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from dft_data.geometry import KITTI_IMAGE_SIZE, project_boxes
from dft_data.kitti.calib import Calib
from dft_data.kitti.labels import lidar_boxes_to_labels

# KITTI tracking truncation levels against the clipped share of the projected 3D box (1 - clipped area /
# unclipped area), measured on the 45,915 level-0 / level-1 rows of the real labels 0000-0020: a share
# above 0.5 means level 1 for all but 80 of them (2 level-0 rows above, 78 level-1 rows at or below).
# Level 2 does not follow the share (51 % of those rows are not clipped at all): never assigned or removed.
LEVEL1_CLIPPED_SHARE = 0.5

_REWRITTEN = ["alpha", "x1", "y1", "x2", "y2", "x", "y", "z", "ry"]


def truncation_after_move(
    truncated: NDArray[np.floating],
    share_old: NDArray[np.floating],
    share_new: NDArray[np.floating],
    levels: bool = True,
) -> NDArray[np.float64]:
    """New ``truncated`` values (K,) of moved boxes from the clipped shares (K,) before and after.

    ``levels`` (tracking labels, integers 0 / 1 / 2): 0 becomes 1 when the share rises above
    :data:`LEVEL1_CLIPPED_SHARE`, 1 becomes 0 when it falls to or below it, anything else is kept.
    Otherwise (fractional truncation, as object-style labels or a generator may write) the new share.
    """
    t = np.asarray(truncated, dtype=np.float64)
    old = np.asarray(share_old, dtype=np.float64)
    new = np.asarray(share_new, dtype=np.float64)
    if not levels:
        return new.copy()
    up = (old <= LEVEL1_CLIPPED_SHARE) & (new > LEVEL1_CLIPPED_SHARE)
    down = (old > LEVEL1_CLIPPED_SHARE) & (new <= LEVEL1_CLIPPED_SHARE)
    out = np.where(up & (t == 0), 1.0, t)
    return np.where(down & (t == 1), 0.0, out)


def rewrite_labels(
    labels: pd.DataFrame,
    calib: Calib,
    rows: NDArray[np.integer],
    boxes_old: NDArray[np.floating],
    boxes_new: NDArray[np.floating],
    image_size: tuple[int, int] = KITTI_IMAGE_SIZE,
) -> tuple[pd.DataFrame, int]:
    """Labels with rows (K,) (positions in ``labels``) moved from lidar boxes_old (K, 7) to boxes_new (K, 7).

    Location, ry and alpha follow the new box exactly (dimensions are unchanged); x1 y1 x2 y2 is the new
    box's clipped projection with P2 (zeros when it leaves the image); truncation per
    :func:`truncation_after_move`, as integer levels when the whole file's values are integers.
    Returns the new DataFrame and how many moved boxes left the image.
    """
    out = labels.copy()
    rows = np.asarray(rows, dtype=np.int64)
    if len(rows) == 0:
        return out, 0
    new = lidar_boxes_to_labels(boxes_new, calib, types=out["type"].to_numpy()[rows], image_size=image_size)
    _, share_old, _ = project_boxes(boxes_old, calib.cam_from_lidar, calib.P2, image_size)
    _, share_new, visible = project_boxes(boxes_new, calib.cam_from_lidar, calib.P2, image_size)
    for c in _REWRITTEN:
        col = out[c].to_numpy(np.float64).copy()
        col[rows] = new[c].to_numpy()
        out[c] = col
    trunc = labels["truncated"].to_numpy(np.float64).copy()
    levels = bool(np.all(trunc == np.round(trunc)))
    trunc[rows] = truncation_after_move(trunc[rows], share_old, share_new, levels)
    out["truncated"] = trunc
    return out, int((~visible).sum())
