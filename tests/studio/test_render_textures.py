"""The textured booth (StudioTextures): the plain look unchanged, oriented structure on the backdrop that the
clean plate shares, patterned clothes below the clothes line, brows, determinism by seed."""

from __future__ import annotations

import numpy as np
import pytest

from recon.colmap_model import Camera, Image
from studio.rig import make_rig
from tests.studio.test_render import _egl_works, ellipsoid, hemisphere_strands

render = pytest.importorskip("studio.render")

pytestmark = pytest.mark.skipif(not _egl_works(), reason="no headless EGL OpenGL context")

TEXTURED = render.StudioTextures(kind="textured", seed=5)


def look(texture=None) -> object:
    return render.StudioLook() if texture is None else render.StudioLook(texture=texture)


def crop_camera(rc, width: int = 144, height: int = 216) -> tuple[Camera, Image]:
    """The rig camera's centre crop: its focal length (so the pixel footprint of a real shot), a small image
    around its principal ray, which points at the head."""
    fx, fy = rc.camera.focal
    return Camera(1, "PINHOLE", width, height, [fx, fy, width / 2, height / 2]), rc.image


def scaled_camera(rc, scale: float) -> tuple[Camera, Image]:
    """The whole rig view at ``scale`` of its resolution."""
    fx, fy = rc.camera.focal
    cx, cy = rc.camera.principal_point
    w, h = round(rc.camera.width * scale), round(rc.camera.height * scale)
    return Camera(1, "PINHOLE", w, h, [fx * scale, fy * scale, cx * scale, cy * scale]), rc.image


def structure(gray: np.ndarray, *, box: int = 5) -> tuple[float, float]:
    """Edge energy (mean squared gradient / mean intensity², 1/px²) and the energy-weighted coherence
    ``(λ1 - λ2) / (λ1 + λ2)`` of the structure tensor (box-smoothed over ``box`` px)."""
    from scipy.ndimage import uniform_filter

    gy, gx = np.gradient(gray.astype(np.float64))
    jxx, jyy, jxy = (uniform_filter(a, box) for a in (gx * gx, gy * gy, gx * gy))
    trace = jxx + jyy
    diff = np.sqrt((jxx - jyy) ** 2 + 4 * jxy**2)
    energy = float(np.mean(gx * gx + gy * gy) / np.mean(gray) ** 2)
    coherence = float(diff.sum() / max(trace.sum(), 1e-30))
    return energy, coherence


# ---------------------------------------------------------------------------------------------- settings
def test_textures_are_validated():
    from studio.errors import StudioError

    with pytest.raises(StudioError, match="kind"):
        render.StudioTextures(kind="fancy")
    with pytest.raises(StudioError, match="clothes_pattern"):
        render.StudioTextures(clothes_pattern="plaid")
    with pytest.raises(StudioError, match="backdrop_contrast"):
        render.StudioTextures(backdrop_contrast=1.5)
    with pytest.raises(StudioError, match="clothes_period_mm"):
        render.StudioTextures(clothes_period_mm=0.0)
    with pytest.raises(StudioError, match="backdrop_strips"):
        render.StudioTextures(backdrop_strips=-1)
    with pytest.raises(StudioError, match="texture"):
        render.StudioLook(texture="textured")


