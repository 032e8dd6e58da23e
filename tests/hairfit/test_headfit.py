"""The template head-and-neck and its robust fit (hairfit.headfit)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hairfit.headfit import (
    HeadFitError,
    TemplateFitConfig,
    _deformed_meshes,
    _icosphere,
    fit_template_head,
    head_template,
)
from hairfit.mesh import surface_distance

#: The fit settings of the recovery tests: one start (the tests start close), fewer skin points and directions,
#: and the whole envelope weighted alike and all the skin above the neck used (the synthetic hair here lies on the
#: scalp everywhere; the defaults weight the crown, where real hair lies flattest).
FAST = TemplateFitConfig(start_offsets=(0.0,), max_skin_points=800, n_directions=300, max_evaluations=40,
                         envelope_min_elevation_deg=-25.0, envelope_fade_deg=20.0, skin_min_elevation_deg=-60.0)


def _deformed(t: np.ndarray, rotvec: np.ndarray, modes: dict[str, float]):
    tpl = head_template()
    m = np.array([modes.get(n, 0.0) for n in tpl.mode_names])
    rot = Rotation.from_rotvec(rotvec).as_matrix()
    return tpl, m, rot, _deformed_meshes(tpl, t, rot, np.ones(3), m, 5)


def _cloud(whole, scalp, rng: np.random.Generator, *, outlier_share: float):
    """Hair points on the scalp region (0.5 mm noise, along-meridian orientations), skin points on the
    rest of the head above the lower neck, and ``outlier_share`` of each scattered in a box around it."""
    hair = scalp.sample_surface(3.0, rng=rng)
    hair = hair + rng.normal(0.0, 0.5, hair.shape)
    c = hair.mean(axis=0)
    ori = np.cross(hair - c, np.array([0.0, 1.0, 0.0]))
    ori /= np.maximum(np.linalg.norm(ori, axis=1, keepdims=True), 1e-9)
    rest = whole.submesh(whole.vertex_labels["scalp"][whole.faces].min(axis=1) == 0)
    skin = rest.sample_surface(4.0, rng=rng)
    skin = skin[skin[:, 1] > c[1] - 150.0]
    skin = skin + rng.normal(0.0, 0.7, skin.shape)

    def with_outliers(p: np.ndarray, o: np.ndarray | None):
        n_out = round(outlier_share / (1 - outlier_share) * len(p))
        junk = rng.uniform(c - 250.0, c + 250.0, (n_out, 3))
        pts = np.concatenate([p, junk])
        if o is None:
            return pts, None
        r = rng.normal(size=(n_out, 3))
        return pts, np.concatenate([o, r / np.linalg.norm(r, axis=1, keepdims=True)])

    hair_pts, hair_ori = with_outliers(hair, ori)
    skin_pts, _ = with_outliers(skin, None)
    return hair_pts, hair_ori, skin_pts, len(hair)


@pytest.mark.parametrize("seed", [0, 1])
def test_fit_recovers_a_deformed_template_from_its_own_surface(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t_true = rng.uniform(-8.0, 8.0, 3)
    rotvec = np.radians(rng.uniform(-3.0, 3.0, 3))
    modes = {"cranium_breadth": rng.uniform(-4, 4), "cranium_top": rng.uniform(-5, 5), "cranium_back": rng.uniform(-4, 4),
             "cranium_front": rng.uniform(-4, 4)}
    tpl, _, rot, (whole, scalp) = _deformed(t_true, rotvec, modes)
    hair, ori, skin, _ = _cloud(whole, scalp, rng, outlier_share=0.3)
    fit = fit_template_head(hair, orientations=ori, skin_points=skin, config=FAST)

    # the scalp is recovered to about a millimetre, and the parameters that shape it with it
    d = surface_distance(scalp, fit.scalp.sample_surface(4.0))
    assert np.mean(d) < 1.5 and np.percentile(d, 90) < 2.5, (np.mean(d), np.percentile(d, 90))
    np.testing.assert_allclose(fit.center, t_true, atol=2.5)
    got = dict(zip(tpl.mode_names, fit.weights, strict=True))
    for name, value in modes.items():
        assert abs(got[name] - value) < 2.5, (name, got[name], value)
    assert abs(fit.scale[0] - 1.0) < 0.02
    assert np.degrees(Rotation.from_matrix(fit.rotation.T @ rot).magnitude()) < 3.0


def test_fit_from_the_hair_alone_stays_inside_it() -> None:
    rng = np.random.default_rng(5)
    _, _, _, (whole, scalp) = _deformed(np.array([2.0, -4.0, 3.0]), np.zeros(3), {"cranium_top": 3.0})
    hair, ori, _, n_hair = _cloud(whole, scalp, rng, outlier_share=0.3)
    fit = fit_template_head(hair, orientations=ori, config=FAST)
    d = surface_distance(scalp, fit.scalp.sample_surface(4.0))
    assert np.median(d) < 2.0 and np.percentile(d, 90) < 4.0, (np.median(d), np.percentile(d, 90))
    assert np.mean(fit.signed_distance(hair[:n_hair])[0] < -2.0) < 0.05  # the cranium stays inside the hair


def test_template_scalp_region_is_the_hair_bearing_part_of_the_cranium() -> None:
    tpl = head_template()
    whole, scalp = _deformed_meshes(tpl, np.zeros(3), np.eye(3), np.ones(3), np.zeros(tpl.n_modes), 5)
    u, _ = _icosphere(5)
    on = tpl.scalp_directions
    probe = lambda el, az: np.array([[np.cos(np.radians(el)) * np.sin(np.radians(az)), np.sin(np.radians(el)),  # noqa: E731
                                      np.cos(np.radians(el)) * np.cos(np.radians(az))]])
    assert on(probe(89, 0))[0] and on(probe(45, 0))[0]  # vertex, upper forehead
    assert not on(probe(0, 0))[0] and not on(probe(-40, 0))[0]  # brow, face
    assert on(probe(-30, 180))[0] and not on(probe(-60, 180))[0]  # down to the nape, not the neck
    assert on(probe(10, 90))[0] and not on(probe(-30, 90))[0]  # above the ear, not the jaw
    area = scalp.face_areas().sum() / 100.0  # cm²
    assert 450.0 < area < 900.0, area
    # faces point away from the cranium centre
    n = scalp.face_normals()
    c = scalp.vertices[scalp.faces].mean(axis=1)
    assert np.mean((n * c).sum(axis=1) > 0) > 0.99
    assert whole.vertices.shape[0] == u.shape[0]


def test_signed_distance_is_a_distance_near_the_surface() -> None:
    tpl, _, rot, (whole, _) = _deformed(np.array([5.0, -3.0, 2.0]), np.radians([4.0, -2.0, 1.0]),
                                        {"cranium_back": 3.0})
    from hairfit.headfit import TemplateHead

    head = TemplateHead(np.array([5.0, -3.0, 2.0]), tpl.cranium_axes, whole, whole, rot, np.ones(3),
                        np.array([3.0 if n == "cranium_back" else 0.0 for n in tpl.mode_names]), tpl)
    rng = np.random.default_rng(0)
    p = whole.sample_surface(5.0, rng=rng)
    p = p[p[:, 1] > 0]  # the cranium
    d0, g = head.signed_distance(p)
    assert np.abs(d0).max() < 0.6  # on the (faceted) surface
    for off in (-8.0, 8.0):
        d, _ = head.signed_distance(p + off * g)
        assert np.median(np.abs(d - off)) < 0.4
    moved = head.translated(np.array([10.0, 0.0, 0.0]))
    np.testing.assert_allclose(moved.signed_distance(p + np.array([10.0, 0.0, 0.0]))[0], d0, atol=1e-6)


@pytest.mark.parametrize(
    ("points", "skin", "message"),
    [
        (np.zeros((0, 3)), None, "at least 20 hair points"),
        (np.zeros((50, 2)), None, r"shape \(N, 3\)"),
        (np.full((50, 3), np.nan), None, "NaN"),
        (np.random.default_rng(0).normal(size=(100, 3)) * 90, np.zeros((5, 3)), "at least 10 skin points"),
        (np.random.default_rng(0).normal(size=(100, 3)) * 90, np.zeros((20, 4)), r"skin points must have shape"),
    ],
)
def test_bad_input_gives_one_line_errors(points, skin, message) -> None:
    with pytest.raises(HeadFitError, match=message) as err:
        fit_template_head(points, skin_points=skin)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("kw", [{"inside_share": 0.7}, {"touch_scale": 0.0}, {"start_offsets": ()},
                                {"envelope_quantile": 1.5}, {"skin_weight": -1.0}])
def test_bad_settings_are_refused(kw) -> None:
    with pytest.raises(HeadFitError):
        TemplateFitConfig(**kw)


def test_orientations_must_match_the_points() -> None:
    with pytest.raises(HeadFitError, match="orientations"):
        fit_template_head(np.ones((30, 3)), orientations=np.ones((29, 3)))
