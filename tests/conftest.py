"""Shared fixtures: small deterministic strand sets."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.strands import StrandSet


def helix(n: int = 200, *, radius: float = 10.0, pitch: float = 5.0, turns: float = 3.0) -> np.ndarray:
    """Points of a helix about +y: radius (mm), rise per radian ``pitch`` (mm)."""
    t = np.linspace(0, 2 * np.pi * turns, n)
    return np.stack([radius * np.cos(t), pitch * t, radius * np.sin(t)], axis=1)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture
def small_set(rng: np.random.Generator) -> StrandSet:
    """Five strands of different counts (one of them a bare root), with thickness and colour."""
    counts = [7, 1, 30, 2, 12]
    pts = np.cumsum(rng.normal(size=(sum(counts), 3)) * 3.0, axis=0)
    return StrandSet.from_counts(pts, counts, thickness=rng.uniform(0.02, 0.1, sum(counts)),
                                 color=rng.random((sum(counts), 3)))
