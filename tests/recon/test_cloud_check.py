"""The cloud's outside-the-hair share (recon.cloud_check): which views see a point, occlusion, the share."""

from __future__ import annotations

import numpy as np
import pytest

from recon.cloud_check import CloudCheckError, outside_mask_share
from recon.colmap_model import Camera, Image, rotmat_to_qvec
from recon.mvs import DepthMap, StereoView

W = H = 100
F = 100.0


def view(name: str, image_id: int, rotation: np.ndarray, centre: np.ndarray, *, size: int = W) -> StereoView:
    """A PINHOLE view of ``size`` px (focal ``F`` scaled alike) at ``centre`` (mm) with a world-to-camera ``rotation``."""
    s = size / W
    cam = Camera(image_id, "PINHOLE", size, size, np.array([F * s, F * s, size / 2, size / 2]))
    im = Image(image_id, rotmat_to_qvec(rotation), -rotation @ centre, image_id, name)
    z = np.zeros((size, size), np.float32)
    return StereoView(name, cam, im, z, z > 0, z, z)


# view a: at the origin looking down +z; view b: at z = 2000 mm looking back down -z (x mirrored).
A = view("a.png", 1, np.eye(3), np.zeros(3))
B = view("b.png", 2, np.diag([-1.0, 1.0, -1.0]), np.array([0.0, 0.0, 2000.0]))
# P0 on both axes (pixel (50, 50) in both views); P1 at x = 200: column 70 in a, column 30 in b.
P0 = np.array([0.0, 0.0, 1000.0])
P1 = np.array([200.0, 0.0, 1000.0])


def masks(*, b_left: bool = False) -> dict[str, np.ndarray]:
    """a: hair everywhere; b: hair everywhere but (unless ``b_left``) columns < 40, where P1 lands."""
    mb = np.ones((H, W), bool)
    mb[:, :40] = b_left
    return {"a.png": np.ones((H, W), bool), "b.png": mb}


def depth_of(v: StereoView, value_at_p1: float, *, size: int = W) -> DepthMap:
    """A depth map of view ``v`` at ``size`` px, 0 everywhere but ``value_at_p1`` (mm) at P1's pixel."""
    dv = view(v.name, v.image.image_id, v.image.rotation, v.image.centre, size=size)
    uv, _ = dv.image.project(dv.camera, P1[None])
    d = np.zeros((size, size), np.float32)
    d[int(uv[0, 1]), int(uv[0, 0])] = value_at_p1
    return DepthMap(v.name, d, np.zeros_like(d), np.zeros((size, size, 3), np.float32), dv.camera, dv.image)


def test_the_synthetic_views_project_as_stated() -> None:
    for v, col in ((A, 70), (B, 30)):
        uv, z = v.image.project(v.camera, np.stack([P0, P1]))
        assert np.floor(uv[:, 0]).tolist() == [50, col] and np.floor(uv[:, 1]).tolist() == [50, 50]
        assert np.allclose(z, 1000.0)


def test_a_point_inside_both_masks_is_not_outside() -> None:
    r = outside_mask_share(P0[None], [A, B], masks())
    assert r.outside.tolist() == [False] and r.views.tolist() == [2] and r.share == 0.0


def test_a_point_outside_one_mask_in_a_view_that_sees_it_is_outside() -> None:
    r = outside_mask_share(np.stack([P0, P1]), [A, B], masks())
    assert r.outside.tolist() == [False, True] and r.views.tolist() == [2, 2] and r.share == 0.5
    assert outside_mask_share(P1[None], [A, B], masks(b_left=True)).share == 0.0


def test_a_point_hidden_by_a_nearer_depth_is_not_judged_by_that_view() -> None:
    for size in (W, W // 2):  # the depth map at the view's size and at a stereo working resolution
        hidden = outside_mask_share(P1[None], [A, B], masks(), depth_maps={"b.png": depth_of(B, 900.0, size=size)})
        assert hidden.outside.tolist() == [False] and hidden.views.tolist() == [1]
    # on the surface (within the tolerance), or no depth at its pixel: b still judges it
    for value, tol in ((997.0, 5.0), (0.0, 5.0), (900.0, 150.0)):
        r = outside_mask_share(P1[None], [A, B], masks(), depth_maps={"b.png": depth_of(B, value)}, tolerance_mm=tol)
        assert r.outside.tolist() == [True] and r.views.tolist() == [2]


def test_a_view_behind_which_or_off_whose_image_a_point_lies_does_not_count() -> None:
    nothing = {"a.png": np.zeros((H, W), bool), "b.png": np.zeros((H, W), bool)}
    behind_a = np.array([0.0, 0.0, -500.0])  # in front of b (z = 2500), behind a
    off_both = np.array([2000.0, 0.0, 1000.0])  # column 250 in a, -150 in b
    r = outside_mask_share(np.stack([behind_a, off_both]), [A, B], {"a.png": nothing["a.png"], "b.png": masks()["b.png"]})
    assert r.outside.tolist() == [False, False] and r.views.tolist() == [1, 0]
    r = outside_mask_share(np.stack([behind_a, off_both]), [A, B], nothing)
    assert r.outside.tolist() == [True, False] and r.views.tolist() == [1, 0] and r.share == 0.5


def test_a_margin_forgives_points_that_near_the_hair() -> None:
    # P1 lands in b's column 30, ten pixel centres from the first hair column (40)
    for margin, out in ((0.0, True), (9.5, True), (10.0, False), (25.0, False)):
        assert outside_mask_share(P1[None], [A, B], masks(), margin_px=margin).outside.tolist() == [out], margin
    empty = {"a.png": np.zeros((H, W), bool)}  # no hair at all: nothing to be near
    assert outside_mask_share(P0[None], [A, B], empty, margin_px=5.0).outside.tolist() == [True]


def test_views_without_a_mask_judge_nothing_and_an_empty_cloud_has_share_zero() -> None:
    r = outside_mask_share(P1[None], [A, B], {"a.png": masks()["a.png"]})
    assert r.outside.tolist() == [False] and r.views.tolist() == [1]
    empty = outside_mask_share(np.zeros((0, 3)), [A, B], masks())
    assert empty.share == 0.0 and empty.outside.shape == (0,)


def test_bad_inputs_are_named() -> None:
    with pytest.raises(CloudCheckError, match="points must be"):
        outside_mask_share(np.zeros((3, 2)), [A, B], masks())
    with pytest.raises(CloudCheckError, match="finite"):
        outside_mask_share(np.array([[np.nan, 0.0, 1.0]]), [A, B], masks())
    with pytest.raises(CloudCheckError, match=r"mask of view b\.png has shape"):
        outside_mask_share(P0[None], [A, B], {"b.png": np.ones((10, 10), bool)})
    with pytest.raises(CloudCheckError, match=r"masks \[.c\.png.\] belong to no view"):
        outside_mask_share(P0[None], [A, B], {"c.png": np.ones((H, W), bool)})
    with pytest.raises(CloudCheckError, match="tolerance_mm"):
        outside_mask_share(P0[None], [A, B], masks(), tolerance_mm=-1.0)
    with pytest.raises(CloudCheckError, match="margin_px"):
        outside_mask_share(P0[None], [A, B], masks(), margin_px=float("inf"))
