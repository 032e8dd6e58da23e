"""The shared cell index: every point sits in the cell its coordinates name, and cells own contiguous ranges."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.errors import ParameterError
from hairfit.grid import cell_index


def test_points_land_in_their_cells_and_the_cell_grows_to_respect_the_bound() -> None:
    pts = np.random.default_rng(0).uniform(-100, 100, size=(5000, 3))
    idx = cell_index(pts, 7.0, max_cells=10**6)
    assert idx.cell == 7.0 and idx.starts[-1] == len(pts) and np.all(np.diff(idx.starts) >= 0)
    ijk = np.floor((pts[idx.order] - idx.origin) / idx.cell).astype(np.int64)
    assert np.all(ijk >= 1) and np.all(ijk < idx.dims - 1)  # one empty cell of margin on every side
    key = (ijk[:, 0] * idx.dims[1] + ijk[:, 1]) * idx.dims[2] + ijk[:, 2]
    owner = np.searchsorted(idx.starts, np.arange(len(pts)), side="right") - 1
    assert np.array_equal(key, owner)
    assert np.array_equal(idx.order[idx.rank()], np.arange(len(pts)))
    coarse = cell_index(pts, 1.0, max_cells=1000)
    assert coarse.cell > 1.0 and int(np.prod(coarse.dims - 2)) <= 1000  # the bound is on the cells inside the margin


def test_bad_input_is_refused() -> None:
    with pytest.raises(ParameterError, match="at least one point"):
        cell_index(np.zeros((0, 3)), 1.0, max_cells=10)
    with pytest.raises(ParameterError, match="cell > 0"):
        cell_index(np.zeros((3, 3)), 0.0, max_cells=10)
