"""Depth-map fusion (recon.fusion): multi-view consistency, the support rule, voxel merging."""

from __future__ import annotations

import numpy as np
import pytest

from recon.fusion import FusionConfig, FusionError, fuse_depth_maps, merge_voxels
from recon.mvs import DepthMap
from tests.recon.test_mvs import SPHERE_CENTRE, SPHERE_RADIUS, sphere_views


def true_depth_maps(n: int = 5, **kw):
    views, renders = sphere_views(n, spacing_deg=15.0, **kw)
    maps = {}
    for v, r in zip(views, renders, strict=True):
        d = np.where(v.mask, r["depth"], 0.0)
        maps[v.name] = DepthMap(v.name, d, np.zeros_like(d), np.zeros((*d.shape, 3)), v.camera, v.image)
    return views, maps


def sphere_distance(p: np.ndarray) -> np.ndarray:
    return np.abs(np.linalg.norm(p - SPHERE_CENTRE, axis=1) - SPHERE_RADIUS)


def test_consistent_depths_fuse_onto_the_surface() -> None:
    views, maps = true_depth_maps()
    pts, support = fuse_depth_maps(views, maps, config=FusionConfig(min_views=3, voxel=0.8))
    assert pts.dtype == np.float32 and support.dtype == np.int32 and len(pts) == len(support)
    assert len(pts) > 5000
    assert np.percentile(sphere_distance(pts), 99) < 0.5
    assert support.min() >= 3


def test_points_seen_by_fewer_than_k_views_are_dropped() -> None:
    views, maps = true_depth_maps()
    # the cap's left part (x < -30) keeps its depth in only two of the five maps
    for v in views[2:]:
        dm = maps[v.name]
        pts_all = np.zeros((*dm.depth.shape, 3))
        rows, cols = np.nonzero(dm.valid)
        pts_all[rows, cols] = dm.points()
        d = np.where(pts_all[..., 0] < -30.0, 0.0, dm.depth)
        maps[v.name] = DepthMap(v.name, d, dm.cost, dm.normal, dm.camera, dm.image)
    left = lambda p: p[:, 0] < -35.0  # noqa: E731
    p3, _ = fuse_depth_maps(views, maps, config=FusionConfig(min_views=3))
    p2, s2 = fuse_depth_maps(views, maps, config=FusionConfig(min_views=2))
    assert left(p3).sum() == 0
    assert left(p2).sum() > 200
    assert (s2[left(p2)] >= 2).all()


def test_an_inconsistent_blob_is_rejected() -> None:
    views, maps = true_depth_maps()
    dm = maps[views[2].name]
    d = dm.depth.copy()
    h, w = d.shape
    d[h // 3 : h // 3 + 30, w // 2 - 15 : w // 2 + 15] -= 25.0  # a floating patch 25 mm in front, in one view only
    blob = np.zeros_like(d, bool)
    blob[h // 3 : h // 3 + 30, w // 2 - 15 : w // 2 + 15] = True
    maps[dm.name] = DepthMap(dm.name, d, dm.cost, dm.normal, dm.camera, dm.image)
    pts, _ = fuse_depth_maps(views, maps, config=FusionConfig(min_views=2))
    assert np.percentile(sphere_distance(pts), 99.9) < 0.5  # nothing of the blob survives
    assert (sphere_distance(pts) > 10.0).sum() == 0


def test_merge_voxels_averages_cells() -> None:
    p = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [5.2, 0.0, 0.0]])
    out, sup = merge_voxels(p, np.array([1, 3, 2]), 1.0)
    assert len(out) == 2
    np.testing.assert_allclose(out[0], [0.25, 0.25, 0.25], atol=1e-6)
    np.testing.assert_array_equal(sup, [4, 2])
    empty, es = merge_voxels(np.zeros((0, 3)), np.zeros(0), 1.0)
    assert empty.shape == (0, 3) and es.shape == (0,)


def test_fusion_errors() -> None:
    views, maps = true_depth_maps(3)
    stray = next(iter(maps.values()))
    maps["other.png"] = DepthMap("other.png", stray.depth, stray.cost, stray.normal, stray.camera, stray.image)
    with pytest.raises(FusionError, match="belong to no view"):
        fuse_depth_maps(views, maps)
    with pytest.raises(FusionError, match="min_views"):
        FusionConfig(min_views=0)
    with pytest.raises(FusionError, match="voxel"):
        FusionConfig(voxel=-1.0)
    assert issubclass(FusionError, ValueError)
    del maps["other.png"]
    # the silhouette tests read the masks in the depth maps' pinhole images: a distorted view is refused
    from dataclasses import replace

    from recon.colmap_model import Camera

    cam = views[0].camera
    bent = Camera(cam.camera_id, "OPENCV", cam.width, cam.height, np.array([*cam.params, -0.2, 0.05, 0.0, 0.0]))
    with pytest.raises(FusionError, match="lens distortion"):
        fuse_depth_maps([replace(views[0], camera=bent), *views[1:]], maps)


