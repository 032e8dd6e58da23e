"""Strand colour from the photos: robust medians in CIELAB, occlusion by the views' hair depth."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.strands import StrandSet
from recon.colmap_model import Camera, Image, rotmat_to_qvec
from recon.colour import ColourConfig, ColourView, hair_colour_name, lab_to_linear, linear_to_lab, sample_strand_colours
from recon.mvs import DepthMap
from tests.recon.test_mvs import look_at

W, H, F = 320, 320, 900.0
AUBURN, BLONDE = np.array([120, 50, 30]), np.array([225, 195, 125])  # sRGB 0..255


def _camera(i: int, az_deg: float) -> tuple[Camera, Image]:
    az = np.radians(az_deg)
    c = 1000.0 * np.array([np.sin(az), 0.05, np.cos(az)])
    r = look_at(c, np.zeros(3))
    return Camera(i, "PINHOLE", W, H, np.array([F, F, W / 2, H / 2])), Image(i, rotmat_to_qvec(r), -r @ c, i, f"v{i}.png")


def _strands() -> tuple[StrandSet, np.ndarray]:
    """40 vertical strands in a sheet facing +z: the left half auburn, the right half blonde."""
    x = np.linspace(-80, 80, 40)
    t = np.linspace(0, 120, 30)
    pts = np.stack([np.repeat(x, len(t)), np.tile(60 - t, len(x)), np.zeros(len(x) * len(t))], axis=1)
    colour = np.where((x < 0)[:, None], AUBURN, BLONDE)
    return StrandSet.from_counts(pts, [len(t)] * len(x)), colour


def _render(strands: StrandSet, colour: np.ndarray, cam: Camera, im: Image, *, highlight: bool = False) -> ColourView:
    """A photo of the strands (dense dots of their colour on grey), and its hair mask."""
    bgr = np.full((H, W, 3), 90, np.uint8)
    dense = strands.resample(spacing=0.3)
    px, _ = im.project(cam, dense.points)
    ids = np.repeat(np.arange(strands.n_strands), dense.counts)
    c, r = np.floor(px[:, 0]).astype(int), np.floor(px[:, 1]).astype(int)
    for dx in (-1, 0, 1):
        ok = (c + dx >= 0) & (c + dx < W) & (r >= 0) & (r < H)
        bgr[r[ok], c[ok] + dx] = colour[ids[ok]][:, ::-1]
    if highlight:  # a specular band across the middle third of the image
        bgr[H // 3: 2 * H // 3] = 255
    return ColourView(im.name, cam, im, bgr, mask=(bgr != 90).any(axis=2))


def test_lab_round_trip_and_names() -> None:
    rgb = np.random.default_rng(0).random((50, 3))
    np.testing.assert_allclose(lab_to_linear(linear_to_lab(rgb)), rgb, atol=1e-6)
    assert hair_colour_name(np.array([12.0, 1.0, 2.0])) == "black"
    assert hair_colour_name(np.array([75.0, 3.0, 25.0])) == "blonde"
    assert hair_colour_name(np.array([40.0, 30.0, 25.0])) == "red"


def test_each_strand_gets_its_colour_despite_a_highlighted_view() -> None:
    strands, colour = _strands()
    views = [_render(strands, colour, *_camera(i + 1, az), highlight=(i == 1)) for i, az in enumerate((-20.0, 0.0, 20.0))]
    got = sample_strand_colours(strands, views, config=ColourConfig(samples=8, skip_root=0.0))
    assert got.seen.all()
    truth = linear_to_lab(((colour / 255.0 + 0.055) / 1.055) ** 2.4)
    delta_e = np.linalg.norm(linear_to_lab(got.rgb) - truth, axis=1)
    assert np.median(delta_e) < 3.0 and delta_e.max() < 12.0
    assert got.report["views_used"] == 3 and got.report["strands_seen"] == 1.0


def test_a_strand_behind_the_hair_surface_is_not_coloured_by_the_one_in_front() -> None:
    cam, im = _camera(1, 0.0)
    t = np.linspace(0, 100, 20)
    front = np.stack([np.zeros_like(t), 50 - t, np.full_like(t, 30.0)], axis=1)
    back = front * [1, 1, 0]  # 30 mm behind, exactly hidden
    aside = front + np.array([60.0, 0, -30.0])
    strands = StrandSet.from_list([front, back, aside])
    colour = np.array([AUBURN, BLONDE, BLONDE])
    view = _render(StrandSet.from_list([front, aside]), colour[[0, 2]], cam, im)
    # the view's hair depth: the camera depth of what it saw (the front and side strands)
    seen_pts = StrandSet.from_list([front, aside]).resample(spacing=0.3).points
    px, z = im.project(cam, seen_pts)
    depth = np.zeros((H, W), np.float32)
    depth[np.floor(px[:, 1]).astype(int), np.floor(px[:, 0]).astype(int)] = z
    dm = DepthMap(im.name, depth, np.zeros((H, W), np.float32), np.zeros((H, W, 3), np.float32), cam, im)
    with_depth = sample_strand_colours(strands, [ColourView(im.name, cam, im, view.bgr, depth=dm)])
    assert with_depth.seen.tolist() == [True, False, True]
    # hidden: it takes its nearest seen neighbour's colour (the front strand's root is nearest)
    without = sample_strand_colours(strands, [ColourView(im.name, cam, im, view.bgr, mask=view.mask)])
    assert without.seen.tolist() == [True, True, True]  # a mask alone cannot tell


def test_no_view_sees_anything() -> None:
    strands, _ = _strands()
    cam, im = _camera(1, 180.0 + 90.0)
    blank = ColourView("v", cam, im, np.zeros((H, W, 3), np.uint8), mask=np.zeros((H, W), bool))
    got = sample_strand_colours(strands, [blank])
    assert not got.seen.any() and np.isfinite(got.rgb).all()


def test_config_is_checked() -> None:
    with pytest.raises(Exception, match="samples"):
        ColourConfig(samples=0)


def test_group_median_against_numpy() -> None:
    from recon.colour import _group_median

    rng = np.random.default_rng(5)
    groups = rng.integers(0, 50, 3000)
    groups[groups == 7] = 8  # group 7 gets no value
    values = np.stack([rng.uniform(0, 100, 3000), rng.uniform(-100, 100, 3000), rng.uniform(-100, 100, 3000)], axis=1)
    med, counts = _group_median(values, groups, 50)
    assert counts[7] == 0 and np.isnan(med[7]).all()
    for g in (0, 8, 49):
        vals = np.sort(values[groups == g], axis=0)
        np.testing.assert_allclose(med[g], vals[(len(vals) - 1) // 2], atol=0.006)  # the lower median, to 0.01
