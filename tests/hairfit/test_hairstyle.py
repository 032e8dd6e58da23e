"""The cloud → hairstyle chain on a small synthetic subject with outliers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hairfit.cloud import OrientedCloud
from hairfit.cover import grow_cover_strands
from hairfit.curl import curl_databases, estimate_curl
from hairfit.examples import DatabaseParams, load_or_simulate
from hairfit.hairstyle import (
    CoverPassesConfig,
    FitPipelineError,
    HairstyleConfig,
    ThinningConfig,
    _cover_budget,
    _databases,
    adapt_cover_config,
    reconstruct_hairstyle,
)
from hairfit.metrics import evaluate
from hairfit.strands import StrandSet
from hairfit.synthesis import SynthesisConfig
from studio.cloud_sampler import sample_cloud
from studio.head import default_head
from studio.styles import generate_style


@pytest.fixture(scope="module")
def subject(tmp_path_factory):
    head = default_head()
    truth = generate_style("long_straight", n_strands=3000, seed=1)
    sample = sample_cloud(truth, head, n_points=40_000, outliers=0.3, rng=1)
    db, _ = load_or_simulate(DatabaseParams(curvature=0.01, stiffness=1.5, n_phi=6, n_lengths=6),
                             cache_dir=tmp_path_factory.mktemp("cache"))
    return truth, sample, db


@pytest.fixture(scope="module")
def result(subject):
    _, sample, db = subject
    cfg = HairstyleConfig(synthesis=SynthesisConfig(n_strands=3000))
    return reconstruct_hairstyle(sample.cloud, databases=[db], config=cfg)


def test_result_is_a_rooted_hairstyle_near_the_truth(subject, result) -> None:
    truth, _, _ = subject
    hair = result.strands
    assert hair.n_strands == 3000
    scalp = result.head.scalp.sample_surface(1.0)
    d, _ = cKDTree(scalp).query(hair.roots)
    assert np.percentile(d, 95) < 2.0  # every strand starts on the (fitted) scalp
    m = evaluate(hair, truth)
    assert m["precision@4mm/40deg"] > 0.6  # the output lies on the hair, outliers did not make hair
    assert m["accuracy_median_mm"] < 3.0


def test_report_names_stages_and_choices(result) -> None:
    r = result.report
    assert r["clusters"] == len(result.clusters) > 0
    assert r["output_strands"] == 3000
    assert {"head_s", "cover_s", "selection_s", "fitting_s", "synthesis_s"} <= set(r["timings_s"])
    assert r["databases"][0]["kept"] and r["database_selection"].startswith("kept")
    radii = [p["radius_mm"] for p in r["cover_passes"]]  # the coarse cover passes, widening
    assert len(radii) == len(HairstyleConfig().cover_passes.scales) and radii == sorted(radii)
    assert r["cover_passes"][0]["strands"] > 0
    assert r["smooth_mm"] == HairstyleConfig().synthesis.smooth  # straight hair: the full width
    # clusters claim pieces of the cover strands (FitResult.strands); the share is by length
    pieces = result.fit.strands
    assert r["cover_pieces"] == pieces.n_strands >= r["cover_strands"]
    members = np.concatenate([c.strands for c in result.clusters])
    assert np.unique(members).size == members.size  # a piece joins one cluster at most
    claimed = pieces.lengths()[members].sum() / pieces.lengths().sum()
    assert r["cover_claimed"] == pytest.approx(claimed, abs=1e-4) and claimed > 0.2


def test_head_fit_finds_the_head(result) -> None:
    centre = np.asarray(result.report["head"]["center_mm"])
    assert np.linalg.norm(centre) < 30.0  # the studio head's cranium sits near the origin
    assert 80 < np.mean(result.report["head"]["radii_mm"]) < 110


def test_scalp_lies_beneath_the_envelope_by_the_estimated_layer_depth(result) -> None:
    h = result.report["head"]
    depth, cfg = h["hair_depth_mm"], HairstyleConfig().layer_depth
    assert cfg.base <= depth < cfg.max_depth  # estimated from the cover (straight hair: below the curly maximum)
    np.testing.assert_allclose(np.asarray(h["envelope_radii_mm"]) - np.asarray(h["radii_mm"]), depth, atol=0.02)
    np.testing.assert_allclose(result.head.radii, h["radii_mm"], atol=1e-3)


def test_sparse_clouds_get_a_wider_neighbourhood(subject) -> None:
    _, sample, _ = subject
    base = HairstyleConfig().cover
    sparse = sample.cloud.select(np.arange(0, len(sample.cloud), 4))
    assert adapt_cover_config(sparse, base).radius > adapt_cover_config(sample.cloud, base).radius >= base.radius


def test_a_cloud_without_hair_is_refused_clearly(subject) -> None:
    _, _, db = subject
    rng = np.random.default_rng(0)
    noise = OrientedCloud(rng.uniform(-150, 150, (3000, 3)), rng.normal(size=(3000, 3)))
    with pytest.raises(FitPipelineError, match=r"no cover strands|no cluster"):
        reconstruct_hairstyle(noise, databases=[db])


def test_bad_method() -> None:
    with pytest.raises(FitPipelineError, match="method"):
        HairstyleConfig(method="magic")


def test_examples_reach_the_longest_hair_from_a_root_on_the_equator() -> None:
    # examples start at the top of the boundary; a strand rooted on the equator is the part below it
    dbs = _databases(HairstyleConfig(hair_lengths=(120.0, 300.0), n_lengths=5), radius=100.4)
    assert len(dbs) == 18 and {d.radius for d in dbs} == {100.0}
    lengths = dbs[0].lengths()
    assert lengths[0] == 120.0 and lengths[-1] == pytest.approx(300.0 + np.pi * 100.0 / 2.0, abs=0.5)
    given = (DatabaseParams(curvature=0.02, length_max=250.0),)
    assert _databases(HairstyleConfig(databases=given), radius=92.0)[0].lengths()[-1] == 250.0  # given, kept


@pytest.mark.parametrize("span", [(0.0, 400.0), (300.0, 200.0), (100.0, float("nan"))])
def test_bad_hair_lengths(span) -> None:
    with pytest.raises(FitPipelineError, match="hair_lengths"):
        HairstyleConfig(hair_lengths=span)


def test_bad_head_model() -> None:
    with pytest.raises(FitPipelineError, match="head model 'mesh'"):
        HairstyleConfig(head_model="mesh")


@pytest.mark.slow
def test_large_clouds_are_thinned_and_cover_strands_capped(subject) -> None:
    truth, sample, db = subject
    cfg = HairstyleConfig(thinning=ThinningConfig(max_points=15_000),
                          cover_passes=CoverPassesConfig(max_strands=150, max_length=20_000.0),
                          synthesis=SynthesisConfig(n_strands=500))
    res = reconstruct_hairstyle(sample.cloud, databases=[db], config=cfg)
    r = res.report
    assert r["cloud_points"] == len(sample.cloud)
    thin = cfg.thinning
    assert r["cover_cloud_points"] <= 15_000 or r["cover_voxel_mm"] == pytest.approx(thin.max_voxel)
    assert thin.min_voxel <= r["cover_voxel_mm"] <= thin.max_voxel
    assert r["cover_strands"] == res.cover.n_strands <= 150 and r["cover_dropped"] > 0
    assert res.cover.lengths().sum() <= 20_000.0
    assert "thin_s" in r["timings_s"]
    assert evaluate(res.strands, truth)["precision@4mm/40deg"] > 0.5  # still hair where the hair is


def _patch_and_bundle() -> tuple[StrandSet, np.ndarray]:
    """900 short strands crowded in a 40 mm patch, and 30 long strands 20 mm apart far below it (a tail)."""
    rng = np.random.default_rng(3)
    step = np.arange(10)[:, None] * np.array([2.0, 0.0, 0.0])
    patch = rng.uniform(0.0, 40.0, size=(900, 1, 3)) + step[None]
    run = np.arange(100)[:, None] * np.array([0.0, -2.0, 0.0])
    tail = np.array([0.0, -300.0, 0.0]) + np.arange(30)[:, None, None] * np.array([0.0, 0.0, 20.0]) + run[None]
    pts = np.concatenate([patch.reshape(-1, 3), tail.reshape(-1, 3)])
    return StrandSet.from_counts(pts, np.r_[np.full(900, 10), np.full(30, 100)]), np.arange(900, 930)


def test_a_cover_budget_keeps_every_region_covered() -> None:
    strands, tail = _patch_and_bundle()
    total = strands.lengths().sum()
    keep = _cover_budget(strands, 6000, total / 3, seed=0)
    assert np.all(np.diff(keep) > 0) and strands.lengths()[keep].sum() <= total / 3
    assert np.isin(tail, keep).all()  # a random third would keep about 10 of the 30 tail strands
    assert (keep < 900).sum() > 10  # the rest of the budget goes to the crowded patch
    np.testing.assert_array_equal(keep, _cover_budget(strands, 6000, total / 3, seed=0))
    assert _cover_budget(strands, 25, total, seed=0).size == 25
    np.testing.assert_array_equal(_cover_budget(strands, 6000, total, seed=0), np.arange(930))


def test_thinning_options_are_validated() -> None:
    with pytest.raises(FitPipelineError, match=r"thinning\.min_voxel"):
        ThinningConfig(min_voxel=3.0, max_voxel=2.0)
    with pytest.raises(FitPipelineError, match=r"thinning\.max_points"):
        ThinningConfig(max_points=0)
    with pytest.raises(FitPipelineError, match=r"cover_passes\.max_strands"):
        CoverPassesConfig(max_strands=0)
    with pytest.raises(FitPipelineError, match=r"cover_passes\.scales"):
        CoverPassesConfig(scales=(1.0, 0.0))
    with pytest.raises(FitPipelineError, match=r"cover_passes\.max_length"):
        CoverPassesConfig(max_length=0.0)


@pytest.mark.slow
def test_ringlets_bring_helical_databases_into_the_selection(tmp_path) -> None:
    """With the default grid, cover strands that curl beyond it add helical databases, and selection
    prefers them."""
    head = default_head()
    truth = generate_style("curly", n_strands=1500, seed=2)
    cloud = sample_cloud(truth, head, n_points=20_000, outliers=0.0, rng=2).cloud
    cfg = HairstyleConfig(n_phi=2, n_lengths=3, max_databases=2, cache_dir=str(tmp_path),
                          synthesis=SynthesisConfig(n_strands=1000))
    res = reconstruct_hairstyle(cloud, config=cfg)
    curl = res.report["cover_curl"]
    assert curl["curvature_per_mm"] > cfg.curl.threshold and curl["handedness"] > 0.65
    assert len(curl["databases"]) == 4
    names = [d["name"] for d in res.report["databases"]]
    assert len(names) == 18 + 4 and set(curl["databases"]) <= set(names)
    best = res.report["databases"][0]
    assert best["kept"] and best["name"] in curl["databases"]
    # the strands' low-pass narrows to keep the curls (99 % of a curl of the cover's curvature)
    assert res.report["smooth_mm"] == pytest.approx(0.1418 / curl["curvature_per_mm"], rel=0.01)
    assert res.report["smooth_mm"] < 2.0


def test_straight_hair_adds_no_helical_database(subject) -> None:
    _, sample, _ = subject
    grown = grow_cover_strands(sample.cloud, config=adapt_cover_config(sample.cloud, HairstyleConfig().cover))
    est = estimate_curl(grown.strands)
    assert est.curvature < HairstyleConfig().curl.threshold / 2
    assert curl_databases(est, DatabaseParams()) == []


@pytest.mark.slow
def test_a_ponytail_tail_is_filled_not_just_its_skin(tmp_path) -> None:
    """The cloud sees only the outside of the tail; the output strands spread through its inside."""
    head = default_head()
    truth = generate_style("ponytail", n_strands=2000, seed=3)
    cloud = sample_cloud(truth, head, n_points=25_000, outliers=0.0, rng=3).cloud
    db, _ = load_or_simulate(DatabaseParams(curvature=0.01, stiffness=1.5, n_phi=6, n_lengths=6), cache_dir=tmp_path)
    res = reconstruct_hairstyle(cloud, databases=[db], config=HairstyleConfig(synthesis=SynthesisConfig(n_strands=2000)))
    assert res.report["bundle_fill"] is True
    band = (-140.0, -60.0)  # the hanging tail, well below the tie

    def in_band(points: np.ndarray) -> np.ndarray:
        return points[(points[:, 1] > band[0]) & (points[:, 1] < band[1])].astype(np.float64)

    tail = in_band(truth.resample(spacing=2.0).points)
    axis = tail.mean(axis=0)[[0, 2]]
    radius = np.percentile(np.linalg.norm(tail[:, [0, 2]] - axis, axis=1), 90)

    def inner_share(points: np.ndarray) -> float:
        return float((np.linalg.norm(points[:, [0, 2]] - axis, axis=1) < 0.5 * radius).mean())

    cover, hair = in_band(res.cover.resample(spacing=2.0).points), in_band(res.strands.resample(spacing=2.0).points)
    assert len(cover) > 100 and len(hair) > 1000
    assert inner_share(cover) < 0.05  # the cover strands outline the tail's skin...
    assert inner_share(hair) > 0.12  # ... the hairstyle fills it (area-uniform would be a quarter)
    assert inner_share(tail) > 0.12
    assert evaluate(res.strands, truth)["precision@3mm/30deg"] > 0.6


def test_head_mesh_is_the_whole_fitted_head() -> None:
    from hairfit.hairstyle import head_mesh
    from hairfit.head import HeadModel, scalp_mesh

    centre, radii = np.array([1.0, 2.0, 3.0]), np.array([80.0, 95.0, 90.0])
    head = HeadModel(centre, radii, scalp_mesh(centre, radii))
    whole = head_mesh(head)
    d = (whole.vertices - centre) / radii
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert d[:, 1].min() < -0.99 and d[:, 1].max() > 0.99  # closed: from the bottom pole to the crown
    assert len(whole.faces) > len(head.scalp.faces)
