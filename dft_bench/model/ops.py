"""Point-cloud operators in torch (CPU or CUDA): farthest point sampling (a numba kernel on the CPU),
k nearest neighbours and inverse-distance interpolation."""

from __future__ import annotations

from collections.abc import Callable

import numba
import numpy as np
import torch
from llvmlite import ir
from numba import types
from numba.core.typing.templates import Signature
from numba.extending import intrinsic
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from torch import Tensor

_KNN_CHUNK_ELEMENTS = 1 << 22  # distance-matrix entries per chunk (16 MB of float32)
#: On the CPU, a k-d tree finds the neighbours when query x reference pairs reach this many (the dense
#: interpolation of a whole scan: 127k points x 1024 key points, 6x faster than the chunked brute force).
_KD_TREE_MIN_PAIRS = 1 << 24


@intrinsic
def _fma(
    typingctx: object, a: types.Type, b: types.Type, c: types.Type
) -> tuple[Signature, Callable[..., ir.Value]] | None:
    """``a * b + c`` rounded once, for three floats of one type (LLVM's ``llvm.fma``: exactly rounded on
    every CPU, a single instruction where the CPU has FMA)."""
    if not (isinstance(a, types.Float) and a == b == c):
        return None

    def codegen(context: object, builder: ir.IRBuilder, sig: Signature, args: list[ir.Value]) -> ir.Value:
        return builder.fma(*args)

    return a(a, b, c), codegen


@numba.njit(cache=True, nogil=True)
def _fps_kernel(xyz: NDArray[np.float32], m: int) -> NDArray[np.int64]:
    """Indices (m,) of FPS over ``xyz`` (N, 3) float32, N >= 1: the arithmetic of :func:`_fps_torch` step
    for step (see :func:`farthest_point_sample`), NaN included."""
    n = xyz.shape[0]
    count = min(m, n)
    x, y, z = xyz[:, 0].copy(), xyz[:, 1].copy(), xyz[:, 2].copy()
    dist = np.full(n, np.inf, dtype=np.float32)
    # the distances are >= +0 or NaN: as int32 bit patterns the non-negative floats keep their order, and
    # an integer maximum vectorises where a float one does not
    bits = dist.view(np.int32)
    idx = np.zeros(m, dtype=np.int64)
    last = 0
    for i in range(1, count):
        cx, cy, cz = x[last], y[last], z[last]
        nan = False
        for j in range(n):
            dx, dy, dz = x[j] - cx, y[j] - cy, z[j] - cz
            d = _fma(dz, dz, _fma(dy, dy, dx * dx))
            cur = dist[j]
            cur = d if (d < cur or d != d) else cur  # torch.minimum: a NaN wins
            dist[j] = cur
            nan |= cur != cur
        if nan:  # torch.argmax: the first NaN
            for j in range(n):
                if dist[j] != dist[j]:
                    last = j
                    break
        else:  # torch.argmax: the first maximum
            top = bits[0]
            for j in range(n):
                top = bits[j] if bits[j] > top else top
            for j in range(n):
                if bits[j] == top:
                    last = j
                    break
        idx[i] = last
    for i in range(count, m):
        idx[i] = idx[i % count]
    return idx


@torch.no_grad()
def farthest_point_sample(xyz: Tensor, m: int) -> Tensor:
    """Indices (m,) int64 of ``m`` points of ``xyz`` (N, 3) by farthest point sampling.

    Starts at index 0; each next point is the one farthest from those chosen so far (ties to the lowest
    index, as ``argmax``). With N < m the FPS order of all N points repeats cyclically.

    The squared distance is ``fma(dz, dz, fma(dy, dy, dx * dx))``: torch's vectorised ``addcmul_`` in
    :func:`_fps_torch` rounds ``d + t * t`` once (an FMA) on AVX2 and AVX512 CPUs, and rounding the
    product and the sum apart picks other points (about 1 such sum in 6 differs in its last bit). Float32
    CPU tensors run :func:`_fps_kernel`: the indices of :func:`_fps_torch` on those CPUs, and the same on
    every CPU. Other devices and dtypes run the torch loop (which rounds apart under
    ``ATEN_CPU_CAPABILITY=default``).
    """
    if xyz.shape[0] == 0:
        raise ValueError("farthest point sampling of an empty point set")
    if xyz.device.type == "cpu" and xyz.dtype == torch.float32:
        return torch.from_numpy(_fps_kernel(xyz.detach().contiguous().numpy(), m))
    return _fps_torch(xyz, m)


