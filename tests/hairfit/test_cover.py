"""Cover strands grown through clouds sampled from known smooth strands (hairfit.cover)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hairfit.cloud import OrientedCloud
from hairfit.cover import CoverConfig, coverage, grow_cover_passes, grow_cover_strands, orient_strands
from hairfit.errors import CoverError, HairfitError
from hairfit.head import scalp_mesh
from hairfit.metrics import evaluate
from hairfit.strands import StrandSet


def wavy_strands(
    *,
    grid: int = 5,
    spacing: float = 8.0,
    length: float = 80.0,
    amplitude: float = 5.0,
    wavelength: float = 60.0,
    top: float = 100.0,
) -> StrandSet:
    """``grid²`` parallel wavy strands (curvature radius ~18 mm) hanging down from ``y = top``, 8 mm apart."""
    s = np.arange(0.0, length + 1e-9, 0.25)
    w = 2 * np.pi / wavelength
    strands = []
    for i in range(grid):
        for j in range(grid):
            x0, z0 = (i - grid // 2) * spacing, (j - grid // 2) * spacing
            strands.append(np.column_stack([x0 + amplitude * np.sin(w * s), top - s, z0 + amplitude * np.cos(w * s)]))
    return StrandSet.from_list(strands)


def sample_cloud(
    truth: StrandSet, rng: np.random.Generator, *, density: float = 4.0, pos_noise: float = 0.15, angle_noise: float = 0.03
) -> OrientedCloud:
    """Points along ``truth`` (``density`` per mm) with position / orientation noise; random signs."""
    tangents = truth.tangents().astype(np.float64)
    n = int(truth.lengths().sum() * density)
    pick = rng.integers(0, truth.n_points, n)
    p = truth.points[pick] + rng.normal(scale=pos_noise, size=(n, 3))
    o = (tangents[pick] + rng.normal(scale=angle_noise, size=(n, 3))) * rng.choice([-1.0, 1.0], size=(n, 1))
    return OrientedCloud(p, o, rng.uniform(0.6, 1.0, n).astype(np.float32))


def outliers(n: int, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray) -> OrientedCloud:
    """Scattered points in a box with random orientations."""
    return OrientedCloud(rng.uniform(lo, hi, size=(n, 3)), rng.normal(size=(n, 3)), rng.uniform(0, 1, n).astype(np.float32))


def surface_outliers(rng: np.random.Generator, *, spacing: float = 0.7) -> OrientedCloud:
    """A dense 'face' surface patch (a plane beside the hair) with random orientations."""
    u = np.arange(-30.0, 30.0, spacing)
    x, y = np.meshgrid(u, u + 60.0)
    p = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 40.0)]) + rng.normal(scale=0.3, size=(x.size, 3))
    return OrientedCloud(p, rng.normal(size=p.shape), rng.uniform(0, 1, len(p)).astype(np.float32))


@pytest.fixture(scope="module")
def truth() -> StrandSet:
    return wavy_strands()


@pytest.fixture(scope="module")
def clean(truth: StrandSet) -> OrientedCloud:
    return sample_cloud(truth, np.random.default_rng(7))


@pytest.fixture(scope="module")
def noisy(truth: StrandSet, clean: OrientedCloud) -> OrientedCloud:
    rng = np.random.default_rng(8)
    lo, hi = clean.points.min(axis=0) - 20, clean.points.max(axis=0) + 20
    return OrientedCloud.concatenate([clean, outliers(len(clean), rng, lo, hi)])  # 50 % scattered outliers


def _distance_and_angle(strands: StrandSet, truth: StrandSet) -> tuple[np.ndarray, np.ndarray]:
    dense = truth.resample(spacing=0.2)
    d, i = cKDTree(dense.points).query(strands.points)
    cos = np.abs(np.einsum("ij,ij->i", dense.tangents()[i], strands.tangents()))
    return d, np.degrees(np.arccos(np.clip(cos, 0, 1)))


def _steps_never_reverse(strands: StrandSet) -> bool:
    seg = np.diff(strands.points.astype(np.float64), axis=0)
    keep = strands._segment_mask()
    # consecutive segments of the same strand: drop the pairs that straddle a strand boundary
    pair_ok = keep[:-1] & keep[1:]
    dots = np.einsum("ij,ij->i", seg[:-1], seg[1:])[pair_ok]
    return bool((dots > 0).all())


def test_clean_cloud_follows_the_truth(truth: StrandSet, clean: OrientedCloud) -> None:
    result = grow_cover_strands(clean, config=CoverConfig(seed=1))
    s = result.strands
    assert s.n_strands >= truth.n_strands // 2
    assert result.coverage >= 0.9
    d, ang = _distance_and_angle(s, truth)
    assert np.percentile(d, 95) < 1.0 and np.median(d) < 0.4
    assert d.max() < 2.5  # tips may run on a little past the cloud's end
    assert np.median(ang) < 3.0 and np.percentile(ang, 95) < 8.0
    assert (s.lengths() >= CoverConfig().min_length).all()
    metrics = evaluate(s, truth)
    assert metrics["precision@3mm/30deg"] > 0.97 and metrics["recall@3mm/30deg"] > 0.9
    assert _steps_never_reverse(s)
    # fixed step (the centring nudge adds at most half a step sideways)
    seg = s.segment_lengths()
    assert seg.min() >= 0.99 * CoverConfig().step and seg.max() <= 1.12 * CoverConfig().step


def test_outliers_give_no_strands_of_their_own(truth: StrandSet, clean: OrientedCloud, noisy: OrientedCloud) -> None:
    rng = np.random.default_rng(9)
    cloud = OrientedCloud.concatenate([noisy, surface_outliers(rng)])
    result = grow_cover_strands(cloud, config=CoverConfig(seed=2))
    n_in = len(clean)
    assert result.covered[:n_in].mean() >= 0.85
    d, _ = _distance_and_angle(result.strands, truth)
    per_strand = np.split(d, result.strands.offsets[1:-1])
    far = np.array([np.median(x) > 3.0 for x in per_strand])
    assert far.sum() <= max(2, 0.05 * result.strands.n_strands)
    assert _steps_never_reverse(result.strands)
    # the outlier-only 'face' patch and the scattered points stay mostly uncovered
    assert result.covered[n_in:].mean() < 0.3


def test_deterministic_with_a_seed(noisy: OrientedCloud) -> None:
    cfg = CoverConfig(seed=5, seed_order="random", batch_size=256)
    a = grow_cover_strands(noisy, config=cfg)
    b = grow_cover_strands(noisy, config=cfg)
    assert a.strands.equals(b.strands) and np.array_equal(a.covered, b.covered)
    c = grow_cover_strands(noisy, config=CoverConfig(seed=6, seed_order="random", batch_size=256))
    assert c.covered[: len(noisy) // 2].mean() >= 0.85  # another seed: other strands, same quality


def test_strands_start_at_the_end_nearer_the_head(truth: StrandSet, clean: OrientedCloud) -> None:
    center = np.array([0.0, 160.0, 0.0])  # above the strands: their upper ends come first
    s = grow_cover_strands(clean, config=CoverConfig(seed=1), head_center=center).strands
    assert (np.linalg.norm(s.roots - center, axis=1) <= np.linalg.norm(s.tips - center, axis=1)).all()
    assert (s.roots[:, 1] > s.tips[:, 1]).mean() > 0.95
    # with a scalp mesh: nearer the scalp surface
    scalp = scalp_mesh(np.array([0.0, 130.0, 0.0]), 25.0)  # a small cap above the strands
    s2 = grow_cover_strands(clean, config=CoverConfig(seed=1), scalp=scalp).strands
    assert (s2.roots[:, 1] > s2.tips[:, 1]).mean() > 0.95


def test_orient_strands_flips_whole_strands() -> None:
    s = StrandSet.from_list([np.array([[0, 10, 0], [0, 20, 0], [0, 30, 0]]), np.array([[0, 50, 0], [0, 40, 0]])])
    out = orient_strands(s, head_center=np.zeros(3))
    assert np.allclose(out.roots[:, 1], [10, 40]) and np.allclose(out.tips[:, 1], [30, 50])


def test_coverage_function_matches_the_result(clean: OrientedCloud) -> None:
    cfg = CoverConfig(seed=3)
    result = grow_cover_strands(clean, config=cfg)
    again = coverage(clean.points, result.strands, radius=cfg.cover_radius)
    assert np.array_equal(again, result.covered)


def test_min_length_and_step_parameters(clean: OrientedCloud) -> None:
    result = grow_cover_strands(clean, config=CoverConfig(step=2.0, min_length=40.0))
    assert result.strands.n_strands > 0
    assert (result.strands.lengths() >= 40.0).all()
    assert np.median(result.strands.segment_lengths()) == pytest.approx(2.0, rel=0.02)


def test_bad_input_raises_cover_error() -> None:
    for bad in (
        {"step": 0.0},
        {"radius": -1.0},
        {"min_coherence": 1.5},
        {"max_turn_deg": 0.0},
        {"seed_order": "x"},
        {"min_neighbours": 0},
    ):
        with pytest.raises(CoverError):
            CoverConfig(**bad)
    empty = OrientedCloud(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(HairfitError):
        grow_cover_strands(empty)


def test_isolated_points_grow_nothing() -> None:
    rng = np.random.default_rng(0)
    junk = outliers(3000, rng, np.full(3, -100.0), np.full(3, 100.0))
    result = grow_cover_strands(junk)
    assert result.strands.n_strands == 0 and result.coverage == 0.0


@pytest.mark.slow
def test_larger_cloud_many_strands() -> None:
    truth = wavy_strands(grid=20, spacing=4.0, length=120.0)
    cloud = sample_cloud(truth, np.random.default_rng(11), density=2.0)
    result = grow_cover_strands(cloud)
    assert result.coverage >= 0.9
    d, ang = _distance_and_angle(result.strands, truth)
    assert np.percentile(d, 95) < 1.5 and np.median(ang) < 4.0


# --------------------------------------------------------------------------------------------- thinning


def test_voxel_downsample_keeps_fibre_directions_and_downweights_noise() -> None:
    from hairfit.cover import voxel_downsample

    rng = np.random.default_rng(0)
    # a dense sheet of parallel fibres along x (sign-random orientations), and a cube of random noise
    n = 20000
    sheet = np.column_stack([rng.uniform(0, 40, n), rng.uniform(0, 40, n), rng.normal(scale=0.1, size=n)])
    sheet_o = np.array([1.0, 0, 0]) * rng.choice([-1.0, 1.0], size=(n, 1))
    noise = rng.uniform(100, 140, (n, 3))
    noise_o = rng.normal(size=(n, 3))
    cloud = OrientedCloud(np.concatenate([sheet, noise]), np.concatenate([sheet_o, noise_o]))
    out = voxel_downsample(cloud, 2.0)
    assert len(out) < 0.6 * len(cloud)
    on_sheet = out.points[:, 0] < 50
    # opposite signs do not cancel: the sheet's cells keep the fibre axis and full confidence
    assert np.abs(out.orientations[on_sheet, 0]).min() > 0.999
    assert out.confidence[on_sheet].min() > 0.999
    # sheet cells hold ~12 points each; noise cells mostly one (confidence 1) or a few random ones (lower)
    assert out.confidence[~on_sheet].mean() < out.confidence[on_sheet].mean()
    # positions are cell means: inside the cell bounds and on the sheet
    assert np.abs(out.points[on_sheet, 2]).max() < 0.5


def test_thin_cloud_meets_the_budget_or_stops_at_the_largest_voxel() -> None:
    from hairfit.cover import thin_cloud

    rng = np.random.default_rng(1)
    truth = wavy_strands(grid=9, spacing=2.0)
    cloud = sample_cloud(truth, rng, density=20.0)
    same, v0 = thin_cloud(cloud, max_points=len(cloud), min_voxel=1.0)
    assert same is cloud and v0 == 0.0
    out, voxel = thin_cloud(cloud, max_points=len(cloud) // 8, min_voxel=0.5)
    assert len(out) <= len(cloud) // 8 and voxel > 0.5
    capped, v_max = thin_cloud(cloud, max_points=10, min_voxel=0.5, max_voxel=1.5)
    assert v_max == pytest.approx(1.5) and len(capped) > 10
    # the thinned cloud still grows cover strands along the truth
    res = grow_cover_strands(out, config=CoverConfig(radius=max(2.0, 1.5 * voxel), cover_radius=max(1.5, voxel)))
    assert res.strands.n_strands > 0
    assert evaluate(res.strands, truth)["precision@2mm/20deg"] > 0.9
    with pytest.raises(CoverError, match="min_voxel"):
        thin_cloud(cloud, max_points=10, min_voxel=2.0, max_voxel=1.0)


def test_coarse_passes_cover_a_sparse_part_the_fine_pass_cannot() -> None:
    """A dense sheet and a sparse sheet of parallel points: the first pass grows only in the dense one;
    the wider second pass, seeded from what is left uncovered, grows in the sparse one too."""
    rng = np.random.default_rng(3)
    dense = np.stack([rng.uniform(0, 60, 6000), rng.uniform(0, 100, 6000), np.zeros(6000)], axis=1)
    sparse = np.stack([rng.uniform(100, 160, 400), rng.uniform(0, 100, 400), np.zeros(400)], axis=1)
    pts = np.concatenate([dense, sparse]) + rng.normal(scale=0.1, size=(6400, 3))
    ori = np.tile([0.0, 1.0, 0.0], (6400, 1))
    cloud = OrientedCloud(pts, ori)
    cfg = CoverConfig(radius=2.0, cover_radius=1.5, min_length=20.0)
    one = grow_cover_passes(cloud, config=cfg, scales=(1.0,))
    two = grow_cover_passes(cloud, config=cfg, scales=(1.0, 3.0))
    in_sparse = lambda s: (s.points[:, 0] > 90).mean()  # noqa: E731
    assert in_sparse(one.strands) == 0.0 and one.covered[6000:].mean() < 0.05
    assert in_sparse(two.strands) > 0.02 and two.covered[6000:].mean() > 0.5
    # the dense sheet keeps the fine pass's strands, the second pass adds no strand there
    fine = two.strands.select(np.arange(one.strands.n_strands))
    np.testing.assert_array_equal(fine.points, one.strands.points)
    extra = two.strands.select(np.arange(one.strands.n_strands, two.strands.n_strands))
    assert (extra.points[:, 0] > 90).mean() > 0.9
    assert two.passes[1][0] == 6.0 and two.covered[:6000].mean() >= one.covered[:6000].mean()
    # the first factor scales the first pass too
    wide = grow_cover_passes(cloud, config=cfg, scales=(3.0,))
    assert wide.passes[0][0] == 6.0 and in_sparse(wide.strands) > 0.02


def test_covered_points_never_seed_and_bad_passes_are_refused() -> None:
    pts = np.stack([np.zeros(200), np.linspace(0, 100, 200), np.zeros(200)], axis=1)
    cloud = OrientedCloud(pts, np.tile([0.0, 1.0, 0.0], (200, 1)))
    res = grow_cover_strands(cloud, covered=np.ones(200, dtype=bool))
    assert res.strands.n_strands == 0 and res.covered.all()
    with pytest.raises(CoverError, match="covered mask"):
        grow_cover_strands(cloud, covered=np.ones(5, dtype=bool))
    with pytest.raises(CoverError, match="scales"):
        grow_cover_passes(cloud, scales=())
    with pytest.raises(CoverError, match="scales"):
        grow_cover_passes(cloud, scales=(1.0, -2.0))
