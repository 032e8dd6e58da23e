"""Direct oriented-cloud sampler: visible layer, noise, outliers."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hairfit.cloud import OrientedCloud
from hairfit.strands import StrandSet
from studio.cloud_sampler import (
    FLOATER,
    INLIER,
    OUTLIER_KINDS,
    SCATTERED,
    SKIN_FIELD,
    STRAY,
    STRUCTURED,
    CloudSample,
    CloudSamplerConfig,
    camera_directions,
    outlier_kind_config,
    sample_cloud,
    visible_mask,
)
from studio.errors import StudioError
from studio.head import Head, default_head
from studio.styles import generate_style

SIGMA_MM = 0.5
SIGMA_DEG = 6.0
F = 0.25
N_POINTS = 20_000


@pytest.fixture(scope="module")
def head() -> Head:
    return default_head()


@pytest.fixture(scope="module")
def hair() -> StrandSet:
    return generate_style("long_straight", n_strands=1500, seed=2)


@pytest.fixture(scope="module")
def sample(hair: StrandSet, head: Head) -> CloudSample:
    return sample_cloud(
        hair, head, n_points=N_POINTS, position_noise_mm=SIGMA_MM, orientation_noise_deg=SIGMA_DEG, outliers=F, rng=0
    )


def test_counts_and_exact_outlier_fraction(sample: CloudSample) -> None:
    assert isinstance(sample.cloud, OrientedCloud)
    assert len(sample.cloud) == N_POINTS
    assert int(sample.is_outlier.sum()) == round(F * N_POINTS)
    assert sample.outlier_fraction == pytest.approx(F, abs=0.5 / N_POINTS)
    assert np.array_equal(sample.is_outlier, sample.kind != INLIER)
    assert np.all((sample.strand >= 0) == ~sample.is_outlier)
    assert sample.cloud.confidence is None
    np.testing.assert_allclose(np.linalg.norm(sample.cloud.orientations, axis=1), 1.0, atol=1e-5)


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.37, 0.9])
def test_outlier_fraction_is_exact_for_any_f(fraction: float, hair: StrandSet) -> None:
    small = hair.select(slice(0, 300))
    s = sample_cloud(small, n_points=3001, outliers=fraction, rng=1)
    assert int(s.is_outlier.sum()) == round(fraction * 3001)
    assert len(s.cloud) == 3001


def test_both_outlier_kinds(sample: CloudSample, head: Head, hair: StrandSet) -> None:
    scat = sample.kind == SCATTERED
    struct = sample.kind == STRUCTURED
    assert scat.sum() > 0.3 * sample.is_outlier.sum()
    assert struct.sum() > 0.3 * sample.is_outlier.sum()
    # structured outliers lie on the skin (face, neck, shoulders), not on the scalp
    sp = sample.true_points[struct].astype(np.float64)
    assert np.abs(head.sdf(sp)).max() < 0.5
    assert not head.is_scalp(sp).any()
    noisy = sample.cloud.points[struct].astype(np.float64)
    assert np.abs(head.sdf(noisy)).max() < 6 * SIGMA_MM
    # scattered outliers fill the box around hair and head, far from the hair on average
    p = sample.cloud.points[scat]
    lo, hi = hair.bounds()
    assert (p.min(axis=0) < lo + 30).all() and (p.max(axis=0) > hi - 30).all()
    d_scat = cKDTree(hair.points).query(p)[0]
    assert np.median(d_scat) > 20


def test_inliers_within_noise_of_the_truth(sample: CloudSample, hair: StrandSet) -> None:
    inl = ~sample.is_outlier
    err = sample.cloud.points[inl].astype(np.float64) - sample.true_points[inl]
    assert err.std(axis=0) == pytest.approx([SIGMA_MM] * 3, rel=0.1)
    assert np.abs(err.mean(axis=0)).max() < 0.05
    assert np.linalg.norm(err, axis=1).max() < 7 * SIGMA_MM
    # the noise-free points lie on the strands
    dense = hair.resample(spacing=0.5)
    d, idx = cKDTree(dense.points).query(sample.true_points[inl])
    assert d.max() < 1.0  # chords of the 2.5 mm visibility resampling, at the sharpest bends
    assert np.median(d) < 0.2
    assert (dense.strand_index[idx] == sample.strand[inl]).mean() > 0.9  # (strands touch: a few nearest are a neighbour)
    # and the true orientation is the strand tangent there (sign-free)
    cos = np.abs(np.einsum("ij,ij->i", dense.tangents()[idx].astype(np.float64), sample.true_orientations[inl]))
    assert np.median(cos) > 0.999


def test_orientation_error_matches_noise(sample: CloudSample) -> None:
    inl = ~sample.is_outlier
    cos = np.abs(np.einsum("ij,ij->i", sample.cloud.orientations[inl], sample.true_orientations[inl]))
    ang = np.degrees(np.arccos(np.clip(cos, 0, 1)))
    # Rayleigh(sigma): median sigma*sqrt(2 ln 2), 99.9 % below sigma*sqrt(2 ln 1000) = 3.72 sigma
    assert np.median(ang) == pytest.approx(SIGMA_DEG * np.sqrt(2 * np.log(2)), rel=0.08)
    assert np.percentile(ang, 99.9) < 4.2 * SIGMA_DEG
    # orientations are sign-free: both signs occur
    dots = np.einsum("ij,ij->i", sample.cloud.orientations[inl], sample.true_orientations[inl])
    assert 0.4 < (dots > 0).mean() < 0.6


def test_only_the_visible_outer_layer_is_sampled(sample: CloudSample, hair: StrandSet, head: Head) -> None:
    inl = ~sample.is_outlier
    d_in = head.sdf(sample.true_points[inl])
    d_all = head.sdf(hair.points)
    # on the head (within 60 mm of the skin) visible hair is the outer part of the hair layer
    near_in = d_in[d_in < 60]
    near_all = d_all[d_all < 60]
    assert np.median(near_in) > np.median(near_all) + 1.0
    # the hair hidden between the back of the neck and the hair hanging behind it is never sampled
    pts = sample.true_points[inl]
    hidden = (np.abs(pts[:, 0]) < 25) & (pts[:, 1] < -90) & (pts[:, 1] > -180) & (pts[:, 2] > -75) & (pts[:, 2] < -20)
    assert hidden.sum() <= 0.002 * inl.sum()


def test_visible_mask_occlusion() -> None:
    rng = np.random.default_rng(0)
    shell = rng.normal(size=(60_000, 3))
    shell = 80.0 * shell / np.linalg.norm(shell, axis=1, keepdims=True)
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 200.0], [0.0, 0.0, -200.0]])
    cfg = CloudSamplerConfig(target=(0.0, 0.0, 0.0))
    seen = visible_mask(pts, shell, config=cfg)
    assert seen[0] == 0
    assert seen[1] >= 5 and seen[2] >= 2
    dirs = camera_directions(40, min_elevation_deg=-30)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    assert dirs[:, 1].min() >= np.sin(np.radians(-30)) - 1e-9


def test_deterministic(hair: StrandSet) -> None:
    small = hair.select(slice(0, 200))
    a = sample_cloud(small, n_points=2000, outliers=0.2, rng=5)
    b = sample_cloud(small, n_points=2000, outliers=0.2, rng=5)
    assert np.array_equal(a.cloud.points, b.cloud.points)
    assert np.array_equal(a.is_outlier, b.is_outlier)


@pytest.mark.parametrize(
    "kwargs",
    [{"outliers": 1.0}, {"outliers": -0.1}, {"position_noise_mm": -1.0}, {"orientation_noise_deg": 120.0}, {"n_points": 0}],
)
def test_bad_parameters(kwargs: dict, hair: StrandSet) -> None:
    with pytest.raises(StudioError):
        sample_cloud(hair.select(slice(0, 10)), **kwargs)


# ---------------------------------------------------------------- oriented (structured) outlier kinds


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sign-free angle between rows of ``a`` and ``b``."""
    cos = np.abs(np.einsum("ij,ij->i", a.astype(np.float64), b.astype(np.float64)))
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


