"""2D orientation maps: gratings and drawn lines with known angles (fast), a rendered synthetic view (slow)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from recon.errors import ReconError
from recon.orient2d import (
    OrientationError,
    OrientationFileMissing,
    OrientationMap,
    OrientConfig,
    angular_difference,
    confidence_path,
    filter_bank,
    load_orientation_map,
    orientation_map,
    orientation_maps,
    orientation_preview,
    save_orientation_map,
)
from tests.recon.test_segment import render_small_shoot


def grating(theta: float, *, h: int = 96, w: int = 96, period: float = 4.0, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """``(h, w)`` uint8 stripes running along direction ``theta`` (rad from +u toward +v), plus Gaussian noise."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
    across = -x * math.sin(theta) + y * math.cos(theta)
    img = 128 + 60 * np.cos(2 * math.pi * across / period)
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def interior(shape: tuple[int, int], border: int = 16) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[border:-border, border:-border] = True
    return m


# ---------------------------------------------------------------------------------------------- fast
@pytest.mark.parametrize("theta", [0.0, 0.3, math.pi / 4, 1.0, math.pi / 2, 2.0, 2.9, math.pi - 0.02])
def test_grating_angle_is_recovered_to_sub_bin_precision(theta: float) -> None:
    """Bins are 5.6° apart; the parabola through the peak bin gets well under one on a grating of the kernels'
    own period (measured <= 0.5°) and still under 1.5° on a 4-px one (measured <= 1.3°)."""
    for period, bound in ((OrientConfig().wavelength, 1.0), (4.0, 1.5)):
        omap = orientation_map(np.dstack([grating(theta, period=period)] * 3))
        inside = interior(omap.shape)
        err = np.degrees(angular_difference(omap.angle[inside], theta))
        assert np.median(err) < bound, period
    assert omap.angle.dtype == np.float32 and omap.confidence.dtype == np.float32
    assert omap.angle.min() >= 0 and omap.angle.max() < math.pi
    assert 0 <= omap.confidence.min() and omap.confidence.max() <= 1


def test_drawn_lines_pin_the_angle_convention() -> None:
    """θ is measured from +u (right) toward +v (down): a line to the lower right is π/4, to the upper right 3π/4."""
    img = np.full((120, 240), 200, np.uint8)
    for x in range(0, 120, 5):
        cv2.line(img, (x - 60, 0), (x + 60, 120), 60, 1, cv2.LINE_AA)  # down-right
        cv2.line(img, (120 + x - 60, 120), (120 + x + 60, 0), 60, 1, cv2.LINE_AA)  # up-right
    omap = orientation_map(img)
    left, right = np.zeros(img.shape, bool), np.zeros(img.shape, bool)
    left[30:90, 20:100] = True
    right[30:90, 140:220] = True
    assert np.median(np.degrees(angular_difference(omap.angle[left], math.pi / 4))) < 2
    assert np.median(np.degrees(angular_difference(omap.angle[right], 3 * math.pi / 4))) < 2


def test_mask_restricts_the_maps() -> None:
    img = grating(1.0, h=80, w=120)
    mask = np.zeros(img.shape, bool)
    mask[20:60, 30:70] = True
    omap = orientation_map(img, mask=mask)
    assert (omap.confidence[~mask] == 0).all() and (omap.angle[~mask] == 0).all()
    assert (omap.confidence[mask] > 0).mean() > 0.99
    assert np.array_equal(omap.valid, omap.confidence > 0)
    # the crop margin keeps every pass exact: a frame that ends right at the margin (its border reflected)
    # gives the same map inside the mask as a frame with real context beyond
    big = grating(1.0, h=140, w=160, noise=10.0)
    big_mask = np.zeros(big.shape, bool)
    big_mask[50:90, 60:100] = True
    k = 50 - OrientConfig().margin
    a = orientation_map(big, mask=big_mask)
    b = orientation_map(big[k:-k, k + 10 : -k - 10], mask=big_mask[k:-k, k + 10 : -k - 10])
    inside = big_mask[k:-k, k + 10 : -k - 10]
    assert np.allclose(a.angle[k:-k, k + 10 : -k - 10][inside], b.angle[inside], atol=1e-5)
    assert np.allclose(a.confidence[k:-k, k + 10 : -k - 10][inside], b.confidence[inside], atol=1e-5)
    j = 48  # a frame 2 px around the mask: the bank's reflected border reaches into it
    short = orientation_map(big[j:-j, j + 10 : -j - 10], mask=big_mask[j:-j, j + 10 : -j - 10])
    assert not np.allclose(a.confidence[j:-j, j + 10 : -j - 10], short.confidence, atol=1e-3)
    empty = orientation_map(img, mask=np.zeros(img.shape, bool))
    assert not empty.confidence.any() and not empty.angle.any()


