"""Cameras mounted on their side: frames tagged EXIF Orientation=6 are verified and stored in the sensor frame."""

from __future__ import annotations

import pytest

from capture.calibration import load_calibration
from capture.jpeg import jpeg_problem
from capture.state import ShotState
from recon.imagefile import image_size
from recon.shoot import load_shoot
from tests.capture import fakes
from tests.exif import with_exif_orientation


@pytest.fixture
def portrait_cameras(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every fake camera writes its (landscape, W x H) frames with Orientation=6, as a portrait-mounted DSLR does."""
    plain = fakes.tiny_jpeg
    monkeypatch.setattr(fakes, "tiny_jpeg", lambda seed, w=fakes.W, h=fakes.H: with_exif_orientation(plain(seed, w, h), 6))


def test_an_orientation_tagged_jpeg_is_a_whole_jpeg() -> None:
    assert jpeg_problem(with_exif_orientation(fakes.tiny_jpeg(3), 6)) is None
    assert jpeg_problem(with_exif_orientation(fakes.tiny_jpeg(3), 6)[:-40]) == "truncated JPEG (no EOI marker)"


def test_portrait_tagged_frames_are_stored_and_decode_at_the_calibrated_size(make_daemon, portrait_cameras) -> None:
    assert fakes.W != fakes.H  # a square frame could not show a swapped width and height
    d, _ = make_daemon(3)
    r = d.shoot_and_wait(20)
    assert r.state is ShotState.STORED and r.missing == {}
    calib = load_calibration(d.config.calibration_dir)
    shoot = load_shoot(r.shoot_dir)
    for cam in shoot.cameras:
        path = shoot.image_path(cam)
        assert path.read_bytes()[2:4] == b"\xff\xe1"  # the tag was stored with the frame
        assert image_size(path) == calib.size(path.name) == (fakes.W, fakes.H)
        assert shoot.read_image(cam).shape == (fakes.H, fakes.W, 3)
