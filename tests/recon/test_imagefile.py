"""Image size and decoding agree on EXIF orientation: pixels are used as the sensor stored them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.colmap_model import Camera, ColmapModel, Image
from recon.dataset import read_bgr
from recon.imagefile import image_size, imdecode, imread
from recon.shoot import ShootWriter, image_name, load_shoot
from tests.exif import with_exif_orientation

W, H = 64, 40  # landscape sensor frame; a portrait-mounted camera tags it Orientation=6


def _photo(seed: int = 0) -> tuple[np.ndarray, bytes]:
    img = np.random.default_rng(seed).integers(0, 255, (H, W, 3), dtype=np.uint8)
    img[:, : W // 4] = (0, 0, 255)  # a red left edge: a rotated decode moves it to the top
    ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return img, jpg.tobytes()


@pytest.mark.parametrize("byte_order", ["II", "MM"])
def test_orientation_6_is_honoured_by_opencv_by_default(tmp_path: Path, byte_order: str) -> None:
    """The tag is real: OpenCV's default decode turns the frame upright — the disagreement recon.imagefile avoids."""
    _, jpg = _photo()
    p = tmp_path / "portrait.jpg"
    p.write_bytes(with_exif_orientation(jpg, 6, byte_order=byte_order))
    assert cv2.imread(str(p), cv2.IMREAD_COLOR).shape[:2] == (W, H)
    assert cv2.imdecode(np.frombuffer(p.read_bytes(), np.uint8), cv2.IMREAD_COLOR).shape[:2] == (W, H)


@pytest.mark.parametrize("byte_order", ["II", "MM"])
def test_size_and_decode_agree_on_an_orientation_6_jpeg(tmp_path: Path, byte_order: str) -> None:
    _, jpg = _photo()
    p = tmp_path / "portrait.jpg"
    tagged = with_exif_orientation(jpg, 6, byte_order=byte_order)
    p.write_bytes(tagged)
    plain = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert image_size(p) == (W, H)
    for img in (imread(p, cv2.IMREAD_COLOR), imdecode(tagged, cv2.IMREAD_COLOR), read_bgr(p)):
        assert img is not None and img.shape == (H, W, 3)
        assert np.array_equal(img, plain)  # the stored pixels, unrotated
    grey = imread(p, cv2.IMREAD_GRAYSCALE)
    assert grey is not None and grey.shape == (H, W)
    small = imdecode(np.frombuffer(tagged, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
    assert small is not None and small.shape == (H // 8, W // 8)


def test_a_shoot_of_portrait_tagged_frames_matches_its_calibration(tmp_path: Path) -> None:
    """A non-square camera: the shoot validates against a W x H calibration and every decoded view is H x W."""
    serials = ["SNP00001", "SNP00002"]
    w = ShootWriter(tmp_path / "s", shoot_id="p1", rig_id="rig-portrait", calibration_ref="calib-p",
                    trigger_time="2026-12-13T10:00:00+00:00")
    names = []
    for pos, serial in enumerate(serials, start=1):
        _, jpg = _photo(pos)
        w.add_image(position=pos, serial=serial, data=with_exif_orientation(jpg, 6), timestamp="2026-12-13T10:00:00+00:00")
        names.append(image_name(pos, serial))
    cams = {i: Camera(i, "PINHOLE", W, H, [50.0, 50.0, W / 2, H / 2]) for i in (1, 2)}
    ims = {i: Image(i, [1, 0, 0, 0], [0, 0, 1000.0 + i], i, n) for i, n in enumerate(names, start=1)}
    w.write_calibration(ColmapModel(cams, ims))
    w.finish()
    shoot = load_shoot(tmp_path / "s")
    for cam in shoot.cameras:
        calib = shoot.calibration.cameras[shoot.colmap_image(cam).camera_id]
        assert image_size(shoot.image_path(cam)) == (calib.width, calib.height) == (W, H)
        assert shoot.read_image(cam).shape == (calib.height, calib.width, 3)


def test_png_and_tiff_sizes_come_from_their_headers(tmp_path: Path) -> None:
    img = np.zeros((37, 53, 3), np.uint8)
    for ext in (".png", ".tif"):
        p = tmp_path / f"f{ext}"
        assert cv2.imwrite(str(p), img)
        assert image_size(p) == (53, 37)


def test_a_whole_multiple_is_read_downscaled_and_anything_else_is_one_line(tmp_path: Path) -> None:
    from recon.imagefile import WorkingSizeError, working_scale

    y, x = np.mgrid[0:40, 0:60]
    small = np.stack([x * 4, y * 6, np.full_like(x, 128)], axis=-1).astype(np.uint8)
    big = np.repeat(np.repeat(small, 3, axis=0), 3, axis=1)  # each working pixel a 3x3 block
    p = tmp_path / "big.png"
    cv2.imwrite(str(p), big)
    assert working_scale((180, 120), (60, 40)) == 3
    got = imread(p, cv2.IMREAD_COLOR, size=(60, 40))
    assert got is not None and np.array_equal(got, small)  # area downscaling of whole blocks is exact
    for have in ((181, 120), (120, 120), (30, 20)):
        with pytest.raises(WorkingSizeError) as err:
            working_scale(have, (60, 40), what="image x.jpg")
        assert str(err.value) == (f"image x.jpg is {have[0]}x{have[1]} px: neither the calibration's 60x40 nor a whole "
                                  "multiple of it")


def test_libraw_develops_a_dng_written_by_the_replay_bodies() -> None:
    """The RAW fixture is real: LibRaw (rawpy) reads our uncompressed Bayer DNG as it reads a camera's."""
    import rawpy

    from hwmocks.devices.frames import dng_from_bgr
    from recon.imagefile import develop_raw, image_kind

    y, x = np.mgrid[0:64, 0:96].astype(np.float32)
    bgr = np.stack([30 + 2 * x, 200 - 2 * y, np.full_like(x, 90)], axis=-1).astype(np.uint8)
    dng = dng_from_bgr(bgr)
    assert image_kind(dng) == "tiff"  # a DNG is a TIFF: RAW-ness is the file name's (capture.jpeg.is_raw_name)
    import io

    with rawpy.imread(io.BytesIO(dng)) as raw:
        assert raw.raw_image.shape == (64, 96) and raw.raw_pattern.tolist() == [[0, 1], [3, 2]]
    out = develop_raw(dng)
    assert out.shape == bgr.shape
    assert np.abs(out.astype(np.int16) - bgr.astype(np.int16))[2:-2, 2:-2].mean() < 1.0
    with pytest.raises(ValueError, match="does not develop"):
        develop_raw(b"II*\x00" + b"\x00" * 64)
