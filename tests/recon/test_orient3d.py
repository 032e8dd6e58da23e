"""3D hair orientation from 2D orientation maps (recon.orient3d): exact planes, robustness, confidence, visibility."""

from __future__ import annotations

import numpy as np
import pytest

from recon.mvs import DepthMap, StereoView
from recon.orient3d import Orient3DConfig, Orient3DError, orient_points, solve_line_directions
from tests.recon.test_mvs import ring_cameras


def angle_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sign-free angle between rows of ``a`` and ``b`` (degrees)."""
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", a, b)), 0.0, 1.0)))


def exact_planes(points: np.ndarray, directions: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``(N, V, 3)`` unit normals of the planes through each camera centre containing the ray and the direction."""
    rays = points[:, None, :] - centres[None, :, :]
    n = np.cross(rays, directions[:, None, :])
    return n / np.linalg.norm(n, axis=2, keepdims=True)


def test_least_squares_plane_intersection_is_exact() -> None:
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = rng.normal(scale=80.0, size=(500, 3))
    az = np.radians([-40, -15, 0, 20, 45])
    centres = np.stack([1200.0 * np.sin(az), 100.0 * np.cos(3 * az), 1200.0 * np.cos(az)], axis=1)
    n = exact_planes(p, d, centres)
    w = rng.uniform(0.3, 1.0, size=n.shape[:2])
    got, conf = solve_line_directions(n, w)
    assert angle_error_deg(got, d).max() < 1e-3
    assert np.allclose(np.linalg.norm(got, axis=1), 1.0)
    assert (got[:, 1] >= 0).all()  # canonical sign
    assert np.median(conf) > 0.9


def test_one_bad_view_is_rejected_by_reweighting() -> None:
    rng = np.random.default_rng(1)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = rng.normal(scale=80.0, size=(400, 3))
    # cameras at different heights, as in the booth (a single horizontal ring leaves horizontal strands ill-posed)
    el, az = np.radians([-25, 20, -10, 25, -20, 10]), np.radians([-50, -30, -10, 10, 30, 50])
    centres = 1200.0 * np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)
    n = exact_planes(p, d, centres)
    bad = rng.normal(size=(400, 3))
    n[:, 2] = np.cross(bad, p - centres[2])  # a wrong 2D orientation in view 2 (its plane still holds the ray)
    n[:, 2] /= np.linalg.norm(n[:, 2], axis=1, keepdims=True)
    w = np.ones(n.shape[:2])
    plain, _ = solve_line_directions(n, w, irls_iterations=0)
    robust, _ = solve_line_directions(n, w, irls_iterations=4)
    e_plain, e_robust = angle_error_deg(plain, d), angle_error_deg(robust, d)
    assert np.median(e_robust) < 0.5 and np.percentile(e_robust, 90) < 1.5, np.percentile(e_robust, [50, 90])
    assert np.median(e_plain) > 3.0  # plain least squares is pulled off by the bad view


def test_confidence_reflects_agreement_and_spread() -> None:
    d = np.array([[0.0, 1.0, 0.0]])
    p = np.zeros((1, 3))
    wide = np.array([[1200.0 * np.sin(a), 0.0, 1200.0 * np.cos(a)] for a in np.radians([-40, 0, 40])])
    narrow = np.array([[1200.0 * np.sin(a), 0.0, 1200.0 * np.cos(a)] for a in np.radians([-1, 0, 1])])
    _, c_wide = solve_line_directions(exact_planes(p, d, wide), np.ones((1, 3)))
    _, c_narrow = solve_line_directions(exact_planes(p, d, narrow), np.ones((1, 3)))
    assert c_wide[0] > 0.95 and c_narrow[0] < 0.05
    # three planes that share no line: poor agreement
    rng = np.random.default_rng(2)
    n = rng.normal(size=(1, 3, 3))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[0] = np.eye(3)
    _, c_bad = solve_line_directions(n, np.ones((1, 3)), irls_iterations=0)
    assert c_bad[0] < 0.05
    # one view only: no confidence
    _, c_one = solve_line_directions(exact_planes(p, d, wide[:1]), np.ones((1, 1)))
    assert c_one[0] == 0.0
    with pytest.raises(Orient3DError):
        solve_line_directions(np.zeros((2, 3, 3)), -np.ones((2, 3)))


