"""Automatic hair segmentation: a drawn scene (fast) and a rendered synthetic shoot (slow, IoU floors)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.errors import ReconError
from recon.segment import SegmentationError, SegmentConfig, hair_cues, mask_iou, segment_hair, segment_hairs


def drawn_scene(seed: int = 0, h: int = 320, w: int = 240) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(image, plate, hair mask)``: a ring of drawn 1-px strands around a smooth face, smooth clothes, graded booth.

    The hair is a brown fill under ~900 anti-aliased strands (mostly vertical, some bending), dark and
    light; face and clothes are flat colours, so only the hair is textured. Image and plate get
    independent sensor noise, as real plates do.
    """
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    plate = np.empty((h, w, 3), np.float32)
    plate[...] = (150 + 30 * yy / h)[..., None] * np.array([1.0, 1.0, 0.97], np.float32)
    img = plate.copy()
    img[(yy > 250) & (np.abs(xx - w / 2) < 100)] = (90, 60, 40)
    face = ((xx - 120) / 38) ** 2 + ((yy - 150) / 50) ** 2 < 1
    img[face] = (120, 150, 210)
    hair = (((xx - 120) / 70) ** 2 + ((yy - 140) / 95) ** 2 < 1) & ~face
    strands = np.zeros((h, w, 3), np.float32)
    strands[...] = (30, 50, 80)
    for _ in range(900):
        x0, y0 = rng.uniform(0, w), rng.uniform(0, h)
        ang = np.pi / 2 + 0.3 * np.sin(x0 / 40) + rng.normal(0, 0.05)
        half = rng.uniform(15, 40)
        dx, dy = half * np.cos(ang), half * np.sin(ang)
        base = (30, 50, 80) if rng.random() < 0.5 else (70, 100, 140)
        f = float(rng.uniform(0.6, 1.6))
        colour = (base[0] * f, base[1] * f, base[2] * f)
        cv2.line(strands, (int(x0 - dx), int(y0 - dy)), (int(x0 + dx), int(y0 + dy)), colour, 1, cv2.LINE_AA)
    img[hair] = strands[hair]
    img = cv2.GaussianBlur(img, (0, 0), 0.5)

    def develop(a: np.ndarray) -> np.ndarray:
        return np.clip(a + rng.normal(0, 2.0, a.shape), 0, 255).astype(np.uint8)

    return develop(img), develop(plate), hair


# ---------------------------------------------------------------------------------------------- fast
def test_drawn_scene_with_and_without_plate() -> None:
    image, plate, truth = drawn_scene(0)
    with_plate = segment_hair(image, plate=plate)
    without = segment_hair(image)
    assert with_plate.shape == truth.shape and with_plate.dtype == bool
    # measured 0.87 / 0.81: the errors are a band of face skin along the hairline
    assert mask_iou(with_plate, truth) >= 0.8
    assert mask_iou(without, truth) >= 0.72
    # the smooth face and clothes stay out (beyond the hairline band)
    face_core = np.zeros_like(truth)
    cv2.ellipse(face_core.view(np.uint8), (120, 150), (25, 37), 0, 0, 360, 1, -1)
    for mask in (with_plate, without):
        assert mask[face_core].mean() < 0.01
        assert not mask[260:, :].any()


def test_segmentation_is_deterministic() -> None:
    image, plate, _ = drawn_scene(1)
    assert np.array_equal(segment_hair(image, plate=plate), segment_hair(image, plate=plate))


def test_many_views_on_threads_match_single_calls() -> None:
    scenes = [drawn_scene(seed, h=160, w=120) for seed in (4, 5)]
    images = [sc[0] for sc in scenes]
    plates = [scenes[0][1], None]
    before = cv2.getNumThreads()
    masks = segment_hairs(images, plates, workers=2)
    assert cv2.getNumThreads() == before
    for image, plate, mask in zip(images, plates, masks, strict=True):
        assert np.array_equal(mask, segment_hair(image, plate=plate))
    with pytest.raises(SegmentationError, match="plates"):
        segment_hairs(images, plates[:1])


def test_cues_label_hair_as_hair_and_the_rest_as_not() -> None:
    image, plate, truth = drawn_scene(2)
    cues = hair_cues(image, plate=plate)
    assert cues.foreground is not None and cues.labels.dtype == np.uint8
    # texture is in noise-floor multiples: the booth sits near 1, the drawn strands far above
    assert np.median(cues.texture[truth]) > 4 * np.median(cues.texture[~cues.foreground])
    sure_hair = cues.labels == cv2.GC_FGD
    # seeds lie on the hair or in the few pixels next to it that the texture's blur reaches
    assert sure_hair.any() and truth[sure_hair].mean() > 0.85
    near_truth = cv2.dilate(truth.astype(np.uint8), np.ones((13, 13), np.uint8)).astype(bool)
    assert near_truth[sure_hair].mean() > 0.99
    assert (cues.labels[~cues.foreground] == cv2.GC_BGD).all()
    assert hair_cues(image).foreground is None


def test_textureless_image_has_no_hair() -> None:
    rng = np.random.default_rng(3)
    flat = np.clip(np.full((120, 100, 3), 140.0) + rng.normal(0, 2, (120, 100, 3)), 0, 255).astype(np.uint8)
    assert not segment_hair(flat).any()
    assert not segment_hair(flat, plate=flat).any()