@pytest.fixture(scope="module")
def oriented(hair: StrandSet, head: Head) -> CloudSample:
    return sample_cloud(
        hair,
        head,
        n_points=N_POINTS,
        position_noise_mm=SIGMA_MM,
        orientation_noise_deg=SIGMA_DEG,
        outliers=0.5,
        rng=4,
        config=outlier_kind_config("structured"),
    )


def test_default_cloud_is_unchanged_by_the_oriented_kinds() -> None:
    # digest of this exact call computed with the sampler before the oriented kinds existed: with their
    # fractions at 0 (the default) the cloud must stay bit-identical, so no published figure moves
    hair = generate_style("long_straight", n_strands=300, seed=2)
    s = sample_cloud(hair, n_points=4000, outliers=0.4, rng=5)
    h = hashlib.sha256()
    for a in (s.cloud.points, s.cloud.orientations, s.kind, s.strand, s.true_points, s.true_orientations):
        h.update(np.ascontiguousarray(a).tobytes())
    assert h.hexdigest() == "4839e9b0a5cf1d4c9ade93b90b79d592d9303b8f1fe9af18c725b8ea11458503"
    # and the "random" mix is the default
    r = sample_cloud(hair, n_points=4000, outliers=0.4, rng=5, config=outlier_kind_config("random"))
    assert np.array_equal(r.cloud.points, s.cloud.points)