def constant_direction_views(direction: np.ndarray, n: int = 5, *, garbage: int | None = None) -> list[StereoView]:
    """Views whose 2D orientation maps are the exact projections of one 3D direction everywhere.

    A constant direction projects, at every pixel, toward its vanishing point ``K R d`` whatever the depth, so
    the maps need no geometry. View ``garbage`` gets random angles instead.
    """
    rng = np.random.default_rng(3)
    views = []
    for i, (cam, im) in enumerate(ring_cameras(n, spacing_deg=20.0, size=(160, 200), focal=600.0)):
        vv, uu = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64) + 0.5
        vp = cam.K @ im.rotation @ direction
        angle = np.mod(np.arctan2(vp[1] - vv * vp[2], vp[0] - uu * vp[2]), np.pi)
        if i == garbage:
            angle = rng.uniform(0, np.pi, angle.shape)
        ones = np.ones(angle.shape, np.float32)
        views.append(StereoView(im.name, cam, im, 0.5 * ones, ones > 0, angle.astype(np.float32), ones))
    return views


def test_orient_points_from_exact_maps_and_with_one_bad_view() -> None:
    d0 = np.array([0.3, -0.9, 0.25])
    d0 /= np.linalg.norm(d0)
    pts = np.random.default_rng(4).uniform(-60.0, 60.0, size=(2000, 3))
    cfg = Orient3DConfig(scale=1.0)
    dirs, conf = orient_points(pts, constant_direction_views(d0), config=cfg)
    err = angle_error_deg(dirs.astype(np.float64), np.tile(d0, (len(pts), 1)))
    assert dirs.dtype == np.float32 and conf.dtype == np.float32
    assert err.max() < 1.0, err.max()
    assert np.median(conf) > 0.9
    dirs, conf = orient_points(pts, constant_direction_views(d0, garbage=2), config=cfg)
    err = angle_error_deg(dirs.astype(np.float64), np.tile(d0, (len(pts), 1)))
    assert np.median(err) < 1.0 and np.percentile(err, 90) < 2.0, np.percentile(err, [50, 90])


def test_depth_maps_hide_occluded_views() -> None:
    """A view whose depth map shows a surface in front of the points does not vote (even without reweighting)."""
    d0 = np.array([0.0, 1.0, 0.2])
    d0 /= np.linalg.norm(d0)
    views = constant_direction_views(d0, garbage=1)
    pts = np.random.default_rng(5).uniform(-40.0, 40.0, size=(500, 3))
    depths = {}
    for i, v in enumerate(views):
        # each map holds the points' own depth (within tolerance), except view 1's: a wall 200 mm nearer
        z = (pts @ v.image.rotation.T + v.image.tvec)[:, 2]
        depths[v.name] = DepthMap(v.name, np.full((v.camera.height, v.camera.width), z.mean() - (200.0 if i == 1 else 0.0)),
                                  np.zeros((v.camera.height, v.camera.width)), np.zeros((v.camera.height, v.camera.width, 3)),
                                  v.camera, v.image)  # fmt: skip
    cfg = Orient3DConfig(scale=1.0, irls_iterations=0, depth_tolerance=100.0)
    dirs, _ = orient_points(pts, views, config=cfg, depths=depths)
    assert angle_error_deg(dirs.astype(np.float64), np.tile(d0, (len(pts), 1))).max() < 1.0
    plain, _ = orient_points(pts, views, config=cfg)
    assert np.median(angle_error_deg(plain.astype(np.float64), np.tile(d0, (len(pts), 1)))) > 2.0


def test_config_validation() -> None:
    with pytest.raises(Orient3DError, match="min_views"):
        Orient3DConfig(min_views=5, max_views=4)
    with pytest.raises(Orient3DError, match="scale"):
        Orient3DConfig(scale=0.0)
    with pytest.raises(Orient3DError, match="NaN"):
        orient_points(np.full((2, 3), np.nan), constant_direction_views(np.array([0.0, 1.0, 0.0]), n=2))
    assert issubclass(Orient3DError, ValueError)
