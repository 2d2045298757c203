"""Rotated IoU of lidar boxes (M, 7): BEV IoU, 3D IoU and 3D GIoU as N x M matrices.

The BEV intersection is the exact area of the intersection of two convex quadrilaterals
(Sutherland-Hodgman clipping), in a numba kernel. Volumes use the BEV area times the overlap in z.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from dft_data.geometry.boxes import as_boxes, bev_corners


@numba.njit(cache=True)
def _cross(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@numba.njit(cache=True)
def _polygon_area(xs: NDArray[np.float64], ys: NDArray[np.float64], n: int) -> float:
    a = 0.0
    for i in range(n):
        j = (i + 1) % n
        a += xs[i] * ys[j] - xs[j] * ys[i]
    return abs(a) * 0.5


@numba.njit(cache=True)
def _quad_intersection_area(p: NDArray[np.float64], q: NDArray[np.float64]) -> float:
    """Area of the intersection of convex counter-clockwise quads p and q, each (4, 2)."""
    xs = np.empty(16)
    ys = np.empty(16)
    nx = np.empty(16)
    ny = np.empty(16)
    n = 4
    for i in range(4):
        xs[i] = p[i, 0]
        ys[i] = p[i, 1]
    for e in range(4):
        ax, ay = q[e, 0], q[e, 1]
        bx, by = q[(e + 1) % 4, 0], q[(e + 1) % 4, 1]
        m = 0
        for i in range(n):
            cx, cy = xs[i], ys[i]
            dx, dy = xs[(i + 1) % n], ys[(i + 1) % n]
            sc = _cross(ax, ay, bx, by, cx, cy)
            sd = _cross(ax, ay, bx, by, dx, dy)
            if sc >= 0.0:
                nx[m] = cx
                ny[m] = cy
                m += 1
            if (sc >= 0.0) != (sd >= 0.0):
                t = sc / (sc - sd)
                nx[m] = cx + t * (dx - cx)
                ny[m] = cy + t * (dy - cy)
                m += 1
        n = m
        if n < 3:
            return 0.0
        for i in range(n):
            xs[i] = nx[i]
            ys[i] = ny[i]
    return _polygon_area(xs, ys, n)


@numba.njit(cache=True)
def _hull_area(pts: NDArray[np.float64]) -> float:
    """Area of the convex hull of a few 2D points (K, 2) (monotone chain)."""
    k = pts.shape[0]
    order = np.argsort(pts[:, 0] + 1e-9 * pts[:, 1])
    sp = pts[order]
    hx = np.empty(2 * k)
    hy = np.empty(2 * k)
    m = 0
    for i in range(k):
        while m >= 2 and _cross(hx[m - 2], hy[m - 2], hx[m - 1], hy[m - 1], sp[i, 0], sp[i, 1]) <= 0.0:
            m -= 1
        hx[m] = sp[i, 0]
        hy[m] = sp[i, 1]
        m += 1
    lower = m + 1
    for i in range(k - 2, -1, -1):
        while m >= lower and _cross(hx[m - 2], hy[m - 2], hx[m - 1], hy[m - 1], sp[i, 0], sp[i, 1]) <= 0.0:
            m -= 1
        hx[m] = sp[i, 0]
        hy[m] = sp[i, 1]
        m += 1
    return _polygon_area(hx, hy, m - 1)


@numba.njit(cache=True)
def _pairwise_kernel(
    ca: NDArray[np.float64],
    cb: NDArray[np.float64],
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    mode: int,
) -> NDArray[np.float64]:
    """mode 0: BEV IoU, 1: 3D IoU, 2: 3D GIoU, 3: BEV intersection area."""
    na, nb = ca.shape[0], cb.shape[0]
    out = np.zeros((na, nb))
    both = np.empty((8, 2))
    for i in range(na):
        area_a = a[i, 3] * a[i, 4]
        ra = 0.5 * np.sqrt(a[i, 3] ** 2 + a[i, 4] ** 2)
        za0, za1 = a[i, 2] - 0.5 * a[i, 5], a[i, 2] + 0.5 * a[i, 5]
        for j in range(nb):
            rb = 0.5 * np.sqrt(b[j, 3] ** 2 + b[j, 4] ** 2)
            dx = a[i, 0] - b[j, 0]
            dy = a[i, 1] - b[j, 1]
            far = dx * dx + dy * dy > (ra + rb) ** 2
            inter = 0.0 if far else _quad_intersection_area(ca[i], cb[j])
            area_b = b[j, 3] * b[j, 4]
            if mode == 3:
                out[i, j] = inter
            elif mode == 0:
                u = area_a + area_b - inter
                out[i, j] = inter / u if u > 0.0 else 0.0
            else:
                zb0, zb1 = b[j, 2] - 0.5 * b[j, 5], b[j, 2] + 0.5 * b[j, 5]
                zo = max(0.0, min(za1, zb1) - max(za0, zb0))
                vi = inter * zo
                vu = area_a * a[i, 5] + area_b * b[j, 5] - vi
                iou = vi / vu if vu > 0.0 else 0.0
                if mode == 1:
                    out[i, j] = iou
                else:
                    for k in range(4):
                        both[k, 0] = ca[i, k, 0]
                        both[k, 1] = ca[i, k, 1]
                        both[k + 4, 0] = cb[j, k, 0]
                        both[k + 4, 1] = cb[j, k, 1]
                    hull = _hull_area(both)
                    zh = max(za1, zb1) - min(za0, zb0)
                    vc = hull * zh
                    out[i, j] = iou - (vc - vu) / vc if vc > 0.0 else iou
    return out


def _pairwise(boxes_a: NDArray[np.floating], boxes_b: NDArray[np.floating], mode: int) -> NDArray[np.float64]:
    a = as_boxes(boxes_a) if len(boxes_a) else np.zeros((0, 7))
    b = as_boxes(boxes_b) if len(boxes_b) else np.zeros((0, 7))
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    return _pairwise_kernel(
        np.ascontiguousarray(bev_corners(a)), np.ascontiguousarray(bev_corners(b)), a, b, mode
    )


def bev_iou(boxes_a: NDArray[np.floating], boxes_b: NDArray[np.floating]) -> NDArray[np.float64]:
    """Rotated bird's-eye-view IoU (N, M) of boxes (N, 7) and (M, 7)."""
    return _pairwise(boxes_a, boxes_b, 0)


