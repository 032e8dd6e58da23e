"""Procedural ground-truth hairstyles."""

from __future__ import annotations

import time

import numpy as np
import pytest

from hairfit.strands import StrandSet
from studio.errors import StudioError
from studio.head import Head, default_head
from studio.styles import (
    MAX_LENGTH_MM,
    MIN_LENGTH_MM,
    describe_styles,
    generate_style,
    preview_style_png,
    style_names,
)

N = 1000


@pytest.fixture(scope="module")
def head() -> Head:
    return default_head()


@pytest.fixture(scope="module")
def hair_wisps() -> dict[str, tuple[StrandSet, np.ndarray]]:
    return {name: generate_style(name, n_strands=N, seed=7, with_wisps=True) for name in style_names()}


@pytest.fixture(scope="module")
def hair(hair_wisps: dict[str, tuple[StrandSet, np.ndarray]]) -> dict[str, StrandSet]:
    return {name: sw[0] for name, sw in hair_wisps.items()}


def test_registry_lists_required_styles() -> None:
    names = set(style_names())
    assert {"short_straight", "long_straight", "wavy", "curly", "layered", "ponytail"} <= names
    assert all(text and "\n" not in text for _, text in describe_styles())


@pytest.mark.parametrize("name", ["short_straight", "long_straight", "wavy", "curly", "layered", "ponytail", "braid"])
def test_style_invariants(name: str, hair: dict[str, StrandSet], head: Head) -> None:
    s = hair[name]
    assert s.n_strands == N
    # roots on the scalp (within 1 mm of the surface, above the hairline)
    assert np.abs(head.sdf(s.roots)).max() < 1.0
    assert head.is_scalp(s.roots, max_distance_mm=1.0).all()
    # no point inside the head
    assert head.sdf(s.points).min() > -0.01
    lengths = s.lengths()
    assert lengths.min() >= MIN_LENGTH_MM and lengths.max() <= MAX_LENGTH_MM, (lengths.min(), lengths.max())
    assert np.isfinite(s.points).all()
    # strands leave the scalp outward
    first = s.points[s.offsets[:-1] + 1] - s.roots
    assert (np.einsum("ij,ij->i", first, head.normals(s.roots)) > -0.2).mean() > 0.99


def test_deterministic_by_seed() -> None:
    a = generate_style("wavy", n_strands=400, seed=3)
    b = generate_style("wavy", n_strands=400, seed=3)
    c = generate_style("wavy", n_strands=400, seed=4)
    assert a.equals(b)
    assert not np.allclose(a.roots, c.roots)


def _mean_curvature(s: StrandSet) -> float:
    k = s.curvature()
    return float(np.median(k[k > 0]))


def test_styles_are_distinct(hair: dict[str, StrandSet]) -> None:
    curv = {n: _mean_curvature(s) for n, s in hair.items()}
    mean_len = {n: float(s.lengths().mean()) for n, s in hair.items()}
    assert curv["curly"] > 5 * curv["long_straight"]
    assert curv["curly"] > 5 * curv["short_straight"]
    assert curv["wavy"] > 1.5 * curv["long_straight"]
    assert curv["curly"] > 1.5 * curv["wavy"]
    assert mean_len["short_straight"] < 160 < mean_len["long_straight"]
    # layered: a wide spread of lengths, short at the crown, long low on the head
    lay = hair["layered"]
    ln = lay.lengths()
    assert np.ptp(ln) > 250
    assert np.corrcoef(lay.roots[:, 1], ln)[0, 1] < -0.5
    # ponytail: strands pass through a small bundle at the tie, then hang below it
    pony = hair["ponytail"]
    tie = np.array([0.0, 30.0, -112.0])
    dist = np.linalg.norm(pony.points - tie, axis=1)
    closest = np.minimum.reduceat(dist, pony.offsets[:-1])
    assert np.percentile(closest, 95) < 20
    assert np.median(pony.tips[:, 1]) < -80
    # straight hair hangs: long-hair tips far below their roots
    assert np.median(hair["long_straight"].tips[:, 1]) < -150


def _at_arclength(s: StrandSet, at_mm: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``(R, 3)`` point of strands ``rows`` at arc lengths ``at_mm`` (strands have uniform spacing)."""
    n = int(s.counts[0])
    f = at_mm / s.lengths()[rows] * (n - 1)
    i = np.minimum(f.astype(np.int64), n - 2)
    w = (f - i)[:, None]
    p = s.points.reshape(s.n_strands, n, 3).astype(np.float64)
    return p[rows, i] * (1 - w) + p[rows, i + 1] * w


@pytest.mark.parametrize("name", ["curly", "long_straight"])
def test_wisps_clump_toward_their_guide(name: str, hair_wisps: dict[str, tuple[StrandSet, np.ndarray]]) -> None:
    s, wisp = hair_wisps[name]
    assert wisp.shape == (N,) and wisp.max() < N // 20
    guide_of = wisp  # the guide of wisp g is strand g
    followers = np.flatnonzero(np.arange(N) != guide_of)
    root_spread = np.linalg.norm(s.roots[followers] - s.roots[guide_of[followers]], axis=1)
    g = guide_of[followers]
    lengths = s.lengths()
    at = 0.9 * np.minimum(lengths[followers], lengths[g])
    tip_spread = np.linalg.norm(_at_arclength(s, at, followers) - _at_arclength(s, at, g), axis=1)
    # members of a wisp stay together down to the tip: their spread stays near the root spread and far
    # below the distance between unrelated strands
    other = np.random.default_rng(0).permutation(followers)
    random_spread = np.linalg.norm(_at_arclength(s, at, followers) - _at_arclength(s, at, other), axis=1)
    assert np.median(tip_spread) < 1.5 * np.median(root_spread)
    assert np.median(tip_spread) < 0.25 * np.median(random_spread)


def test_bad_requests() -> None:
    with pytest.raises(StudioError, match="unknown hairstyle"):
        generate_style("mohawk", n_strands=10)
    with pytest.raises(StudioError):
        generate_style("curly", n_strands=0)
    with pytest.raises(StudioError):
        generate_style("curly", n_strands=10, points=2)


def test_preview_png(tmp_path, hair: dict[str, StrandSet]) -> None:
    import cv2

    path = preview_style_png(hair["ponytail"], None, tmp_path / "p.png", max_strands=300)
    img = cv2.imread(str(path))
    assert img is not None and img.shape[1] > 2 * img.shape[0]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["long_straight", "curly", "ponytail"])
def test_30k_strands_in_a_few_seconds(name: str) -> None:
    generate_style(name, n_strands=500, seed=0)  # warm caches
    t = time.perf_counter()
    s = generate_style(name, n_strands=30_000, seed=0)
    assert s.n_strands == 30_000
    assert time.perf_counter() - t < 30.0  # ~3-6 s on an idle 2-core machine
