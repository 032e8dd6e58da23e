"""COLMAP model I/O through pycolmap (round trips, models our former writer left on disk, errors) and projection."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pycolmap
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

#: a model written by hairbooth's own text and binary writers before pycolmap wrote them (see :func:`golden`)
OLD_WRITER = Path(__file__).parent / "data" / "colmap_old_writer"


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
        ids = [-1, 7 if i <= 2 else -1, 8]
        images[i] = Image(i, rotmat_to_qvec(r), rng.normal(0, 100, 3), cid, f"pos{i:02d}_SN00000{i}.jpg", xys, ids)
    points = {7: Point3D(7, [1.0, 2.0, 3.0], [10, 20, 30], 0.5, [1, 2], [1, 1]),
              8: Point3D(8, [-4, 5, -6], [255, 0, 1], 0.25, [1, 2, 3, 4, 5], [2, 2, 2, 2, 2])}
    return ColmapModel(cams, images, points)


def golden() -> ColmapModel:
    """The model in :data:`OLD_WRITER` (both formats)."""
    cams = {1: Camera(1, "PINHOLE", 864, 1296, [1739.6, 1743.5, 432.0, 648.0]),
            3: Camera(3, "OPENCV", 800, 600, [610.0, 612.0, 401.0, 299.0, -0.12, 0.03, 0.001, -0.0005])}
    th = np.radians(30.0)
    q = np.array([np.cos(th / 2), 0.0, np.sin(th / 2), 0.0])
    images = {1: Image(1, [1, 0, 0, 0], [0.0, 0.0, 1000.0], 1, "pos01_SN0001.jpg", [[10.5, 20.25], [300.0, 400.125]], [7, -1]),
              2: Image(2, q, [-12.5, 3.0, 950.0], 3, "pos02_SN0002.jpg", [[1.0 / 3.0, 2.0]], [7]),
              5: Image(5, rotmat_to_qvec(qvec_to_rotmat([0.9, 0.1, -0.3, 0.2])), [1e-3, -250.0, 1200.0], 1, "pos05_SN0005.jpg")}
    points = {7: Point3D(7, [1.5, -2.0, 3.25], [10, 20, 30], 0.5, [1, 2], [0, 0])}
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
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"cameras{ext}", f"images{ext}", f"points3D{ext}"]
    assert_same(model, read_model(tmp_path))
    assert model.check() == []


@pytest.mark.parametrize("ext", [".txt", ".bin"])
def test_written_model_is_what_pycolmap_reads(tmp_path, model, ext):
    """pycolmap (COLMAP 4) reads the three files as one trivial rig per camera and one frame per image."""
    write_model(tmp_path, model, ext=ext)
    rec = pycolmap.Reconstruction(tmp_path)
    assert (rec.num_rigs(), rec.num_frames(), rec.num_reg_images()) == (4, 5, 5)
    for iid, im in model.images.items():
        pose = rec.images[iid].cam_from_world()
        np.testing.assert_array_equal(pose.rotation.quat, im.qvec[[1, 2, 3, 0]])  # pycolmap: (x, y, z, w)
        np.testing.assert_array_equal(pose.translation, im.tvec)
        assert rec.images[iid].camera_id == im.camera_id and rec.images[iid].name == im.name
    assert {pid: p.track.length() for pid, p in rec.points3D.items()} == {7: 2, 8: 5}


@pytest.mark.parametrize("sub", ["text", "bin"])
def test_reads_models_of_the_former_writer(tmp_path, sub):
    """A calibration written before pycolmap wrote models reads back exactly, and is rewritten exactly."""
    assert_same(golden(), read_model(OLD_WRITER / sub))
    write_model(tmp_path, read_model(OLD_WRITER / sub), ext=".txt" if sub == "text" else ".bin")
    assert_same(golden(), read_model(tmp_path))


def test_write_drops_stale_rig_and_frame_files(tmp_path, model):
    pycolmap.Reconstruction(OLD_WRITER / "text").write_text(tmp_path)  # COLMAP 4's five files, other poses
    assert (tmp_path / "frames.txt").is_file()
    write_model(tmp_path, model)
    assert not (tmp_path / "frames.txt").exists() and not (tmp_path / "rigs.txt").exists()
    assert_same(model, read_model(tmp_path))
    rec = pycolmap.Reconstruction(tmp_path)
    np.testing.assert_array_equal(rec.images[1].cam_from_world().translation, model.images[1].tvec)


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


CAM = "1 PINHOLE 100 80 90 90 50 40\n"


def test_tracks_come_from_the_points_file(tmp_path):
    """An observation the points file does not list stays on the image but is no part of the track."""
    (tmp_path / "cameras.txt").write_text(CAM)
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 5 1 a.jpg\n1 1 5 2 2 5 3 3 -1\n2 1 0 0 0 0 0 6 1 b.jpg\n4 4 5\n")
    (tmp_path / "points3D.txt").write_text("5 0 0 1 9 9 9 0.1 2 0 1 0\n")  # point 5: (image 2, kp 0), (image 1, kp 0)
    m = read_model(tmp_path)
    assert m.images[1].point3D_ids.tolist() == [5, 5, -1] and m.images[2].point3D_ids.tolist() == [5]
    assert m.points3D[5].image_ids.tolist() == [2, 1] and m.points3D[5].point2D_idxs.tolist() == [0, 0]
    write_model(tmp_path / "out", read_model(OLD_WRITER / "text"))
    p = read_model(tmp_path / "out").points3D[7]  # consistent: gathered from the images, in image order
    assert p.image_ids.tolist() == [1, 2] and p.point2D_idxs.tolist() == [0, 0]


def test_writing_inconsistent_tracks_is_refused(tmp_path, model):
    model.images[3].point3D_ids[0] = 7  # point 7's track does not list it
    with pytest.raises(ColmapModelError, match=r"image 3 .* keypoint 0 observes point 7, but the tracks say -1"):
        write_model(tmp_path, model)
    model.images[3].point3D_ids[0] = -1
    model.points3D[7] = Point3D(7, [1.0, 2.0, 3.0], [10, 20, 30], 0.5, [1, 9], [1, 0])
    with pytest.raises(ColmapModelError, match="point 7 track refers to missing image 9"):
        write_model(tmp_path, model)
    model.points3D[7] = Point3D(7, [1.0, 2.0, 3.0], [10, 20, 30], 0.5, [1, 2], [1, 3])
    with pytest.raises(ColmapModelError, match=r"point 7 track refers to keypoint 3 of image 2 .*which has 3"):
        write_model(tmp_path, model)


@pytest.mark.parametrize(("cameras", "images", "points", "bad", "problem"), [
    ("1 PINHOLE 100 80 90 90 50\n", "", "", "cameras.txt", "parameters do not fit its model"),
    ("1 NOPE 100 80 90 90 50 40\n", "", "", "cameras.txt", "Camera model does not exist"),
    ("1 PINHOLE 100 x 90 90 50 40\n", "", "", "cameras.txt", "a camera line is not CAMERA_ID MODEL"),
    ("1 PINHOLE 0 80 90 90 50 40\n", "", "", "cameras.txt", "image size must be positive"),
    (CAM, "1 1 0 0 0 0 0 x 1 a.jpg\n\n", "", "images.txt", "an image line is not IMAGE_ID QW"),
    (CAM, "1 1 0 0 0 0 0 5 1\n\n", "", "images.txt", "an image line is not IMAGE_ID QW"),
    (CAM, "1 1 0 0 0 0 0 5 1 a.jpg\n1 2\n", "", "images.txt", "POINTS2D line is not triples"),
    (CAM, "1 1 0 0 0 0 0 5 2 a.jpg\n\n", "", "images.txt", "refers to camera 2, which the cameras file does not define"),
    (CAM, "1 1 0 0 0 0 0 5 1 a.jpg\n\n", "7 1 2 3 4 5\n", "points3D.txt", "a point line is not POINT3D_ID"),
    (CAM, "1 1 0 0 0 0 0 5 1 a.jpg\n\n", "7 1 2 3 4 5 6 0.5 9 0\n", "points3D.txt", "Image with ID 9 does not exist"),
])
def test_malformed_text_names_the_file_and_the_problem(tmp_path, cameras, images, points, bad, problem):
    for name, text in (("cameras.txt", cameras), ("images.txt", images), ("points3D.txt", points)):
        (tmp_path / name).write_text(text)
    with pytest.raises(ColmapModelError) as err:
        read_model(tmp_path)
    msg = str(err.value)
    assert msg.startswith(f"{tmp_path / bad}: ") and problem in msg and "\n" not in msg and ".cc:" not in msg


@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin"])
def test_truncated_binary_names_the_file(tmp_path, name):
    shutil.copytree(OLD_WRITER / "bin", tmp_path, dirs_exist_ok=True)
    data = (tmp_path / name).read_bytes()
    (tmp_path / name).write_bytes(data[:-7])
    with pytest.raises(ColmapModelError, match=rf"^{tmp_path / name}: .*(truncated|not a valid COLMAP binary file)"):
        read_model(tmp_path)


def test_missing_files_and_bad_extension(tmp_path):
    assert issubclass(ColmapModelError, ReconError) and issubclass(ColmapModelError, ValueError)
    with pytest.raises(FileNotFoundError):
        read_model(tmp_path / "nowhere")
    shutil.copy(OLD_WRITER / "text" / "cameras.txt", tmp_path)
    with pytest.raises(FileNotFoundError, match=r"images\.txt"):
        read_model(tmp_path, ext=".txt")
    with pytest.raises(ColmapModelError, match=r"must be \.txt or \.bin"):
        read_model(tmp_path, ext=".json")
    with pytest.raises(ColmapModelError, match=r"must be \.txt or \.bin"):
        write_model(tmp_path, golden(), ext=".json")


def test_non_utf8_image_name_is_a_model_error(tmp_path):
    (tmp_path / "cameras.txt").write_text(CAM)
    (tmp_path / "images.txt").write_bytes(b"1 1 0 0 0 0 0 5 1 \xe9.jpg\n\n")
    with pytest.raises(ColmapModelError, match=r"images.txt: an image name is not UTF-8"):
        read_model(tmp_path)


def test_writing_an_image_on_a_missing_camera_is_refused(tmp_path):
    m = ColmapModel({}, {1: Image(1, [1, 0, 0, 0], [0, 0, 0], 9, "a.jpg")})
    with pytest.raises(ColmapModelError, match=r"image 1 \(a.jpg\) refers to missing camera 9"):
        write_model(tmp_path, m)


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


@pytest.mark.parametrize(("name", "params"), [
    ("SIMPLE_PINHOLE", [600.0, 400.0, 300.0]),
    ("PINHOLE", [610.0, 612.0, 401.0, 299.0]),
    ("SIMPLE_RADIAL", [600.0, 400.0, 300.0, -0.05]),
    ("RADIAL", [600.0, 400.0, 300.0, -0.05, 0.01]),
    ("OPENCV", [610.0, 612.0, 401.0, 299.0, -0.12, 0.03, 0.001, -0.0005]),
    ("FULL_OPENCV", [610.0, 612.0, 401.0, 299.0, -0.12, 0.03, 0.001, -0.0005, 0.002, 0.01, -0.003, 0.0004]),
])
def test_projection_matches_pycolmap(rng, name, params):
    """Our numpy projection is COLMAP's: pycolmap's ``img_from_cam`` for every model recon projects through."""
    cam = Camera(1, name, 800, 600, params)
    ref = pycolmap.Camera(camera_id=1, model=name, width=800, height=600, params=params)
    xy = rng.uniform(-0.4, 0.4, (40, 2))
    np.testing.assert_allclose(cam.image_from_normalized(xy), ref.img_from_cam(np.c_[xy, np.ones(len(xy))]), rtol=0, atol=1e-9)
    assert cam.focal == (ref.focal_length_x, ref.focal_length_y)
    assert cam.principal_point == (ref.principal_point_x, ref.principal_point_y)


def test_focal_and_principal_point_follow_the_model_layout():
    fov = Camera(1, "FOV", 10, 10, [100.0, 110.0, 5.0, 6.0, 0.3])  # fx, fy, cx, cy, omega
    assert fov.focal == (100.0, 110.0) and fov.principal_point == (5.0, 6.0)
    rad = Camera(2, "RADIAL_FISHEYE", 10, 10, [100.0, 5.0, 6.0, 0.1, 0.2])  # f, cx, cy, k1, k2
    assert rad.focal == (100.0, 100.0) and rad.principal_point == (5.0, 6.0)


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


def test_calibration_ids_do_not_depend_on_the_writer():
    """The id digests a fixed text form: the golden model keeps the id the former writer's files gave it."""
    from recon.calibrate import calibration_id

    assert calibration_id(golden(), "golden") == "golden@6d76b1342b83"
    assert calibration_id(read_model(OLD_WRITER / "bin"), "golden") == "golden@6d76b1342b83"