@pytest.mark.parametrize(
    ("fractions", "n_points", "outliers"),
    [((1.0, 0.0, 0.0), 3001, 0.37), ((0.0, 1.0, 0.0), 2000, 0.5), ((0.0, 0.0, 1.0), 2000, 0.2), ((0.2, 0.3, 0.1), 3001, 0.6)],
)
def test_oriented_fractions_are_exact(
    fractions: tuple[float, float, float], n_points: int, outliers: float, hair: StrandSet
) -> None:
    ff, sf, kf = fractions
    cfg = CloudSamplerConfig(floater_fraction=ff, stray_fraction=sf, skin_field_fraction=kf)
    s = sample_cloud(hair.select(slice(0, 300)), n_points=n_points, outliers=outliers, rng=1, config=cfg)
    n_out = round(outliers * n_points)
    counts = np.bincount(s.kind, minlength=6)
    assert counts[1:].sum() == n_out == int(s.is_outlier.sum())
    for code, f in ((FLOATER, ff), (STRAY, sf), (SKIN_FIELD, kf)):
        assert abs(counts[code] - f * n_out) <= 1
    n_random = n_out - counts[FLOATER:].sum()
    assert counts[STRUCTURED] == round(n_random * cfg.structured_fraction)
    assert np.all(s.strand[s.is_outlier] == -1)


def test_structured_mix_is_a_third_of_each(oriented: CloudSample) -> None:
    counts = np.bincount(oriented.kind, minlength=6)
    n_out = round(0.5 * N_POINTS)
    assert counts[SCATTERED] == counts[STRUCTURED] == 0
    assert counts[FLOATER:].sum() == n_out
    assert np.all(np.abs(counts[FLOATER:] - n_out / 3) <= 1)


def test_floaters_are_oriented_along_their_segment_outside_the_hair(oriented: CloudSample, hair: StrandSet) -> None:
    m = oriented.kind == FLOATER
    p, o = oriented.true_points[m].astype(np.float64), oriented.true_orientations[m]
    # the nearest other floater point lies on the same straight segment: the step to it is the orientation
    _, j = cKDTree(p).query(p, k=2)
    step = p[j[:, 1]] - p
    step /= np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-12)
    ang = _angle_deg(step, o)
    assert np.median(ang) < 0.5
    assert (ang < 5.0).mean() > 0.9
    # measured orientations carry the usual noise about the segment direction
    noise = _angle_deg(oriented.cloud.orientations[m], o)
    assert np.median(noise) == pytest.approx(SIGMA_DEG * np.sqrt(2 * np.log(2)), rel=0.15)
    # floaters float outside the hair: 5..30 mm from the surface at their centres
    clear = cKDTree(hair.resample(spacing=1.0).points).query(p)[0]
    assert np.percentile(clear, 5) > 3.0
    assert np.median(clear) < 30.0


