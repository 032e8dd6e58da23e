"""Dense uniform grids over point sets: the bucketing the compiled neighbour searches share.

Cell ``(i, j, k)`` of a grid with ``dims`` has the linear index ``(i * dims[1] + j) * dims[2] + k``, and owns
the points ``order[starts[c]:starts[c + 1]]``; so a run of cells along z is one contiguous range of sorted
points, which is what lets the numba kernels of :mod:`hairfit.cover` and :mod:`hairfit._fit_kernels` scan a
neighbourhood as a few contiguous slices. The grid has one empty cell of margin on every side, and its cell
grows beyond the requested size when the cells inside that margin would number more than ``max_cells``
(memory bound).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from hairfit.errors import ParameterError

__all__ = ["CellIndex", "cell_index", "cell_span"]


@dataclass(frozen=True, eq=False)
class CellIndex:
    """Points bucketed by cell: ``order (P,)`` int64 (sorted position -> input index), ``starts (C + 1,)`` int64,
    ``origin (3,)`` mm, ``dims (3,)`` int64, ``cell`` mm."""

    order: np.ndarray
    starts: np.ndarray
    origin: np.ndarray
    dims: np.ndarray
    cell: float

    def rank(self) -> np.ndarray:
        """``(P,)`` int64: the sorted position of each input point (the inverse of ``order``)."""
        r = np.empty_like(self.order)
        r[self.order] = np.arange(self.order.size)
        return r


def cell_index(points: np.ndarray, cell: float, *, max_cells: int) -> CellIndex:
    """Bucket ``points (P, 3)`` (mm) into cells of at least ``cell`` mm (see the module docstring)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        raise ParameterError("a cell index needs at least one point")
    if not (np.isfinite(cell) and cell > 0) or max_cells < 1:
        raise ParameterError(f"a cell index needs cell > 0 mm and max_cells >= 1, got {cell} and {max_cells}")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = hi - lo + 2 * cell
    cell = max(float(cell), float(np.prod(extent) / max_cells) ** (1 / 3) * 1.01)
    origin = lo - cell
    dims = np.floor((hi - origin) / cell).astype(np.int64) + 2
    ijk = np.floor((pts - origin) / cell).astype(np.int64)
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.argsort(key, kind="stable")
    starts = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    np.cumsum(np.bincount(key, minlength=starts.size - 1), out=starts[1:])
    return CellIndex(order, starts, origin, dims, float(cell))


@nb.njit(cache=True, nogil=True)
def cell_span(x: float, origin: float, cell: float, radius: float, dim: int) -> tuple[int, int]:
    """Cells ``[lo, hi)`` along one axis that a ball of ``radius`` about ``x`` overlaps, ``0 <= lo <= hi <= dim``
    (an empty range for a ball outside the grid, whatever ``x``; the kernels' neighbour scans call it per axis)."""
    f_lo = np.floor((x - radius - origin) / cell)
    f_hi = np.floor((x + radius - origin) / cell) + 1.0
    if not (f_lo < dim and f_hi > 0):  # also catches NaN
        return 0, 0
    return max(int(f_lo), 0), min(int(f_hi), dim)