@torch.no_grad()
def _fps_torch(xyz: Tensor, m: int) -> Tensor:
    """:func:`farthest_point_sample` (N >= 1) as a loop of torch ops, for any device and dtype."""
    n = xyz.shape[0]
    count = min(m, n)
    idx = torch.zeros(count, dtype=torch.long, device=xyz.device)
    dist = torch.full((n,), float("inf"), dtype=xyz.dtype, device=xyz.device)
    # per-axis in-place updates: a handful of fused kernels per iteration instead of temporaries
    axes = [xyz[:, a].contiguous() for a in range(3)]
    d, tmp = torch.empty_like(dist), torch.empty_like(dist)
    last = 0
    for i in range(1, count):
        c = xyz[last]
        torch.sub(axes[0], c[0], out=d)
        d.mul_(d)
        for a in (1, 2):
            torch.sub(axes[a], c[a], out=tmp)
            d.addcmul_(tmp, tmp)
        torch.minimum(dist, d, out=dist)
        last = int(torch.argmax(dist))
        idx[i] = last
    if count < m:
        idx = idx[torch.arange(m, device=xyz.device) % count]
    return idx


@torch.no_grad()
def above_ground(xyz: Tensor, cell: float, height: float) -> Tensor:
    """(N,) bool: the points of ``xyz`` (N, 3) more than ``height`` above the lowest point of their BEV
    cell (``cell`` x ``cell`` m squares of x, y)."""
    ij = torch.floor(xyz[:, :2] / cell).long()
    ij = ij - ij.min(dim=0).values
    key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    low = torch.full((int(key.max()) + 1,), float("inf"), dtype=xyz.dtype, device=xyz.device)
    low = low.scatter_reduce(0, key, xyz[:, 2], reduce="amin")
    return xyz[:, 2] > low[key] + height


def knn(query: Tensor, ref: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """The k nearest points of ``ref`` (N, 3) for every point of ``query`` (M, 3).

    Returns (distances (M, k) Euclidean, ascending; indices (M, k) int64 into ref). Needs N >= k.
    The distance matrix is built in chunks of query rows to bound memory; large CPU queries use a k-d
    tree instead (exact as well; only the order of equidistant neighbours may differ). No gradient flows
    through the indices; the distances are recomputed from the inputs, so they are differentiable.
    """
    n = ref.shape[0]
    if n < k:
        raise ValueError(f"knn needs at least k={k} reference points, got {n}")
    if query.device.type == "cpu" and query.shape[0] * n >= _KD_TREE_MIN_PAIRS:
        idx = _tree_knn(query, ref, k)
    else:
        idx = _brute_knn(query, ref, k)
    dist = (query[:, None, :] - ref[idx]).pow(2).sum(-1).clamp_min(1e-20).sqrt()
    return dist, idx


@torch.no_grad()
def _brute_knn(query: Tensor, ref: Tensor, k: int) -> Tensor:
    chunk = max(1, _KNN_CHUNK_ELEMENTS // max(ref.shape[0], 1))
    parts = []
    for start in range(0, query.shape[0], chunk):
        d2 = torch.cdist(query[start : start + chunk], ref).pow(2)
        parts.append(torch.topk(d2, k, dim=1, largest=False, sorted=True).indices)
    return torch.cat(parts) if parts else torch.zeros((0, k), dtype=torch.long, device=query.device)


@torch.no_grad()
def _tree_knn(query: Tensor, ref: Tensor, k: int) -> Tensor:
    tree = cKDTree(ref.detach().cpu().numpy().astype(np.float64))
    _, idx = tree.query(query.detach().cpu().numpy().astype(np.float64), k=k, workers=torch.get_num_threads())
    return torch.from_numpy(np.asarray(idx, dtype=np.int64).reshape(query.shape[0], k))


def interpolate(query: Tensor, ref: Tensor, ref_values: Tensor, k: int = 3, eps: float = 1e-8) -> Tensor:
    """Inverse-distance interpolation of ``ref_values`` (N, C) at ``ref`` (N, 3) to ``query`` (M, 3)
    over the k nearest reference points: weights ``1 / (d + eps)`` normalised to sum 1. Returns (M, C)."""
    k = min(k, ref.shape[0])
    dist, idx = knn(query, ref, k)
    w = 1.0 / (dist + eps)
    w = w / w.sum(dim=1, keepdim=True)
    return (w[..., None] * ref_values[idx]).sum(dim=1)
