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