# ---------------------------------------------------------------------------------------------- silhouettes
FLOATER = np.array([0.0, 150.0, 0.0])  # above the sphere (radius 120): off its disc in every view


def floater_maps() -> tuple[list, dict, np.ndarray]:
    """Five sphere views (true depths) and a floating 5 × 16 mm strip at ``FLOATER`` (about 3 pixels wide),
    facing +z: the first three views hold it in their masks and depth maps (consistent: stereo matched a false
    surface), the last two see the backdrop there (no mask, no depth). Returns ``(views, maps, floater points)``."""
    from recon.mvs import StereoView

    views, maps = true_depth_maps(size=(200, 280))
    gx, gy = np.linspace(-2.5, 2.5, 21), np.linspace(-8.0, 8.0, 65)
    sq = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    floater = np.column_stack([FLOATER[0] + sq[:, 0], FLOATER[1] + sq[:, 1], np.full(len(sq), FLOATER[2])])
    out_views = []
    for k, v in enumerate(views):
        if k >= 3:
            out_views.append(v)
            continue
        dm = maps[v.name]
        uv, _ = v.image.project(v.camera, floater)
        cols, rows = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        d, mask = dm.depth.copy(), v.mask.copy()
        hit = np.zeros_like(mask)
        hit[rows, cols] = True
        assert not (hit & v.mask).any()  # off the sphere's disc
        # the square's depth at its pixels (a plane z = 0 in the world: intersect each pixel's ray with it)
        r, c = np.nonzero(hit)
        fx, fy = v.camera.focal
        cx, cy = v.camera.principal_point
        ray = np.stack([(c + 0.5 - cx) / fx, (r + 0.5 - cy) / fy, np.ones(len(r))], axis=1) @ v.image.rotation
        centre = v.image.centre
        d[r, c] = (FLOATER[2] - centre[2]) / ray[:, 2]  # camera-frame z (the camera-frame ray has z = 1)
        mask[r, c] = True
        out_views.append(StereoView(v.name, v.camera, v.image, v.gray, mask, v.angle, v.confidence))
        maps[v.name] = DepthMap(v.name, d, dm.cost, dm.normal, dm.camera, dm.image)
    return out_views, maps, floater


def near(points: np.ndarray, target: np.ndarray, radius: float) -> np.ndarray:
    from scipy.spatial import cKDTree

    d, _ = cKDTree(target).query(points)
    return d < radius


def test_a_floater_off_the_other_views_masks_is_removed_and_the_hair_kept() -> None:
    views, maps, floater = floater_maps()
    off = FusionConfig(silhouette_erode_px=0.0, silhouette_band_px=0.0)
    p_off, _ = fuse_depth_maps(views, maps, config=off)
    assert near(p_off, floater, 1.0).sum() > 20  # three views agree on it: the consistency test keeps it
    p_on, _ = fuse_depth_maps(views, maps)  # the defaults: the silhouette tests on
    assert near(p_on, floater, 3.0).sum() == 0
    sphere = sphere_distance(p_on) < 0.5
    assert sphere.all()
    # the sphere's points stay, its silhouette band included (it lies on the other views' masks)
    assert sphere.sum() > 0.9 * (sphere_distance(p_off) < 0.5).sum()
    limb = np.hypot(p_on[:, 0], p_on[:, 1]) > 110.0  # near the sphere's outline in the middle views
    assert limb.sum() > 100


def test_the_off_mask_ratio_and_the_band_decide() -> None:
    views, maps, floater = floater_maps()
    # two views see it off their masks, two agree with it: a ratio of 1 allows that, the default 0.5 does not
    p, _ = fuse_depth_maps(views, maps, config=FusionConfig(max_off_mask_ratio=1.0))
    assert near(p, floater, 1.0).sum() > 5
    # without the band only the eroded rim goes: the strip's middle stays
    p, _ = fuse_depth_maps(views, maps, config=FusionConfig(silhouette_band_px=0.0))
    assert near(p, floater, 1.0).sum() > 5
    # the erosion alone drops the depth maps' outermost hair pixels: the sphere keeps its points, fewer at its rim
    p_all, _ = fuse_depth_maps(views, maps, config=FusionConfig(silhouette_erode_px=0.0, silhouette_band_px=0.0))
    p_er, _ = fuse_depth_maps(views, maps, config=FusionConfig(silhouette_band_px=0.0))
    rim = lambda p: (np.hypot(p[:, 0], p[:, 1]) > 110.0) & (sphere_distance(p) < 0.5)  # noqa: E731
    assert 0 < rim(p_er).sum() < rim(p_all).sum()


def test_silhouette_settings_are_checked() -> None:
    for kw in ({"silhouette_erode_px": -1.0}, {"silhouette_band_px": float("nan")}, {"max_off_mask_ratio": -0.5},
               {"mask_views": -1}, {"mask_views": 2.5}):  # fmt: skip
        with pytest.raises(FusionError, match=next(iter(kw))):
            FusionConfig(**kw)