def test_stray_hairs_leave_the_hair_along_themselves(oriented: CloudSample, hair: StrandSet) -> None:
    m = oriented.kind == STRAY
    p, o = oriented.true_points[m].astype(np.float64), oriented.true_orientations[m]
    _, j = cKDTree(p).query(p, k=2)
    step = p[j[:, 1]] - p
    step /= np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-12)
    assert np.median(_angle_deg(step, o)) < 2.0
    # they start on the hair and reach well out of it
    clear = cKDTree(hair.resample(spacing=1.0).points).query(p)[0]
    assert np.percentile(clear, 5) < 2.0
    assert np.percentile(clear, 75) > 25.0


def test_skin_field_is_a_smooth_tangent_field(oriented: CloudSample, head: Head) -> None:
    m = oriented.kind == SKIN_FIELD
    p, o = oriented.true_points[m].astype(np.float64), oriented.true_orientations[m].astype(np.float64)
    assert np.abs(head.sdf(p)).max() < 0.5
    assert not head.is_scalp(p).any()
    n = head.normals(p)
    assert np.abs(np.einsum("ij,ij->i", n, o)).max() < 1e-4  # tangent to the skin
    # smooth: points within 5 mm of each other share the direction
    pairs = cKDTree(p).query_pairs(5.0, output_type="ndarray")
    assert len(pairs) > 1000
    ang = _angle_deg(o[pairs[:, 0]], o[pairs[:, 1]])
    assert np.median(ang) < 4.0
    assert np.percentile(ang, 90) < 10.0
    # not random: on the front of the face the direction is near horizontal (brows, creases)
    front = n[:, 2] > 0.9
    assert front.sum() > 20
    assert np.median(np.abs(o[front, 1])) < np.sin(np.radians(30.0))


def test_oriented_kinds_are_deterministic(hair: StrandSet) -> None:
    small = hair.select(slice(0, 200))
    cfg = outlier_kind_config("structured")
    a = sample_cloud(small, n_points=2000, outliers=0.4, rng=7, config=cfg)
    b = sample_cloud(small, n_points=2000, outliers=0.4, rng=7, config=cfg)
    assert np.array_equal(a.cloud.points, b.cloud.points)
    assert np.array_equal(a.cloud.orientations, b.cloud.orientations)
    assert np.array_equal(a.kind, b.kind)


def test_outlier_kind_names() -> None:
    assert set(OUTLIER_KINDS) == {"random", "floaters", "stray", "skin", "structured"}
    assert outlier_kind_config("floaters").floater_fraction == 1.0
    base = CloudSamplerConfig(n_views=12)
    assert outlier_kind_config("skin", base).n_views == 12
    with pytest.raises(StudioError, match="unknown outlier kind"):
        outlier_kind_config("fog")


@pytest.mark.parametrize(
    ("cfg", "match"),
    [
        (CloudSamplerConfig(floater_fraction=0.7, stray_fraction=0.5), "sum to"),
        (CloudSamplerConfig(stray_fraction=-0.1), "stray_fraction"),
        (CloudSamplerConfig(floater_length_mm=(80.0, 20.0)), "floater_length_mm"),
        (CloudSamplerConfig(stray_spacing_mm=0.0), "stray_spacing_mm"),
    ],
)
def test_bad_outlier_settings(cfg: CloudSamplerConfig, match: str, hair: StrandSet) -> None:
    with pytest.raises(StudioError, match=match):
        sample_cloud(hair.select(slice(0, 10)), n_points=100, config=cfg)
