"""Compiled (numba) kernels of strand synthesis (:mod:`hairfit.synthesis`).

Nothing here is public API; :mod:`hairfit.synthesis` documents the method. Arrays are float64 mm.

**Eq. 7.** :func:`gap_solve` places an unmatched run of example samples: the chain (the run, extended by
its fixed ends) minimizes ``Σ |(p_i − p_{i+1}) − (p̃_i − p̃_{i+1})|² + α Σ |p_{i−1} − 2 p_i + p_{i+1}|²``.
Its normal matrix ``D1ᵀD1 + α D2ᵀD2`` is pentadiagonal and positive definite once an end is fixed, so
it is built as a band and solved by a banded Cholesky factorization in O(n) — the same linear system
:func:`hairfit.synthesis.solve_gap` used to hand to a general sparse solver, equal to rounding.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def gap_solve(pref: np.ndarray, first_known: bool, last_known: bool, before: np.ndarray, after: np.ndarray,
              alpha: float) -> np.ndarray:
    """The unknown samples of the chain ``pref (m, 3)`` (reference positions, the fixed ends included)
    under Eq. 7: ``(m − first_known − last_known, 3)``; ``before`` / ``after`` (3,) are the positions of
    the fixed first / last chain sample where ``first_known`` / ``last_known``. Needs at least one end
    fixed."""
    m = pref.shape[0]
    # band of K = D1^T D1 + alpha D2^T D2 over the whole chain: k0 diagonal, k1 / k2 first / second upper
    k0 = np.zeros(m)
    k1 = np.zeros(m)
    k2 = np.zeros(m)
    g = np.zeros((m, 3))  # D1^T D1 pref (D2 rows have a zero right-hand side)
    for i in range(m - 1):  # rows p_i - p_{i+1} = pref_i - pref_{i+1}
        k0[i] += 1.0
        k0[i + 1] += 1.0
        k1[i] -= 1.0
        for d in range(3):
            r = pref[i, d] - pref[i + 1, d]
            g[i, d] += r
            g[i + 1, d] -= r
    if m >= 3 and alpha > 0:
        for i in range(m - 2):  # rows sqrt(alpha) (p_i - 2 p_{i+1} + p_{i+2}) = 0
            k0[i] += alpha
            k0[i + 1] += 4.0 * alpha
            k0[i + 2] += alpha
            k1[i] -= 2.0 * alpha
            k1[i + 1] -= 2.0 * alpha
            k2[i] += alpha
    lo = 1 if first_known else 0
    hi = m - 1 if last_known else m
    n = hi - lo
    # right-hand side of the unknowns: g minus the known columns' share
    b = np.empty((n, 3))
    for j in range(n):
        for d in range(3):
            b[j, d] = g[lo + j, d]
    if first_known:
        for d in range(3):
            if n >= 1:
                b[0, d] -= k1[0] * before[d]
            if n >= 2:
                b[1, d] -= k2[0] * before[d]
    if last_known:
        for d in range(3):
            if n >= 1:
                b[n - 1, d] -= k1[m - 2] * after[d]
            if n >= 2:
                b[n - 2, d] -= k2[m - 3] * after[d]
    # banded Cholesky K_uu = L L^T, L lower with bandwidth 2 (l0 diagonal, l1 / l2 the sub-diagonals)
    l0 = np.zeros(n)
    l1 = np.zeros(n)
    l2 = np.zeros(n)
    for j in range(n):
        a0 = k0[lo + j]
        if j >= 1:
            a1 = k1[lo + j - 1]  # K[j, j-1]
            if j >= 2:
                l2[j] = k2[lo + j - 2] / l0[j - 2]  # K[j, j-2] / L[j-2, j-2]
                a1 -= l2[j] * l1[j - 1]
            l1[j] = a1 / l0[j - 1]
            a0 -= l1[j] * l1[j]
        a0 -= l2[j] * l2[j]
        l0[j] = np.sqrt(a0)
    x = np.empty((n, 3))
    for d in range(3):
        for j in range(n):  # L y = b
            y = b[j, d]
            if j >= 1:
                y -= l1[j] * x[j - 1, d]
            if j >= 2:
                y -= l2[j] * x[j - 2, d]
            x[j, d] = y / l0[j]
        for j in range(n - 1, -1, -1):  # L^T x = y
            y = x[j, d]
            if j + 1 < n:
                y -= l1[j + 1] * x[j + 1, d]
            if j + 2 < n:
                y -= l2[j + 2] * x[j + 2, d]
            x[j, d] = y / l0[j]
    return x


@nb.njit(cache=True, nogil=True)
def transport_normals(tangents: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """``(n, 3)`` parallel-transported unit normals along unit ``tangents (n, 3)``, starting from the unit
    ``u0 (3,)`` (normal to the first tangent): each step removes the normal's component along the next
    tangent and renormalizes; where that leaves (almost) nothing the previous normal is kept."""
    n = tangents.shape[0]
    out = np.empty((n, 3))
    ux, uy, uz = u0[0], u0[1], u0[2]
    if n:
        out[0, 0], out[0, 1], out[0, 2] = ux, uy, uz
    for i in range(1, n):
        tx, ty, tz = tangents[i, 0], tangents[i, 1], tangents[i, 2]
        dot = ux * tx + uy * ty + uz * tz
        vx, vy, vz = ux - dot * tx, uy - dot * ty, uz - dot * tz
        norm = np.sqrt(vx * vx + vy * vy + vz * vz)
        if norm > 1e-9:
            ux, uy, uz = vx / norm, vy / norm, vz / norm
        else:
            ux, uy, uz = out[i - 1, 0], out[i - 1, 1], out[i - 1, 2]
        out[i, 0], out[i, 1], out[i, 2] = ux, uy, uz
    return out
