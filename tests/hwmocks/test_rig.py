"""The virtual 66-camera rig: optics of capture set A, layout, determinism, COLMAP and TOML export."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from hwmocks.errors import StudioError
from hwmocks.studio.rig import IMAGE_HEIGHT, IMAGE_WIDTH, make_rig, nominal_focal_px
from recon.colmap_model import read_model, write_model
from recon.shoot import image_name


@pytest.fixture(scope="module")
def rig():
    return make_rig(seed=5)


def test_optics_of_capture_set_a(rig):
    fx, fy = nominal_focal_px()
    assert fx == pytest.approx(30 * 864 / 14.9) and fy == pytest.approx(30 * 1296 / 22.3)
    assert 1735 < fx < 1745 and 1735 < fy < 1750
    for c in rig.cameras:
        assert (c.camera.width, c.camera.height) == (IMAGE_WIDTH, IMAGE_HEIGHT) == (864, 1296)  # portrait
        assert c.camera.model == "PINHOLE" and not c.camera.has_distortion
        assert c.camera.focal[0] == pytest.approx(fx, rel=0.006) and c.camera.focal[1] == pytest.approx(fy, rel=0.006)
        cx, cy = c.camera.principal_point
        assert abs(cx - 432) <= 4 and abs(cy - 648) <= 4


def test_layout_every_camera_sees_the_head(rig, rng):
    assert len(rig) == 66
    model = rig.colmap_model()
    d = rng.normal(size=(4000, 3))
    head = d / np.linalg.norm(d, axis=1, keepdims=True) * np.array([110.0, 130.0, 120.0])  # head + some hair
    centres = np.array([c.centre for c in rig.cameras])
    dist = np.linalg.norm(centres, axis=1)
    assert dist.min() > 950 and dist.max() < 1500
    assert (centres[:, 2] > 0).sum() > 20 and (centres[:, 2] < 0).sum() > 20 and centres[:, 1].max() > 800  # all around, overhead
    for c in rig.cameras:
        pix, depth = model.project(c.image, head)
        assert (depth > 0).all()
        assert (
            (pix[:, 0] > 0).all()
            and (pix[:, 0] < IMAGE_WIDTH).all()
            and (pix[:, 1] > 0).all()
            and (pix[:, 1] < IMAGE_HEIGHT).all()
        )
        # upright: world up goes up in the image (v decreases), apart from the overhead cameras
        up, _ = model.project(c.image, np.array([[0, 0, 0], [0, 50.0, 0]]))
        if c.centre[1] < 700:
            assert up[1, 1] < up[0, 1]


def test_deterministic_serials_and_poses():
    a, b, c = make_rig(seed=1), make_rig(seed=1), make_rig(seed=2)
    assert [x.serial for x in a.cameras] == [x.serial for x in b.cameras]
    assert len({x.serial for x in a.cameras}) == 66
    assert all(x.serial.startswith("SN") and len(x.serial) == 8 for x in a.cameras)
    assert [x.serial for x in a.cameras] != [x.serial for x in c.cameras]
    np.testing.assert_array_equal(a.cameras[10].image.qvec, b.cameras[10].image.qvec)
    assert not np.array_equal(a.cameras[10].image.tvec, c.cameras[10].image.tvec)
    nominal = make_rig(seed=1, jitter=False)
    assert nominal.cameras[0].camera.principal_point == (432.0, 648.0)


def test_other_camera_counts():
    small = make_rig(seed=0, n_cameras=7)
    assert len(small) == 7 and [c.position for c in small.cameras] == list(range(1, 8))
    with pytest.raises(StudioError):
        make_rig(n_cameras=0)


def test_colmap_export_round_trip(rig, tmp_path):
    model = rig.colmap_model()
    write_model(tmp_path, model)
    back = read_model(tmp_path)
    assert back.names() == [image_name(c.position, c.serial) for c in rig.cameras]
    for c in rig.cameras:
        im = back.image_by_name(c.name)
        np.testing.assert_allclose(im.centre, c.centre, atol=1e-6)
        np.testing.assert_array_equal(back.camera_of(im).params, c.camera.params)


def test_rig_toml(rig, tmp_path):
    path = rig.write_toml(tmp_path / "rig.toml")
    cfg = tomllib.loads(path.read_text())
    assert cfg["rig_id"] == rig.rig_id and cfg["image_width"] == 864 and cfg["image_height"] == 1296
    assert len(cfg["cameras"]) == 66
    first = cfg["cameras"][0]
    assert first["serial"] == rig.cameras[0].serial and first["position"] == 1 and first["trigger_channel"] == 1
    assert first["image"] == rig.cameras[0].name
    np.testing.assert_allclose(first["centre_mm"], rig.cameras[0].centre, atol=1e-3)
