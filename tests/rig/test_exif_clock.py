"""EXIF exposure times (reader against hand-built segments and the simulators' writer) and camera clock read-backs."""

from __future__ import annotations

import datetime as dt

import cv2
import numpy as np
import pytest

from hwmocks.devices.exif import stamp_exif
from rig.cameras.base import clock_reading
from rig.cameras.exif import exif_time, wall_to_epoch
from tests.capture.fakes import tiny_jpeg
from tests.exif import exif_datetime_segment, with_exif_orientation


def _with(segment: bytes, jpeg: bytes) -> bytes:
    return jpeg[:2] + segment + jpeg[2:]


@pytest.mark.parametrize("order", ["II", "MM"])
def test_reads_a_camera_stamp_built_by_hand(order: str) -> None:
    data = _with(exif_datetime_segment("2026:12:18 13:53:10", "25", byte_order=order), tiny_jpeg(1))
    t = exif_time(data)
    assert t is not None and t.wall == dt.datetime(2026, 12, 18, 13, 53, 10) and t.subsec == "25"
    assert t.resolution_s == pytest.approx(0.01)
    assert t.epoch == pytest.approx(wall_to_epoch(dt.datetime(2026, 12, 18, 13, 53, 10)) + 0.25)
    whole = exif_time(_with(exif_datetime_segment("2026:12:18 13:53:10", None, byte_order=order), tiny_jpeg(1)))
    assert whole is not None and whole.subsec == "" and whole.resolution_s == 1.0


@pytest.mark.parametrize("data", [
    b"", b"not a jpeg", tiny_jpeg(2),  # no EXIF at all
    with_exif_orientation(tiny_jpeg(3), 6),  # EXIF without an Exif IFD
    _with(exif_datetime_segment("2026:13:45 99:00:00", "25"), tiny_jpeg(4)),  # not a date
    _with(exif_datetime_segment("    :  :     :  :  ", None), tiny_jpeg(4)),  # a body whose clock was never set
    _with(exif_datetime_segment("2026:12:18 13:53:10", "25"), tiny_jpeg(5))[:40],  # cut inside the segment
])
def test_anything_else_reads_as_no_exposure_time(data: bytes) -> None:
    assert exif_time(data) is None


def test_the_simulators_stamp_reads_back_keeps_orientation_and_decodes() -> None:
    original = with_exif_orientation(tiny_jpeg(6), 6, byte_order="MM")
    wall = dt.datetime(2026, 12, 18, 13, 53, 10)
    stamped = stamp_exif(original, wall, "07")
    t = exif_time(stamped)
    assert t is not None and (t.wall, t.subsec) == (wall, "07")
    assert stamp_exif(stamped, wall, "07") == stamped  # restamping replaces the segment, never adds one
    assert stamped.count(b"Exif\x00\x00") == 1
    # the orientation tag survives (read with an independent decoder: OpenCV applies it when asked to)
    a = cv2.imdecode(np.frombuffer(original, np.uint8), cv2.IMREAD_COLOR)
    b = cv2.imdecode(np.frombuffer(stamped, np.uint8), cv2.IMREAD_COLOR)
    assert a is not None and b is not None and a.shape == b.shape  # rotated the same way
    raw = cv2.imdecode(np.frombuffer(stamped, np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    assert raw.shape[:2] == b.shape[1::-1]  # orientation 6: displayed rotated by 90 degrees
    with pytest.raises(ValueError, match="not a JPEG"):
        stamp_exif(b"GIF89a", wall, "00")


# ---------------------------------------------------------------------------------------------- clock read-backs
def test_a_clock_that_took_the_write_has_the_writes_offset() -> None:
    # host 1000.7: we write 1000; the body counts from 1000 then, so at host 1001.1 it reads 1000 (its 1000.4)
    r = clock_reading(1000, 1001.1, 1001.12, widget="datetime", sent=1000, set_start=1000.7, set_end=1000.74)
    assert r.was_set and r.offset_s == pytest.approx(-0.72) and r.uncertainty_s == pytest.approx(0.03)
    assert r.to_json() == {"offset_s": -0.72, "uncertainty_s": 0.03, "was_set": True, "widget": "datetime"}


def test_a_clock_that_ignored_the_write_is_read_back_to_half_a_second() -> None:
    # the body keeps its own time, 40.3 s behind: at host 1001.1 it reads floor(960.8) = 960
    r = clock_reading(960, 1001.1, 1001.1, sent=1000, set_start=1000.7, set_end=1000.7)
    assert not r.was_set and r.offset_s == pytest.approx(-40.6) and r.uncertainty_s == pytest.approx(0.5)
    assert abs(r.offset_s - (-40.3)) <= r.uncertainty_s
    # no write at all (read-only widget): the same read-back
    assert clock_reading(960, 1001.1, 1001.1) == r