def rings(*, size: int = 160, spacing: float = 3.0, noise: float = 15.0, seed: int = 0) -> tuple[np.ndarray, ...]:
    """Concentric one-pixel rings ``spacing`` px apart around the image centre, anti-aliased (4x4 supersampled).

    Returns the ``(size, size)`` uint8 image, the analytic tangent angle of the ring through each pixel
    centre (rad from +u toward +v, ``(size, size)`` float64) and each pixel centre's radius (px).
    """
    ss = 4
    y, x = (np.mgrid[0 : size * ss, 0 : size * ss] + 0.5) / ss
    c = size / 2
    r = np.hypot(x - c, y - c)
    line = (np.abs((r + spacing / 2) % spacing - spacing / 2) <= 0.5).astype(np.float64)
    img = 80 + 120 * line.reshape(size, ss, size, ss).mean(axis=(1, 3))
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    yc, xc = np.mgrid[0:size, 0:size] + 0.5
    tangent = np.mod(np.arctan2(yc - c, xc - c) + math.pi / 2, math.pi)
    return np.clip(img, 0, 255).astype(np.uint8), tangent, np.hypot(xc - c, yc - c)


@pytest.mark.parametrize("spacing", [3.0, 4.0])
def test_tight_arcs_keep_their_analytic_tangent(spacing: float) -> None:
    """Ringlet-like curvature is no problem for the bank: rings of 6–15 px radius measured 2.0° / 1.9° median
    error for 3 / 4 px spacing (the λ = 4 bank of Luo/Chai 1.1° / 1.3°), wider rings 0.3–0.7°. (The synthetic
    ringlets' projected coils bend to ~2.4 px radius only at their turning points, a few pixels each.)"""
    img, tangent, radius = rings(spacing=spacing)
    omap = orientation_map(img)
    err = np.degrees(angular_difference(omap.angle, tangent))
    assert np.median(err[(radius >= 6) & (radius < 15)]) < 3.0
    assert np.median(err[(radius >= 15) & (radius < 60)]) < 1.2