def test_plain_kind_ignores_every_other_setting():
    """kind="plain" is the flat booth to the bit, whatever the other knobs say (so the default look, the one of
    every existing shoot and figure, does not move)."""
    rc = make_rig(seed=3).cameras[18]
    camera, image = scaled_camera(rc, 1 / 6)
    knobs = render.StudioTextures(kind="plain", seed=9, backdrop_contrast=1.0, backdrop_strips=200, clothes_contrast=1.0,
                                  clothes_pattern="knit", skin_contrast=1.0, brows=1.0)  # fmt: skip
    body = ellipsoid((80, 260, 80), centre=(0, -120, 0))
    views = []
    for texture in (None, knobs):
        with render.HairRenderer(hemisphere_strands(300), body, width=camera.width, height=camera.height,
                                 studio=look(texture)) as rend:  # fmt: skip
            views.append((rend.render(camera, image), rend.render_plate(camera, image)))
    (a, plate_a), (b, plate_b) = views
    for name in ("linear", "coverage", "mask", "angle", "depth"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    np.testing.assert_array_equal(plate_b, plate_a)


# ---------------------------------------------------------------------------------------------- backdrop
def test_textured_backdrop_has_oriented_structure_the_plain_one_lacks():
    """Behind the head, at a real shot's pixel footprint, the textured wall holds strong oriented edges: its edge
    energy is far above the plain wall's (smooth shading and the odd panel seam) and its structure tensor is
    coherent (lines, not isotropic noise)."""
    rig = make_rig(seed=1)
    for i in (5, 18, 30, 47):
        camera, image = crop_camera(rig.cameras[i])
        gray = {}
        for name, texture in (("plain", None), ("textured", TEXTURED)):
            with render.HairRenderer(None, None, width=camera.width, height=camera.height, studio=look(texture)) as rend:
                gray[name] = rend.render_plate(camera, image).mean(axis=2)
        e_plain, _ = structure(gray["plain"])
        e_tex, coherence = structure(gray["textured"])
        assert e_tex > 1e-3 and e_tex > 30 * e_plain, (i, e_plain, e_tex)
        assert coherence > 0.5, (i, coherence)
        assert 0.5 < gray["textured"].mean() / gray["plain"].mean() < 1.5  # the same booth, its brightness kept


def test_textured_plate_is_exactly_the_background_of_the_photo():
    rc = make_rig(seed=11).cameras[18]
    camera, image = crop_camera(rc, 192, 288)
    with render.HairRenderer(hemisphere_strands(800), ellipsoid(), width=camera.width, height=camera.height, seed=3,
                             studio=look(TEXTURED)) as rend:  # fmt: skip
        out = rend.render(camera, image)
        plate = rend.render_plate(camera, image)
        again = rend.render(camera, image)  # a second photo: the plate cache is not what makes them agree
    bg = out.coverage == 0
    assert 0.2 < bg.mean() < 0.95 and out.mask.any()
    np.testing.assert_array_equal(out.linear[bg], plate[bg])
    np.testing.assert_array_equal(again.linear, out.linear)
    assert structure(plate.mean(axis=2))[0] > 1e-3  # a textured plate, not the flat one
    # the texture is a function of the ray: another renderer (no hair, no mesh) draws the same plate
    with render.HairRenderer(None, None, width=camera.width, height=camera.height, studio=look(TEXTURED)) as bare:
        np.testing.assert_array_equal(bare.render_plate(camera, image), plate)


def test_textured_subject_before_a_plain_backdrop():
    """No backdrop contrast and no strips: the textured look's booth is the plain one to the bit (the subject alone
    textured, for telling what the backdrop does from what the clothes do)."""
    texture = render.StudioTextures(kind="textured", backdrop_contrast=0.0, backdrop_strips=0)
    for i in (18, 60):  # behind the head: the wall, and the floor from the top ring
        camera, image = crop_camera(make_rig(seed=1).cameras[i], 96, 144)
        plates = []
        for t in (None, texture, TEXTURED):
            with render.HairRenderer(None, None, width=camera.width, height=camera.height, studio=look(t)) as rend:
                plates.append(rend.render_plate(camera, image))
        np.testing.assert_array_equal(plates[1], plates[0])
        assert not np.array_equal(plates[2], plates[0])


def test_textures_are_deterministic_by_seed():
    camera, image = crop_camera(make_rig(seed=1).cameras[30])
    plates = []
    for seed in (5, 5, 6):
        texture = render.StudioTextures(kind="textured", seed=seed)
        with render.HairRenderer(None, None, width=camera.width, height=camera.height, studio=look(texture)) as rend:
            plates.append(rend.render_plate(camera, image))
    np.testing.assert_array_equal(plates[0], plates[1])
    assert np.abs(plates[0] - plates[2]).mean() > 0.01 * plates[0].mean()


# ---------------------------------------------------------------------------------------------- clothes and skin
def front_body_view(texture, *, width: int = 96, height: int = 144) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tall ellipsoid 'body' (y from -380 to 140 mm, the face side at +z) seen from the front at 1.2 m:
    ``(H, W)`` luminance, world y of each pixel's surface point and the mesh coverage."""
    from tests.studio.test_render import front_camera

    full, image = front_camera(1200.0)
    s = width / full.width
    fx, fy = full.focal
    camera = Camera(1, "PINHOLE", width, height, [fx * s, fy * s, width / 2, height * 0.35])
    with render.HairRenderer(None, ellipsoid((80, 260, 80), centre=(0, -120, 0)), width=width, height=height,
                             studio=look(texture)) as rend:  # fmt: skip
        out = rend.render(camera, image)
    rows, cols = np.mgrid[0:height, 0:width] + 0.5
    cx, cy = camera.principal_point
    xc = np.stack([(cols - cx) / camera.focal[0], (rows - cy) / camera.focal[1], np.ones_like(rows)], -1) * out.depth[..., None]
    world = (xc - image.tvec) @ image.rotation  # R^T (x - t), row vectors
    return out.linear.mean(axis=2), world[..., 1], out.coverage


@pytest.mark.parametrize(("pattern", "period"), [("stripes", 16.0), ("knit", 32.0)])
def test_clothes_are_patterned_below_the_clothes_line(pattern, period):
    """Below ``clothes_below_y`` the textured body wears a pattern (strong gradients where the plain cloth is
    flat but for its shading; stripes are horizontal: their gradients point along the image's v); above the
    collar the skin stays near its flat shade. (A knit's stitches are finer than the stripes: at this test's
    3 mm pixels its period is doubled, or the stitches would fade to their mean as they should.)"""
    from scipy.ndimage import binary_erosion

    texture = render.StudioTextures(kind="textured", clothes_pattern=pattern, clothes_period_mm=period)
    y0 = render.StudioLook().clothes_below_y
    grad = {}
    for name, tex in (("plain", None), ("textured", texture)):
        lum, y, cover = front_body_view(tex, width=192, height=288)
        gv, gu = np.gradient(lum)
        core = binary_erosion(cover == 1)  # away from the silhouette
        clothes = core & (y < y0 - 40) & (y > -330)
        skin = core & (y > y0 + 20) & (y < 10)
        assert clothes.sum() > 1000 and skin.sum() > 300
        grad[name] = {
            "clothes_v": np.abs(gv[clothes]).mean(),
            "clothes_u": np.abs(gu[clothes]).mean(),
            "skin": np.hypot(gu, gv)[skin].mean(),
        }
    assert grad["textured"]["clothes_v"] > 5 * grad["plain"]["clothes_v"], grad
    if pattern == "stripes":
        assert grad["textured"]["clothes_v"] > 3 * grad["textured"]["clothes_u"], grad
    else:  # knit: chevrons and columns, edges in every direction
        assert grad["textured"]["clothes_u"] > 5 * grad["plain"]["clothes_u"], grad
    assert grad["textured"]["skin"] < 1.2 * grad["plain"]["skin"], grad  # no pattern above the clothes line


def test_brows_darken_the_face_above_the_eyes():
    """The brows are dark strokes over x in ±(11..51) mm, y ≈ 27-33 mm on the face; the forehead above stays skin."""
    with_brows = render.StudioTextures(kind="textured", brows=0.75, skin_contrast=0.0)
    without = render.StudioTextures(kind="textured", brows=0.0, skin_contrast=0.0)
    lum_b, y, cover = front_body_view(with_brows, width=192, height=288)
    lum_n, _, _ = front_body_view(without, width=192, height=288)
    brow = (cover == 1) & (np.abs(y - 31.0) < 2.0)
    forehead = (cover == 1) & (y > 50) & (y < 70)
    ratio = lum_b / np.maximum(lum_n, 1e-6)
    assert brow.sum() > 20
    assert np.percentile(ratio[brow], 10) < 0.6  # dark strokes
    np.testing.assert_allclose(ratio[forehead], 1.0, atol=1e-3)
