"""COLMAP model I/O and projection (text round trip, binary reader, conventions)."""

from __future__ import annotations

import numpy as np
import pytest

from recon.colmap_model import (
    Camera,
    ColmapModel,
    Image,
    Point3D,
    pixel_to_array_index,
    qvec_to_rotmat,
    read_model,
    rotmat_to_qvec,
    write_model,
)
from recon.errors import ColmapModelError, ReconError


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.fixture
def model(rng: np.random.Generator) -> ColmapModel:
    cams = {
        1: Camera(1, "PINHOLE", 864, 1296, [1739.6, 1743.5, 432.0, 648.0]),
        2: Camera(2, "SIMPLE_PINHOLE", 640, 480, [500.0, 320.0, 240.0]),
        3: Camera(3, "OPENCV", 800, 600, [610.0, 612.0, 401.0, 299.0, -0.12, 0.03, 0.001, -0.0005]),
        4: Camera(4, "SIMPLE_RADIAL", 800, 600, [600.0, 400.0, 300.0, -0.05]),
    }
    images = {}
    for i, cid in enumerate([1, 2, 3, 4, 1], start=1):
        r = random_rotation(rng)
        xys = rng.uniform(0, 500, (3, 2))
        images[i] = Image(i, rotmat_to_qvec(r), rng.normal(0, 100, 3), cid, f"pos{i:02d}_SN00000{i}.jpg", xys, [-1, 7, 8])
    points = {7: Point3D(7, [1.0, 2.0, 3.0], [10, 20, 30], 0.5, [1, 2], [1, 0]), 8: Point3D(8, [-4, 5, -6], [255, 0, 1], 0.25)}
    return ColmapModel(cams, images, points)


def assert_same(a: ColmapModel, b: ColmapModel) -> None:
    assert a.cameras.keys() == b.cameras.keys() and a.images.keys() == b.images.keys() and a.points3D.keys() == b.points3D.keys()
    for k, c in a.cameras.items():
        d = b.cameras[k]
        assert (c.model, c.width, c.height) == (d.model, d.width, d.height)
        np.testing.assert_array_equal(c.params, d.params)
    for k, im in a.images.items():
        jm = b.images[k]
        assert (im.name, im.camera_id) == (jm.name, jm.camera_id)
        np.testing.assert_array_equal(im.qvec, jm.qvec)
        np.testing.assert_array_equal(im.tvec, jm.tvec)
        np.testing.assert_array_equal(im.xys, jm.xys)
        np.testing.assert_array_equal(im.point3D_ids, jm.point3D_ids)
    for k, p in a.points3D.items():
        q = b.points3D[k]
        np.testing.assert_array_equal(p.xyz, q.xyz)
        np.testing.assert_array_equal(p.rgb, q.rgb)
        np.testing.assert_array_equal(p.image_ids, q.image_ids)
        np.testing.assert_array_equal(p.point2D_idxs, q.point2D_idxs)
        assert p.error == q.error


@pytest.mark.parametrize("ext", [".txt", ".bin"])
def test_round_trip_is_exact(tmp_path, model, ext):
    write_model(tmp_path, model, ext=ext)
    assert_same(model, read_model(tmp_path))
    assert model.check() == []


def test_reads_colmap_text_with_empty_keypoint_lines(tmp_path):
    (tmp_path / "cameras.txt").write_text("# comment\n1 SIMPLE_RADIAL 100 80 90.5 50 40 0.01\n")
    (tmp_path / "images.txt").write_text(
        "# Image list\n1 1 0 0 0 0 0 5 1 a.jpg\n\n"
        "2 0.7071067811865476 0 0.7071067811865476 0 1 2 3 1 b.jpg\n10.5 20.5 -1 3 4 12\n"
    )
    m = read_model(tmp_path)  # no points3D.txt: empty point set
    assert m.images[1].xys.shape == (0, 2)
    assert m.images[2].point3D_ids.tolist() == [-1, 12]
    assert m.points3D == {}
    assert m.cameras[1].focal == (90.5, 90.5)


def test_malformed_files_raise_with_file_and_line(tmp_path):
    (tmp_path / "cameras.txt").write_text("1 PINHOLE 100 80 90 90 50\n")  # one parameter short
    (tmp_path / "images.txt").write_text("")
    with pytest.raises(ColmapModelError, match=r"cameras.txt:1: .*PINHOLE needs 4"):
        read_model(tmp_path)
    assert issubclass(ColmapModelError, ReconError) and issubclass(ColmapModelError, ValueError)
    with pytest.raises(FileNotFoundError):
        read_model(tmp_path / "nowhere")