def test_coarse_shading_does_not_steer_the_angle() -> None:
    """Fine strands under a strong coarser brightness pattern, as curls' coils make (module docstring).

    3-px strands at 0.4 rad under an 8-px grating 60° off, of more contrast: the λ = 3 bank ignores the
    grating (measured 0.0°); the λ = 4 one of Luo/Chai, whose pass band reaches 8-px periods, is pulled off
    (measured 9.3°).
    """
    y, x = np.mgrid[0:128, 0:128].astype(np.float64) + 0.5
    theta, shade = 0.4, 0.4 + math.pi / 3
    img = 128 + 30 * np.cos(2 * math.pi * (-x * math.sin(theta) + y * math.cos(theta)) / 3.0)
    img += 40 * np.cos(2 * math.pi * (-x * math.sin(shade) + y * math.cos(shade)) / 8.0)
    img = np.clip(img + np.random.default_rng(3).normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    inside = interior(img.shape)
    errs = []
    for cfg in (OrientConfig(), OrientConfig(wavelength=4.0, sigma_along=4.0, refine_sigma=2.0)):
        omap = orientation_map(img, config=cfg)
        errs.append(float(np.median(np.degrees(angular_difference(omap.angle[inside], theta)))))
    assert errs[0] < 1.0
    assert errs[1] > 3.0  # what the default's shorter wavelength is for


def test_confidence_separates_strands_from_noise() -> None:
    rng = np.random.default_rng(5)
    img = grating(1.2, h=96, w=192, noise=4.0)
    img[:, 96:] = np.clip(128 + rng.normal(0, 25, (96, 96)), 0, 255).astype(np.uint8)
    omap = orientation_map(img)
    stripes = np.median(omap.confidence[16:-16, 16:80])
    noise = np.median(omap.confidence[16:-16, 112:-16])
    assert stripes > 4 * noise


def test_refinement_reduces_the_error_on_a_noisy_grating() -> None:
    img = grating(0.7, noise=45.0, seed=2)
    inside = interior(img.shape)
    errs = []
    for it in (0, 2):
        omap = orientation_map(img, config=OrientConfig(iterations=it))
        errs.append(np.median(np.degrees(angular_difference(omap.angle[inside], 0.7))))
    assert errs[1] < 0.7 * errs[0]


def test_grey_colour_and_float_inputs_agree() -> None:
    g = grating(2.2, h=64, w=64)
    a = orientation_map(g)
    b = orientation_map(np.dstack([g] * 3))
    c = orientation_map(g.astype(np.float32) / 255)
    for other in (b, c):
        assert np.allclose(angular_difference(a.angle, other.angle), 0, atol=1e-4)
        assert np.allclose(a.confidence, other.confidence, atol=1e-5)


def test_many_views_on_threads_match_single_calls() -> None:
    images = [grating(t, h=64, w=80) for t in (0.2, 1.4, 2.6)]
    masks = [None, interior((64, 80)), None]
    before = cv2.getNumThreads()
    maps = orientation_maps(images, masks, workers=2)
    assert cv2.getNumThreads() == before
    for img, m, omap in zip(images, masks, maps, strict=True):
        one = orientation_map(img, mask=m)
        assert np.array_equal(one.angle, omap.angle) and np.array_equal(one.confidence, omap.confidence)
    with pytest.raises(OrientationError, match="masks"):
        orientation_maps(images, masks[:2])


def test_angular_difference_is_sign_free() -> None:
    a = np.array([0.0, 0.0, 0.1, 3.0, -0.2, 7.0])
    b = np.array([math.pi - 0.1, math.pi / 2, 0.1 + math.pi, 0.2, 0.2, 7.0 + 5 * math.pi])
    d = angular_difference(a, b)
    assert np.allclose(d, [0.1, math.pi / 2, 0.0, math.pi - 2.8, 0.4, 0.0], atol=1e-9)
    assert d.dtype == np.float64 and (d >= 0).all() and (d <= math.pi / 2).all()
    assert angular_difference(np.float32(1.0), np.float32(2.0)).dtype == np.float32


def test_filter_bank_shape_and_zero_mean() -> None:
    cfg = OrientConfig()
    bank = filter_bank(cfg)
    assert bank.shape == (32, 2 * cfg.radius + 1, 2 * cfg.radius + 1) and bank.dtype == np.float32
    assert np.allclose(bank.sum(axis=(1, 2)), 0, atol=1e-5)
    # kernel 16 (θ = π/2, vertical strands) is kernel 0 (horizontal) with rows and columns swapped
    assert np.allclose(bank[16], bank[0].T, atol=1e-6)


def test_save_and_load_round_trip(tmp_path) -> None:
    img = grating(0.4, h=64, w=72)
    mask = interior(img.shape, 8)
    omap = orientation_map(img, mask=mask)
    path, cpath = save_orientation_map(tmp_path / "pos07_SN1.png", omap)
    assert cpath == confidence_path(path) == tmp_path / "pos07_SN1.conf.png"
    for p in (path, cpath):
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == img.shape
    back = load_orientation_map(path)
    assert np.array_equal(back.valid, omap.valid)
    assert angular_difference(back.angle, omap.angle).max() < 1e-4
    assert np.abs(back.confidence - omap.confidence).max() <= 0.5 / 65535 + 1e-7


def test_file_errors(tmp_path) -> None:
    omap = orientation_map(grating(1.0, h=32, w=32))
    with pytest.raises(OrientationError, match=r"\.png"):
        save_orientation_map(tmp_path / "x.jpg", omap)
    path, cpath = save_orientation_map(tmp_path / "v.png", omap)
    cpath.unlink()
    with pytest.raises(OrientationFileMissing) as info:
        load_orientation_map(path)
    assert isinstance(info.value, FileNotFoundError) and isinstance(info.value, ReconError)
    cv2.imwrite(str(cpath), np.zeros((32, 33), np.uint16))
    with pytest.raises(OrientationError, match="confidence"):
        load_orientation_map(path)
    cv2.imwrite(str(cpath), np.zeros((32, 32), np.uint8))
    with pytest.raises(OrientationError, match="16-bit"):
        load_orientation_map(path)
    with pytest.raises(OrientationError, match="differ"):
        orientation_map(np.zeros((32, 32), np.uint8), mask=np.ones((31, 32), bool))


def test_preview() -> None:
    img = grating(1.0, h=48, w=64)
    mask = interior(img.shape, 8)
    omap = orientation_map(img, mask=mask)
    pic = orientation_preview(omap)
    assert pic.shape == (48, 64, 3) and pic.dtype == np.uint8
    assert (pic[~mask] == 0).all() and pic[mask].max() > 100
    over = orientation_preview(omap, np.dstack([img] * 3))
    assert over.shape == (48, 64, 3) and over[~mask].max() > 0  # the photo shows through where there is no hair
    with pytest.raises(OrientationError):
        orientation_preview(omap, np.zeros((10, 10, 3), np.uint8))


def test_config_and_map_validation() -> None:
    for bad in ({"n_orientations": 16}, {"iterations": -1}, {"sigma_along": 0.0}, {"confidence_percentile": 20.0}):
        with pytest.raises(OrientationError) as info:
            OrientConfig(**bad)
        assert isinstance(info.value, ValueError)
    with pytest.raises(OrientationError, match="float32"):
        OrientationMap(np.zeros((2, 2)), np.zeros((2, 2), np.float32))
    with pytest.raises(OrientationError, match="equal"):
        OrientationMap(np.zeros((2, 2), np.float32), np.zeros((2, 3), np.float32))


# ---------------------------------------------------------------------------------------------- synthetic shoot
@pytest.mark.slow
def test_synthetic_view_accuracy(tmp_path_factory) -> None:
    """Median error <= 10° on the confident half of the true hair (measured 3.2° and 4.5° on the two views).

    "High confidence" = the top 50 % by confidence among the true-mask pixels with a ground-truth angle.
    With the automatic mask (plate) the same pixels measure the same error.
    """
    from recon.segment import segment_hair
    from recon.shoot import load_shoot

    shoot = load_shoot(render_small_shoot(tmp_path_factory), verify_checksums=False)
    for cam in shoot.cameras:
        image, truth = shoot.read_image(cam), shoot.read_mask(cam)
        angle, valid = shoot.read_orientation(cam)
        for mask in (truth, segment_hair(image, plate=shoot.read_plate(cam))):
            omap = orientation_map(image, mask=mask)
            sel = truth & valid & (omap.confidence > 0)
            conf = omap.confidence[sel]
            err = np.degrees(angular_difference(omap.angle[sel], angle[sel]))
            top = conf >= np.median(conf)
            assert np.median(err[top]) <= 10.0, cam.name
            assert np.median(err[top]) < np.median(err)  # confidence ranks the estimates