def test_mask_iou() -> None:
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    assert mask_iou(a, b) == 1.0
    a[:5] = True
    assert mask_iou(a, b) == 0.0
    b[:, :5] = True
    assert mask_iou(a, b) == pytest.approx(25 / 75)
    assert mask_iou(a.astype(np.uint8) * 255, a) == 1.0
    with pytest.raises(SegmentationError, match="shapes differ"):
        mask_iou(a, np.zeros((10, 11), bool))


def test_bad_inputs_and_config() -> None:
    image, plate, _ = drawn_scene(0, h=64, w=48)
    with pytest.raises(SegmentationError, match="plate shape"):
        segment_hair(image, plate=plate[:-1])
    with pytest.raises(SegmentationError, match="uint8 BGR"):
        segment_hair(image.astype(np.float32))
    with pytest.raises(SegmentationError, match="uint8 BGR"):
        segment_hair(image[..., 0])
    for bad in (
        {"median_ksize": 4},
        {"sure_texture": 1.0},
        {"grabcut_scale": 0.0},
        {"grabcut_iterations": 0},
        {"plate_threshold": -1.0},
        {"seed_open_radius": 2.5},
        {"floor_percentile": 100.0},
        {"texture_orientations": 2},
    ):
        with pytest.raises(SegmentationError) as info:
            SegmentConfig(**bad)
        assert isinstance(info.value, ReconError) and isinstance(info.value, ValueError)


# ---------------------------------------------------------------------------------------------- synthetic shoot
def render_small_shoot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2-camera 'wavy' synthetic shoot (20k strands), rendered once per test session and shared."""
    from studio.head import default_head
    from studio.shoot import write_synthetic_shoot
    from studio.styles import generate_style

    out = tmp_path_factory.getbasetemp() / "recon-h4-wavy-2cam"
    if not (out / "manifest.json").is_file():
        strands = generate_style("wavy", n_strands=20_000, seed=3)
        write_synthetic_shoot(out, strands, default_head().mesh(resolution_mm=6.0), seed=3, n_cameras=2, exist_ok=True)
    return out


@pytest.fixture(scope="module")
def small_shoot(tmp_path_factory: pytest.TempPathFactory):
    from recon.shoot import load_shoot

    return load_shoot(render_small_shoot(tmp_path_factory), verify_checksums=False)


@pytest.mark.slow
def test_synthetic_shoot_iou_floors(small_shoot) -> None:
    """Honest floors under the measured IoU of the two views.

    Measured: with plates 0.91 and 0.97 (pooled 0.95), without 0.90 and 0.96 (pooled 0.94).
    """
    inter = np.zeros(2)
    union = np.zeros(2)
    for cam in small_shoot.cameras:
        image, truth = small_shoot.read_image(cam), small_shoot.read_mask(cam)
        for j, mask in enumerate((segment_hair(image, plate=small_shoot.read_plate(cam)), segment_hair(image))):
            assert mask_iou(mask, truth) >= (0.85, 0.8)[j], f"view {cam.name}, {'with' if j == 0 else 'without'} plate"
            inter[j] += np.count_nonzero(mask & truth)
            union[j] += np.count_nonzero(mask | truth)
    pooled = inter / union
    assert pooled[0] >= 0.9
    assert pooled[1] >= 0.85


# ---------------------------------------------------------------------------------------------- textured booth
def textured_booth_view(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 192×288 crop of a rig view (the rig's focal length, so strands and weave have their photo size) of a
    hemisphere of hair over an ellipsoid head, in the plain or the textured booth: developed (noise, JPEG) photo,
    plate (its own noise draw) and truth hair mask."""
    from tests.studio.test_render import _egl_works, ellipsoid, hemisphere_strands

    if not _egl_works():
        pytest.skip("no headless EGL OpenGL context")
    from studio import render
    from studio.camera import develop, encode_jpeg
    from studio.rig import make_rig
    from tests.studio.test_render_textures import crop_camera

    look = render.StudioLook(texture=render.StudioTextures(kind=kind, seed=5))
    camera, image = crop_camera(make_rig(seed=11).cameras[18], 192, 288)
    with render.HairRenderer(hemisphere_strands(3000), ellipsoid(), width=192, height=288, seed=3, studio=look) as rend:
        out = rend.render(camera, image)
        plate = rend.render_plate(camera, image)

    def photo(linear: np.ndarray, seed: int) -> np.ndarray:
        jpeg = encode_jpeg(develop(linear, rng=np.random.default_rng(seed), studio=look), quality=look.jpeg_quality)
        return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)

    return photo(out.linear, 1), photo(plate, 2), out.mask


def test_textured_booth_with_plate_keeps_the_noise_floor_and_the_hair() -> None:
    """A patterned wall must not raise the noise floor when a plate says where the wall is: the floor comes from
    the photo-minus-plate difference, in which the wall cancels. Measured: IoU 0.90 plain and textured, floors
    0.0072 / 0.0076 (before, the frame's 25th percentile: 0.017 / 0.042, IoU 0.71 / 0.13)."""
    floors = {}
    for kind in ("plain", "textured"):
        image, plate, truth = textured_booth_view(kind)
        assert 0.2 < (~truth).mean() and truth.mean() > 0.3
        cues = hair_cues(image, plate=plate)
        floors[kind] = cues.floor
        assert mask_iou(segment_hair(image, plate=plate), truth) >= 0.8, kind
    assert floors["textured"] < 1.3 * floors["plain"], floors
