"""Compiled (numba) kernels behind the strand-set operations that walk every point.

Each kernel takes flat arrays plus offsets and loops strand by strand in machine code; results are
identical to the vectorized definitions in :mod:`hairfit.strands` (tested there).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def resample_kernel(values: np.ndarray, offsets: np.ndarray, s_local: np.ndarray, new_offsets: np.ndarray) -> np.ndarray:
    """Linear resampling of per-point ``values (P, C)`` at evenly spaced arc lengths.

    Strand ``i`` (points ``offsets[i]:offsets[i+1]`` with root-relative arc length ``s_local``) gets
    ``new_offsets[i+1] - new_offsets[i]`` samples from ``s = 0`` to its length, ends kept exactly.
    """
    n_strands = offsets.size - 1
    c = values.shape[1]
    out = np.empty((new_offsets[-1], c), dtype=np.float64)
    for i in range(n_strands):
        a, b = offsets[i], offsets[i + 1]
        o0, o1 = new_offsets[i], new_offsets[i + 1]
        m = o1 - o0
        length = s_local[b - 1]
        j = a
        for k in range(m):
            if k == m - 1:
                for d in range(c):
                    out[o0 + k, d] = values[b - 1, d]
                continue
            target = length * k / (m - 1)
            while j < b - 2 and s_local[j + 1] <= target:
                j += 1
            if b - a == 1:
                for d in range(c):
                    out[o0 + k, d] = values[a, d]
                continue
            span = s_local[j + 1] - s_local[j]
            w = (target - s_local[j]) / span if span > 0 else 0.0
            if w < 0.0:
                w = 0.0
            elif w > 1.0:
                w = 1.0
            for d in range(c):
                out[o0 + k, d] = values[j, d] * (1.0 - w) + values[j + 1, d] * w
    return out


@nb.njit(cache=True, nogil=True)
def tangents_kernel(points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Unit central-difference tangents (one-sided at the ends, zero for one-point strands)."""
    out = np.zeros(points.shape, dtype=np.float32)
    for i in range(offsets.size - 1):
        a, b = offsets[i], offsets[i + 1]
        for p in range(a, b):
            nxt = p + 1 if p + 1 < b else p
            prv = p - 1 if p - 1 >= a else p
            x = np.float64(points[nxt, 0]) - points[prv, 0]
            y = np.float64(points[nxt, 1]) - points[prv, 1]
            z = np.float64(points[nxt, 2]) - points[prv, 2]
            n = np.sqrt(x * x + y * y + z * z)
            if n > 0:
                out[p, 0] = x / n
                out[p, 1] = y / n
                out[p, 2] = z / n
    return out


@nb.njit(cache=True, nogil=True)
def arclength_kernel(points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Root-relative arc length of every point, float64 mm."""
    out = np.zeros(points.shape[0], dtype=np.float64)
    for i in range(offsets.size - 1):
        a, b = offsets[i], offsets[i + 1]
        acc = 0.0
        for p in range(a + 1, b):
            x = np.float64(points[p, 0]) - points[p - 1, 0]
            y = np.float64(points[p, 1]) - points[p - 1, 1]
            z = np.float64(points[p, 2]) - points[p - 1, 2]
            acc += np.sqrt(x * x + y * y + z * z)
            out[p] = acc
    return out
