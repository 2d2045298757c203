"""The latent normals behind simulated errors and scores: per component the sum of a slow and a fast AR(1)
process, the components' innovations correlated so that each component keeps its own fitted memory and the
components of one frame have the fitted correlation.

Component j (of D) with memory ``(w_j, rs_j, rf_j)`` is ``z_j = sqrt(w_j) S_j + sqrt(1 - w_j) F_j`` with
``S_j(t) = rs_j S_j(t - 1) + sqrt(1 - rs_j^2) a_j(t)`` and F likewise, the innovations a(t) of the slow
processes (and those of the fast ones) normal with correlation R across components. Each z_j is a unit
normal with lag-k correlation ``w_j rs_j^k + (1 - w_j) rf_j^k`` whatever R is, and two components of one
frame have the correlation ``R_jl h_jl``, ``h_jl = sqrt(w_j w_l) k(rs_j, rs_l) + sqrt((1 - w_j)(1 - w_l))
k(rf_j, rf_l)`` with ``k(a, b) = sqrt((1 - a^2)(1 - b^2)) / (1 - a b)`` (the stationary correlation of two
AR(1) processes driven by one innovation); :func:`innovation_correlation` picks R = C / h for a wanted
correlation C. Mixing independent processes afterwards instead (z = L x, L the Cholesky factor of C) would
give every component a blend of all the components' memories: PointRCNN's car width error, the most
persistent, drawn that way on the real detections' rows (three seeds) kept a lag-1 correlation of 0.82-0.83
instead of its fitted 0.88, and 0.64-0.67 instead of 0.77 after 20 frames (0.85-0.86 and 0.70-0.71 with
the innovations correlated; the common scale of the copula takes a little more).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def _ar_coupling(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """k(a_j, a_l) (D, D) of AR(1) coefficients a (D,) (module docstring)."""
    s = np.sqrt(1.0 - a**2)
    return np.outer(s, s) / np.maximum(1.0 - np.outer(a, a), 1e-12)


def nearest_correlation(c: NDArray[np.float64], floor: float = 1e-3) -> NDArray[np.float64]:
    """The symmetric matrix c (D, D) with its eigenvalues clipped at ``floor`` and rescaled to a unit
    diagonal: a positive definite correlation matrix (c itself when it is one already)."""
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    out = (v * np.clip(w, floor, None)) @ v.T
    d = np.sqrt(np.diag(out))
    return out / np.outer(d, d)


def innovation_correlation(corr: NDArray[np.float64], memory: NDArray[np.float64]) -> NDArray[np.float64]:
    """The innovations' correlation R (D, D) that gives the components of one frame the correlation
    ``corr`` (D, D) for memories (D, 3) (module docstring). Where C / h is no correlation matrix (components
    whose memories share little, such as a slow one and a memoryless one) the nearest positive definite one
    is taken and those components come out less correlated than wanted; pairs with h = 0 (a purely slow and
    a purely fast component) get none."""
    m = np.asarray(memory, dtype=np.float64).reshape(-1, 3)
    w = m[:, 0]
    h = np.outer(np.sqrt(w), np.sqrt(w)) * _ar_coupling(m[:, 1])
    h += np.outer(np.sqrt(1.0 - w), np.sqrt(1.0 - w)) * _ar_coupling(m[:, 2])
    c = np.asarray(corr, dtype=np.float64)
    return nearest_correlation(np.divide(c, h, out=np.zeros_like(c), where=h > 1e-9))


class Latent:
    """Latent standard normals (..., D) with memories ``(w, rho_slow, rho_fast)`` (D, 3) and, when ``mix``
    (D, D) is given, innovations with that correlation (:func:`innovation_correlation`); stepped once a
    frame, each step (and the stationary start) taking independent normals (2, ..., D)."""

    def __init__(
        self, memory: NDArray[np.float64], eps: NDArray[np.float64], mix: NDArray[np.float64] | None = None
    ) -> None:
        m = np.atleast_2d(memory)
        self.w, self.rs, self.rf = m[:, 0], m[:, 1], m[:, 2]
        if mix is None:
            self._a = None
            self.slow, self.fast = eps[0].copy(), eps[1].copy()
        else:
            r = np.asarray(mix, dtype=np.float64)
            self._a = np.linalg.cholesky(r)
            start_s = np.linalg.cholesky(r * _ar_coupling(self.rs))
            start_f = np.linalg.cholesky(r * _ar_coupling(self.rf))
            self.slow, self.fast = eps[0] @ start_s.T, eps[1] @ start_f.T

    def step(self, eps: NDArray[np.float64]) -> None:
        a_s, a_f = (eps[0], eps[1]) if self._a is None else (eps[0] @ self._a.T, eps[1] @ self._a.T)
        self.slow = self.rs * self.slow + np.sqrt(1 - self.rs**2) * a_s
        self.fast = self.rf * self.fast + np.sqrt(1 - self.rf**2) * a_f

    @property
    def value(self) -> NDArray[np.float64]:
        return np.sqrt(self.w) * self.slow + np.sqrt(1 - self.w) * self.fast
