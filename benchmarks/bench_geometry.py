"""Geometry kernels against plain numpy-broadcast references.

Points in boxes: a 120k-point frame with 30 boxes. Rotated IoU: a 200 x 200 BEV IoU matrix.
Prints medians (ms) and the speed-up; the issue's target is >= 10x.

    .venv/bin/python benchmarks/bench_geometry.py
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from dft_data.geometry import bev_iou, bev_iou_reference, iou_3d, points_in_boxes, points_in_boxes_reference


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up (numba compilation, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    rng = np.random.default_rng(0)
    n = 120_000
    r = rng.uniform(2, 80, n)
    az = rng.uniform(-np.pi, np.pi, n)
    points = np.column_stack([r * np.cos(az), r * np.sin(az), rng.uniform(-2.5, 1.0, n)])
    boxes = np.zeros((30, 7))
    boxes[:, 0:2] = rng.uniform(-40, 40, (30, 2))
    boxes[:, 2] = -0.9
    boxes[:, 3:6] = [4.0, 1.7, 1.5]
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, 30)
    np.testing.assert_array_equal(points_in_boxes(points, boxes), points_in_boxes_reference(points, boxes))
    fast = median_ms(lambda: points_in_boxes(points, boxes), 30)
    ref = median_ms(lambda: points_in_boxes_reference(points, boxes), 5)
    print(f"points_in_boxes 120k pts x 30 boxes: numba {fast:.2f} ms, numpy reference {ref:.1f} ms, "
          f"speed-up {ref / fast:.1f}x")

    a = np.zeros((200, 7))
    a[:, :2] = rng.uniform(-30, 30, (200, 2))
    a[:, 3:6] = rng.uniform(0.5, 5.0, (200, 3))
    a[:, 6] = rng.uniform(-np.pi, np.pi, 200)
    b = a + np.column_stack([rng.normal(0, 0.5, (200, 2)), np.zeros((200, 4)), rng.normal(0, 0.2, 200)])
    np.testing.assert_allclose(bev_iou(a, b), bev_iou_reference(a, b), atol=1e-9)
    fast = median_ms(lambda: bev_iou(a, b), 30)
    fast3 = median_ms(lambda: iou_3d(a, b), 30)
    ref = median_ms(lambda: bev_iou_reference(a, b), 5)
    print(f"rotated BEV IoU 200 x 200: numba {fast:.2f} ms (3D IoU {fast3:.2f} ms), numpy reference "
          f"{ref:.1f} ms, speed-up {ref / fast:.1f}x")


if __name__ == "__main__":
    main()
