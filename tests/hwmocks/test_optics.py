"""Image faults of the replay bodies: a bumped camera's frame is exactly the frame of the rotated pose (checked
against projecting points from that pose), a defocused one keeps its grain, an overexposed one clips."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hwmocks.devices.optics import bump_rotation, defocus_jpeg, overexpose_jpeg, rotate_view_jpeg
from hwmocks.errors import MockError

K = np.array([[900.0, 0.0, 320.0], [0.0, 905.0, 240.0], [0.0, 0.0, 1.0]])


def _dots(points_cam: np.ndarray) -> tuple[bytes, np.ndarray]:
    """A 640x480 JPEG with a bright dot at each projected camera-frame point; their pixel positions."""
    uv = (K @ points_cam.T).T
    uv = uv[:, :2] / uv[:, 2:]
    img = np.zeros((480, 640, 3), np.uint8)
    for u, v in uv:
        cv2.circle(img, (round(u * 16), round(v * 16)), 4 * 16, (255, 255, 255), -1, cv2.LINE_AA, shift=4)
    ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 98])
    assert ok
    return enc.tobytes(), uv


def _centroids(jpeg: bytes) -> np.ndarray:
    g = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
    _n, _, stats, cent = cv2.connectedComponentsWithStats((g > 100).astype(np.uint8))
    return cent[1:][stats[1:, cv2.CC_STAT_AREA] > 10]


def test_bumped_frame_is_the_rotated_pose_at_any_depth() -> None:
    rng = np.random.default_rng(3)
    # points near and far (300 mm to 5 m): a rotation about the centre moves all of them by one homography
    pts = np.stack([rng.uniform(-0.25, 0.25, 12), rng.uniform(-0.2, 0.2, 12), np.ones(12)], axis=1)
    pts *= rng.uniform(300.0, 5000.0, (12, 1))
    before, _ = _dots(pts)
    R = bump_rotation(2.0)
    assert np.isclose(np.degrees(np.arccos((np.trace(R) - 1) / 2)), 2.0)
    _, want = _dots((R @ pts.T).T)
    got = _centroids(rotate_view_jpeg(before, K=K, R=R))
    d = np.linalg.norm(got[:, None, :] - want[None, :, :], axis=2)
    assert len(got) == len(want) and np.all(d.min(axis=1) < 0.3), d.min(axis=1)
    assert np.all(np.linalg.norm(want - _dots(pts)[1], axis=1) > 20)  # and the dots did move (2° ≈ 31 px here)


def test_defocus_blurs_the_picture_not_the_grain() -> None:
    rng = np.random.default_rng(0)
    img = np.full((240, 320, 3), 128, np.uint8)
    img[:, 160:] = 40
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    _ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 98])
    out = cv2.imdecode(np.frombuffer(defocus_jpeg(enc.tobytes(), blur_px=10), np.uint8), cv2.IMREAD_GRAYSCALE)
    row = out[120].astype(float)
    assert 50 < row[160] < 120  # the step is now a ramp ...
    grain = lambda a: float((a - cv2.GaussianBlur(a, (0, 0), 2.0)).std())  # noqa: E731
    before = grain(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)[:, 20:120].astype(float))
    assert 0.6 * before < grain(out[:, 20:120].astype(float)) < 1.6 * before  # ... its flat part as grainy as before
    with pytest.raises(MockError, match="blur"):
        defocus_jpeg(enc.tobytes(), blur_px=0)


def test_overexposure_clips_at_white() -> None:
    img = np.full((32, 32, 3), 200, np.uint8)
    _ok, enc = cv2.imencode(".png", img)
    out = cv2.imdecode(np.frombuffer(overexpose_jpeg(enc.tobytes(), stops=2), np.uint8), cv2.IMREAD_COLOR)
    assert out.min() >= 250
