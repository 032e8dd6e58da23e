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
