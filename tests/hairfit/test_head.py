"""Head / scalp fitting on synthetic hair clouds with outliers, and root candidates (hairfit.head)."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.errors import CoverError
from hairfit.head import (
    HeadConfig,
    HeadModel,
    closest_points,
    fit_ellipsoid,
    fit_head,
    fit_sphere,
    head_from_mesh,
    scalp_mesh,
)
from hairfit.mesh import surface_distance
from hairfit.strands import StrandSet


def _hair_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Unit directions of the hair-covered part of a head: top, sides and back (not the face)."""
    u = rng.normal(size=(4 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    front = u[:, 2] > 0.5 * np.hypot(u[:, 0], u[:, 2])
    return u[(u[:, 1] > -0.3) & (~front | (u[:, 1] > 0.45))][:n]


def synthetic_head_cloud(
    rng: np.random.Generator,
    center: np.ndarray,
    radii: np.ndarray,
    *,
    outlier_share: float,
    n_hair: int = 12000,
    thickness: float = 20.0,
) -> np.ndarray:
    """Hair in layers 0.5..``thickness`` mm outside an ellipsoid, a face, shoulders and scattered outliers.

    ``outlier_share`` of all points are outliers (face, shoulders and scattered points together).
    """
    u = _hair_directions(rng, n_hair)
    hair = center + u * radii + u * rng.uniform(0.5, thickness, len(u))[:, None]
    n_out = int(outlier_share / (1 - outlier_share) * len(hair))
    v = rng.normal(size=(8 * n_out, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[(v[:, 2] > 0.5) & (v[:, 1] < 0.45)][: n_out // 4]
    face = center + v * radii * np.array([0.97, 1.1, 1.08]) + rng.normal(scale=1.0, size=v.shape)
    ns = n_out // 4
    shoulders = center + np.column_stack([rng.uniform(-200, 200, ns), rng.uniform(-220, -160, ns), rng.uniform(-80, 80, ns)])
    scattered = center + rng.uniform(-250, 250, size=(n_out - len(face) - ns, 3))
    return np.concatenate([hair, face, shoulders, scattered])


@pytest.mark.parametrize(("seed", "share"), [(0, 0.3), (1, 0.5), (2, 0.4)])
def test_sphere_head_recovered_despite_outliers(seed: int, share: float) -> None:
    rng = np.random.default_rng(seed)
    center = rng.uniform(-15, 15, 3)
    radius = rng.uniform(88, 102)
    head = fit_head(synthetic_head_cloud(rng, center, np.full(3, radius), outlier_share=share))
    assert np.linalg.norm(head.center - center) < 3.0
    assert abs(head.radius - radius) < 5.0
    assert np.abs(head.radii - radius).max() < 6.0


def test_ellipsoid_head_recovered() -> None:
    rng = np.random.default_rng(5)
    center = np.array([4.0, -6.0, 8.0])
    radii = np.array([88.0, 100.0, 97.0])
    head = fit_head(synthetic_head_cloud(rng, center, radii, outlier_share=0.4, thickness=15.0))
    assert np.linalg.norm(head.center - center) < 3.0
    assert np.abs(head.radii - radii).max() < 5.0


def test_fit_sphere_and_ellipsoid_exact() -> None:
    rng = np.random.default_rng(0)
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    c, r = fit_sphere(np.array([1.0, 2.0, 3.0]) + 90.0 * u)
    assert np.allclose(c, [1, 2, 3], atol=1e-6) and r == pytest.approx(90.0)
    c, radii = fit_ellipsoid(np.array([1.0, 2.0, 3.0]) + np.array([80.0, 100.0, 90.0]) * u)
    assert np.allclose(c, [1, 2, 3], atol=1e-6) and np.allclose(radii, [80, 100, 90])
    with pytest.raises(CoverError):
        fit_sphere(u[:3])


def test_scalp_mesh_is_the_upper_part_of_the_surface() -> None:
    center = np.array([0.0, 5.0, -3.0])
    mesh = scalp_mesh(center, 95.0)
    d = np.linalg.norm(mesh.vertices - center, axis=1)
    assert np.allclose(d, 95.0, atol=1e-3)
    u = (mesh.vertices - center) / 95.0
    assert u[:, 1].min() >= np.sin(np.radians(HeadConfig().scalp_min_elevation_deg)) - 1e-6
    assert u[:, 1].max() == pytest.approx(1.0)  # the crown is included
    face_dir = u[:, 2] > 0.5 * np.hypot(u[:, 0], u[:, 2])
    assert u[face_dir, 1].min() >= np.sin(np.radians(HeadConfig().scalp_front_elevation_deg)) - 1e-6
    tri_c = mesh.vertices[mesh.faces].mean(axis=1) - center
    assert (np.einsum("ij,ij->i", mesh.face_normals(), tri_c) > 0).all()  # outward
    assert np.all(mesh.vertex_labels["scalp"] == 1)


def test_head_from_mesh_recovers_the_sphere() -> None:
    head = head_from_mesh(scalp_mesh(np.array([2.0, -1.0, 0.5]), 92.0))
    assert np.allclose(head.center, [2, -1, 0.5], atol=0.1) and head.radius == pytest.approx(92.0, abs=0.1)


def test_closest_points_lie_on_the_mesh() -> None:
    mesh = scalp_mesh(np.zeros(3), 90.0)
    rng = np.random.default_rng(1)
    u = rng.normal(size=(500, 3))
    u[:, 1] = np.abs(u[:, 1]) + 0.5
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    q, face = closest_points(mesh, u * 120.0)
    assert np.allclose(surface_distance(mesh, q), 0.0, atol=1e-6)
    assert np.allclose(np.linalg.norm(q - u * 120.0, axis=1), surface_distance(mesh, u * 120.0), atol=1e-6)
    assert face.shape == (500,)


def test_bad_head_input() -> None:
    with pytest.raises(CoverError):
        fit_head(np.zeros((5, 3)))
    with pytest.raises(CoverError):
        HeadConfig(radius_range=(100.0, 50.0))


def test_inset_head_moves_the_scalp_inward_by_the_depth() -> None:
    from hairfit.head import HeadModel, inset_head

    center, radii = np.array([1.0, 10.0, -5.0]), np.array([95.0, 105.0, 100.0])
    head = HeadModel(center, radii, scalp_mesh(center, radii))
    deeper = inset_head(head, 10.0)
    np.testing.assert_allclose(deeper.radii, radii - 10.0)
    np.testing.assert_allclose(deeper.center, center)
    # every scalp vertex of the inset head lies on the shrunk ellipsoid, ~10 mm inside the original
    u = (deeper.scalp.vertices - center) / deeper.radii
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-5)
    d, _ = head.signed_distance(deeper.scalp.vertices)
    assert np.all((d > -11.0) & (d < -9.0))
    assert inset_head(head, 0.0).radii.tolist() == radii.tolist()
    with pytest.raises(CoverError, match="depth"):
        inset_head(head, -1.0)
    with pytest.raises(CoverError, match="leaves no head"):
        inset_head(head, 90.0)


def _strands_on_head(center: np.ndarray, radius: float, amplitude: float, *, n: int = 40) -> StrandSet:
    """``n`` strands 150 mm long running down the head from the crown, ``1 mm`` above a sphere, with a
    sinusoidal wave of ``amplitude`` mm (wavelength 40 mm) along the head normal."""
    pts = []
    s = np.arange(0.0, 150.0, 1.0)
    for az in np.linspace(0, 2 * np.pi, n, endpoint=False):
        el = np.pi / 2 - 0.15 - s / radius
        rad = radius + 1.0 + amplitude * (1 + np.sin(2 * np.pi * s / 40.0))
        u = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)
        pts.append(center + rad[:, None] * u)
    return StrandSet.from_counts(np.concatenate(pts).astype(np.float32), np.full(n, len(s)))


def test_waviness_is_the_sagitta_of_the_chord() -> None:
    from hairfit.head import waviness

    line = StrandSet.from_counts(np.stack([np.zeros(101), np.zeros(101), np.arange(101.0)], 1).astype(np.float32), [101])
    pts, sag = waviness(line, half_window=10.0)
    assert len(pts) == 81 and np.allclose(sag, 0.0, atol=1e-4)  # the 10 mm at either end have no full chord
    s = np.arange(0.0, 400.0, 0.25)
    wave = StrandSet.from_counts(np.stack([3.0 * np.sin(2 * np.pi * s / 40.0), np.zeros_like(s), s], 1).astype(np.float32),
                                 [len(s)])
    _, sag = waviness(wave, half_window=10.0)
    # a quarter-wavelength chord: the sagitta swings between 0 and the amplitude (arc length > z, so below it)
    assert 1.0 < np.median(sag) < 3.0 and sag.max() <= 3.0 + 1e-3


def test_hair_layer_depth_grows_with_the_waviness_of_the_cover() -> None:
    from hairfit.head import HeadModel, LayerDepthConfig, hair_layer_depth

    center, radius = np.array([0.0, 5.0, 0.0]), 95.0
    head = HeadModel(center, np.full(3, radius), scalp_mesh(center, radius))
    cfg = LayerDepthConfig()
    flat = hair_layer_depth(_strands_on_head(center, radius, 0.0), head)
    wavy = hair_layer_depth(_strands_on_head(center, radius, 1.0), head)
    curly = hair_layer_depth(_strands_on_head(center, radius, 6.0), head)
    assert flat < 4.0 and flat >= cfg.base  # straight hair lying on the head: a thin layer
    assert flat < wavy < curly == cfg.max_depth
    # strands hanging far outside the envelope (not lying on the head) do not count: straight-hair prior
    assert hair_layer_depth(_strands_on_head(center, radius + 60.0, 6.0), head) == cfg.base
    with pytest.raises(CoverError, match="max_depth"):
        LayerDepthConfig(max_depth=0.0)
    with pytest.raises(CoverError, match="base"):
        LayerDepthConfig(base=20.0)


def test_translated_head_keeps_its_distances() -> None:
    center, radii = np.array([1.0, 2.0, 3.0]), np.array([80.0, 95.0, 90.0])
    head = HeadModel(center, radii, scalp_mesh(center, radii))
    p = np.random.default_rng(0).normal(size=(50, 3)) * 100
    off = np.array([5.0, -7.0, 2.0])
    moved = head.translated(off)
    np.testing.assert_allclose(moved.signed_distance(p + off)[0], head.signed_distance(p)[0], atol=1e-9)
    np.testing.assert_allclose(moved.scalp.vertices, head.scalp.vertices + off.astype(np.float32), atol=1e-4)
