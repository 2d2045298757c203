"""Scoring helpers: R40 average precision and greedy BEV matching on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from dft_bench.model.evaluate import (  # noqa: E402
    AP_IOU,
    AP_IOU_LOOSE,
    _ApAccumulator,
    average_precision,
    match_frame,
)
from dft_bench.records import Detections  # noqa: E402


def test_average_precision_hand_cases() -> None:
    assert average_precision(np.array([0.9, 0.8]), np.array([True, True]), 2) == pytest.approx(1.0)
    # one of two objects found, no false positive: precision 1 up to recall 0.5 -> 20 of 40 levels
    assert average_precision(np.array([0.9]), np.array([True]), 2) == pytest.approx(0.5)
    # FP ranked first then a TP: precision 1/2 at recall 1
    assert average_precision(np.array([0.9, 0.5]), np.array([False, True]), 1) == pytest.approx(0.5)
    # TP first then FP: the FP does not lower the best precision at recall 1
    assert average_precision(np.array([0.9, 0.5]), np.array([True, False]), 1) == pytest.approx(1.0)
    assert np.isnan(average_precision(np.zeros(0), np.zeros(0, bool), 0))
    assert average_precision(np.zeros(0), np.zeros(0, bool), 3) == 0.0


def test_match_frame_greedy_by_score_with_dont_care() -> None:
    gt = np.array([[0.0, 0, 0, 4, 2, 1.5, 0], [10.0, 0, 0, 4, 2, 1.5, 0], [20.0, 0, 0, 4, 2, 1.5, 0]])
    care = np.array([True, True, False])
    det = np.array(
        [
            [0.5, 0, 0, 4, 2, 1.5, 0],  # IoU 3.5/4.5 with gt 0
            [0.2, 0, 0, 4, 2, 1.5, 0],  # a duplicate on gt 0, lower score: FP
            [20.0, 0, 0, 4, 2, 1.5, 0],  # on the don't-care object: not counted
            [30.0, 0, 0, 4, 2, 1.5, 0],  # nothing there: FP
        ]
    )
    scores = np.array([0.6, 0.9, 0.8, 0.7])
    tp, counted = match_frame(det, scores, gt, care, 0.5)
    # the higher-scored duplicate (index 1, IoU 3.8/4.2) takes gt 0 first
    assert tp.tolist() == [False, True, False, False]
    assert counted.tolist() == [True, True, False, True]
    tp, counted = match_frame(det[:0], scores[:0], gt, care, 0.5)
    assert tp.shape == (0,)


def test_ap_thresholds_are_kittis_and_the_loose_ones() -> None:
    """A car shifted 0.8 m along its 4 m length overlaps its label by BEV IoU 3.2 / 4.8 = 0.667: a true
    positive at the loose 0.5, a false positive (and a miss) at KITTI's 0.7."""
    assert AP_IOU == {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
    assert AP_IOU_LOOSE == {"Car": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25}
    gt = np.array([[10.0, 0, 0, 4.0, 2.0, 1.5, 0.0]])
    det = Detections(gt + [0.8, 0, 0, 0, 0, 0, 0], np.array([1.0]), np.array(["Car"]))
    strict, loose = _ApAccumulator(AP_IOU), _ApAccumulator(AP_IOU_LOOSE)
    for acc in (strict, loose):
        acc.add(det, gt, np.array(["Car"]), np.array([True]))
    assert strict.ap()["Car"] == 0.0
    assert loose.ap()["Car"] == 1.0
