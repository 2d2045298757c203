"""Box overlaps exactly as AB3DMOT's KITTI evaluation computes them (numba), in the rectified camera frame.

3D (``AB3DMOT_libs.dist_metrics.iou(.., 'iou_3d')``): no calibration is involved. A KITTI box (x, y, z bottom
centre, h w l, ry about the camera y axis, y pointing down) has the bottom face corners
``R(ry) @ (+-l/2, 0, +-w/2) + (x, y, z)`` in the x-z plane; their intersection is the Sutherland-Hodgman clip
of the ground-truth quad by the tracker quad (its strict ``inside`` test and line-intersection formula),
area by the shoelace formula (the script takes the convex hull's area of the same points). One deliberate
difference: where a segment runs along a clip edge (within 1e-9 rad) and rounding puts one end inside, the
script intersects two (nearly) parallel lines, which puts the point anywhere on them: its IoU of a box with
itself comes out between 0 and about 4, or Qhull fails. We take the segment's endpoint on the edge, so
identical boxes give 1; no other pair is affected. The height overlap is
``max(0, min(y_a, y_b) - max(y_a - h_a, y_b - h_b))``; IoU = I / (w_a l_a h_a + w_b l_b h_b - I).

2D (``boxoverlap``): image boxes x1 y1 x2 y2 without the +1 pixel convention, 0 when the intersection has
no positive width and height; ``criterion="a"`` divides by the first box's area (a tracker box against a
DontCare region).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

_PARALLEL = 1e-9  # |sin| of the angle below which a segment counts as running along a clip edge
_SIGNS = np.array([[-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5], [0.5, 0.5]])  # corners 3, 2, 1, 0: (l, w) signs


@numba.njit(cache=True)
def _bottom_quad(box: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """The bottom corners (4, 2) (x, z), counter-clockwise, of a camera box (x y z h w l ry)."""
    c, s = np.cos(box[6]), np.sin(box[6])
    for k in range(4):
        xc = _SIGNS[k, 0] * box[5]
        zc = _SIGNS[k, 1] * box[4]
        out[k, 0] = c * xc + s * zc + box[0]
        out[k, 1] = -s * xc + c * zc + box[2]


@numba.njit(cache=True)
def _inside(p0: float, p1: float, a0: float, a1: float, b0: float, b1: float) -> bool:
    return (b0 - a0) * (p1 - a1) > (b1 - a1) * (p0 - a0)


@numba.njit(cache=True)
def _clip_area(subject: NDArray[np.float64], clip: NDArray[np.float64]) -> float:
    """Area of the convex quad ``subject`` (4, 2) clipped by the convex quad ``clip`` (4, 2), both CCW."""
    cur = np.empty((16, 2))
    nxt = np.empty((16, 2))
    cur[:4] = subject
    n = 4
    a0, a1 = clip[3, 0], clip[3, 1]
    for v in range(4):
        b0, b1 = clip[v, 0], clip[v, 1]
        m = 0
        s0, s1 = cur[n - 1, 0], cur[n - 1, 1]
        for q in range(n):
            e0, e1 = cur[q, 0], cur[q, 1]
            e_in = _inside(e0, e1, a0, a1, b0, b1)
            s_in = _inside(s0, s1, a0, a1, b0, b1)
            if e_in != s_in:
                dc0, dc1 = a0 - b0, a1 - b1
                dp0, dp1 = s0 - e0, s1 - e1
                den = dc0 * dp1 - dc1 * dp0
                if abs(den) <= _PARALLEL * np.hypot(dc0, dc1) * np.hypot(dp0, dp1):  # along the clip line
                    nxt[m, 0], nxt[m, 1] = (s0, s1) if e_in else (e0, e1)
                else:
                    n1 = a0 * b1 - a1 * b0
                    n2 = s0 * e1 - s1 * e0
                    n3 = 1.0 / den
                    nxt[m, 0] = (n1 * dp0 - n2 * dc0) * n3
                    nxt[m, 1] = (n1 * dp1 - n2 * dc1) * n3
                m += 1
            if e_in:
                nxt[m, 0] = e0
                nxt[m, 1] = e1
                m += 1
            s0, s1 = e0, e1
        a0, a1 = b0, b1
        if m == 0:
            return 0.0
        cur, nxt = nxt, cur
        n = m
    if n < 3:
        return 0.0
    area = 0.0
    for q in range(n):
        r = (q + 1) % n
        area += cur[q, 0] * cur[r, 1] - cur[q, 1] * cur[r, 0]
    return abs(area) * 0.5


@numba.njit(cache=True)
def camera_iou_3d_pairs(
    a: NDArray[np.float64], b: NDArray[np.float64], ia: NDArray[np.int64], ib: NDArray[np.int64]
) -> NDArray[np.float64]:
    """3D IoU (P,) of the pairs (a[ia[p]], b[ib[p]]) of camera boxes a (N, 7), b (M, 7): x y z h w l ry."""
    out = np.zeros(ia.shape[0])
    qa = np.empty((4, 2))
    qb = np.empty((4, 2))
    for p in range(ia.shape[0]):
        ba, bb = a[ia[p]], b[ib[p]]
        _bottom_quad(ba, qa)
        _bottom_quad(bb, qb)
        inter2d = _clip_area(qa, qb)
        height = max(0.0, min(ba[1], bb[1]) - max(ba[1] - ba[3], bb[1] - bb[3]))
        inter = inter2d * height
        union = ba[4] * ba[5] * ba[3] + bb[4] * bb[5] * bb[3] - inter
        out[p] = inter / union if union != 0.0 else 0.0
    return out


@numba.njit(cache=True)
def image_overlap_pairs(
    a: NDArray[np.float64], b: NDArray[np.float64], ia: NDArray[np.int64], ib: NDArray[np.int64], union: bool
) -> NDArray[np.float64]:
    """``boxoverlap`` (P,) of the pairs (a[ia[p]], b[ib[p]]) of image boxes (N, 4), (M, 4) x1 y1 x2 y2:
    intersection over union, or over the area of the first box when ``union`` is False."""
    out = np.zeros(ia.shape[0])
    for p in range(ia.shape[0]):
        ba, bb = a[ia[p]], b[ib[p]]
        w = min(ba[2], bb[2]) - max(ba[0], bb[0])
        h = min(ba[3], bb[3]) - max(ba[1], bb[1])
        if w <= 0.0 or h <= 0.0:
            continue
        inter = w * h
        area_a = (ba[2] - ba[0]) * (ba[3] - ba[1])
        if union:
            out[p] = inter / (area_a + (bb[2] - bb[0]) * (bb[3] - bb[1]) - inter)
        else:
            out[p] = inter / area_a
    return out


def camera_boxes(location: NDArray[np.float64], hwl: NDArray[np.float64], ry: NDArray[np.float64]) -> NDArray:
    """Camera boxes (N, 7) x y z h w l ry from a label's location (N, 3), dimensions h w l (N, 3), ry (N,)."""
    return np.concatenate([location, hwl, ry[:, None]], axis=1).astype(np.float64)