def iou_3d(boxes_a: NDArray[np.floating], boxes_b: NDArray[np.floating]) -> NDArray[np.float64]:
    """3D IoU (N, M) of yaw-rotated boxes (N, 7) and (M, 7)."""
    return _pairwise(boxes_a, boxes_b, 1)


def giou_3d(boxes_a: NDArray[np.floating], boxes_b: NDArray[np.floating]) -> NDArray[np.float64]:
    """3D generalised IoU (N, M) in [-1, 1]: IoU minus the share of the enclosing volume (BEV convex hull
    of both footprints times the joint z extent) that neither box fills, as AB3DMOT uses."""
    return _pairwise(boxes_a, boxes_b, 2)


def bev_intersection(boxes_a: NDArray[np.floating], boxes_b: NDArray[np.floating]) -> NDArray[np.float64]:
    """Area (N, M) in m^2 of the BEV footprints' intersection."""
    return _pairwise(boxes_a, boxes_b, 3)


def bev_iou_reference(boxes_a: NDArray[np.floating], boxes_b: NDArray[np.floating]) -> NDArray[np.float64]:
    """Plain numpy reference for :func:`bev_iou`: vectorised Sutherland-Hodgman over all pairs."""
    a = as_boxes(boxes_a)
    b = as_boxes(boxes_b)
    inter = _numpy_quad_intersection(bev_corners(a), bev_corners(b))
    area_a = a[:, 3] * a[:, 4]
    area_b = b[:, 3] * b[:, 4]
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def _numpy_quad_intersection(ca: NDArray[np.float64], cb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Intersection areas (N, M) of quads (N, 4, 2) x (M, 4, 2), broadcast over pairs.

    Polygons are kept as fixed-size vertex arrays with a validity mask (at most 8 vertices after
    clipping a quad by four half-planes, padded to 16)."""
    n, m = ca.shape[0], cb.shape[0]
    cap = 16
    poly = np.zeros((n, m, cap, 2))
    poly[:, :, :4] = ca[:, None]
    valid = np.zeros((n, m, cap), dtype=bool)
    valid[:, :, :4] = True
    for e in range(4):
        a0 = cb[:, e][None, :, None, :]
        a1 = cb[:, (e + 1) % 4][None, :, None, :]
        cnt = valid.sum(-1)
        idx = np.arange(cap)
        nxt = (idx[None, None, :] + 1) % np.maximum(cnt[..., None], 1)
        cur = poly
        nb = np.take_along_axis(poly, nxt[..., None].repeat(2, -1), axis=2)
        edge = a1 - a0
        sc = edge[..., 0] * (cur[..., 1] - a0[..., 1]) - edge[..., 1] * (cur[..., 0] - a0[..., 0])
        sd = edge[..., 0] * (nb[..., 1] - a0[..., 1]) - edge[..., 1] * (nb[..., 0] - a0[..., 0])
        keep = valid & (sc >= 0)
        cross = valid & ((sc >= 0) != (sd >= 0))
        t = np.where(cross, sc / np.where(cross, sc - sd, 1.0), 0.0)
        ip = cur + t[..., None] * (nb - cur)
        cand = np.stack([cur, ip], axis=3).reshape(n, m, 2 * cap, 2)
        cmask = np.stack([keep, cross], axis=3).reshape(n, m, 2 * cap)
        order = np.argsort(~cmask, axis=-1, kind="stable")[..., :cap]
        poly = np.take_along_axis(cand, order[..., None].repeat(2, -1), axis=2)
        valid = np.take_along_axis(cmask, order, axis=-1)
    cnt = valid.sum(-1)
    idx = np.arange(cap)
    nxt = (idx[None, None, :] + 1) % np.maximum(cnt[..., None], 1)
    nb = np.take_along_axis(poly, nxt[..., None].repeat(2, -1), axis=2)
    cr = poly[..., 0] * nb[..., 1] - nb[..., 0] * poly[..., 1]
    area = 0.5 * np.abs(np.where(valid, cr, 0.0).sum(-1))
    return np.where(cnt >= 3, area, 0.0)