def test_quaternion_conversions(rng):
    for _ in range(20):
        r = random_rotation(rng)
        q = rotmat_to_qvec(r)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(qvec_to_rotmat(q), r, atol=1e-12)
    # 90 degrees about +y: x -> -z
    q = np.array([np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])
    np.testing.assert_allclose(qvec_to_rotmat(q) @ [1, 0, 0], [0, 0, -1], atol=1e-12)


def test_pinhole_projection_conventions():
    """Identity pose, PINHOLE: the principal point is where the optical axis lands; x right, y down."""
    cam = Camera(1, "PINHOLE", 864, 1296, [1700.0, 1750.0, 432.0, 648.0])
    im = Image(1, [1, 0, 0, 0], [0, 0, 0], 1, "a.jpg")
    pix, depth = im.project(cam, [[0, 0, 1000], [100, 0, 1000], [0, 100, 1000], [0, 0, -5]])
    np.testing.assert_allclose(pix[0], [432, 648])
    np.testing.assert_allclose(pix[1], [432 + 170, 648])  # +x camera -> right
    np.testing.assert_allclose(pix[2], [432, 648 + 175])  # +y camera -> down
    np.testing.assert_allclose(depth, [1000, 1000, 1000, -5])
    assert np.isnan(pix[3]).all()  # behind the camera
    # COLMAP's pixel convention: the image centre (W/2, H/2) is the corner shared by the 4 central pixels,
    # and the centre of array element [r, c] is (c + 0.5, r + 0.5)
    np.testing.assert_allclose(pixel_to_array_index(np.array([[0.5, 0.5], [432.0, 648.0]])), [[0, 0], [647.5, 431.5]])


def test_world_to_camera_pose_and_centre(rng):
    r = random_rotation(rng)
    centre = np.array([100.0, -50.0, 1200.0])
    im = Image(1, rotmat_to_qvec(r), -r @ centre, 1, "a.jpg")
    np.testing.assert_allclose(im.centre, centre, atol=1e-9)
    np.testing.assert_allclose(im.to_camera(centre[None])[0], 0, atol=1e-9)
    np.testing.assert_allclose(im.world_to_camera[:3, :3], r, atol=1e-12)


def test_distortion_models_match_opencv(rng):
    import cv2

    cam = Camera(1, "OPENCV", 800, 600, [610.0, 612.0, 401.0, 299.0, -0.12, 0.03, 0.001, -0.0005])
    r = random_rotation(rng)
    t = np.array([5.0, -3.0, 900.0])
    im = Image(1, rotmat_to_qvec(r), t, 1, "a.jpg")
    pts = rng.uniform(-200, 200, (50, 3))
    pix, _ = im.project(cam, pts)
    k = cam.K.copy()
    ocv, _ = cv2.projectPoints(pts, cv2.Rodrigues(r)[0], t, k, cam.params[4:8])
    # OpenCV uses the same formula; COLMAP's principal point is in its (0.5-shifted) pixel frame, and so is ours
    np.testing.assert_allclose(pix, ocv.reshape(-1, 2), atol=1e-6)
    sr = Camera(2, "SIMPLE_RADIAL", 800, 600, [600.0, 400.0, 300.0, -0.05])
    xy = np.array([[0.1, -0.2]])
    r2 = 0.05
    np.testing.assert_allclose(
        sr.image_from_normalized(xy), [[600 * 0.1 * (1 - 0.05 * r2) + 400, 600 * -0.2 * (1 - 0.05 * r2) + 300]]
    )


def test_unsupported_projection_and_bad_records():
    fish = Camera(1, "OPENCV_FISHEYE", 10, 10, np.ones(8))
    with pytest.raises(ColmapModelError, match="not supported"):
        fish.distort(np.zeros((1, 2)))
    with pytest.raises(ColmapModelError, match="unknown camera model"):
        Camera(1, "NOPE", 10, 10, [1.0])
    with pytest.raises(ColmapModelError, match="white space"):
        Image(1, [1, 0, 0, 0], [0, 0, 0], 1, "a b.jpg")
    m = ColmapModel({}, {1: Image(1, [1, 0, 0, 0], [0, 0, 0], 9, "a.jpg"), 2: Image(2, [1, 0, 0, 0], [0, 0, 0], 9, "a.jpg")})
    problems = m.check()
    assert any("missing camera 9" in p for p in problems) and any("used by images 1 and 2" in p for p in problems)
