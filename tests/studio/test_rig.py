"""The virtual 66-camera rig: optics of capture set A, layout, determinism, COLMAP and rig-config TOML export."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from hwmocks.devices.fake_gpiod import FakeGpiod
from recon.colmap_model import read_model, write_model
from recon.shoot import image_name
from rig.config import load_rig_config, parse_rig_config
from rig.triggers.factory import build_trigger
from studio.errors import StudioError
from studio.rig import IMAGE_HEIGHT, IMAGE_WIDTH, make_rig, nominal_focal_px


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
    assert cfg["rig_id"] == rig.rig_id and cfg["store"]["path"] == "store"
    assert cfg["trigger"]["backend"] == "gpiod" and cfg["trigger"]["simulated"] is True
    assert cfg["cameras"]["backend"] == "replay"
    assert len(cfg["camera"]) == 66
    first = cfg["camera"][0]
    assert first == {"serial": rig.cameras[0].serial, "position": 1, "bus": "usb0", "trigger_channel": 1}
    assert {c["bus"] for c in cfg["camera"]} == {f"usb{i}" for i in range(6)}
    lines = cfg["trigger"]["gpiod"]
    assert lines["release_lines"]["1"] == 0 and lines["focus_lines"]["1"] == 1 and lines["feedback_lines"]["66"] == 65


@pytest.mark.parametrize("backend", ["gpiod", "esper", "usb"])
def test_rig_toml_parses_without_problems(rig, tmp_path, backend):
    path = rig.write_toml(tmp_path / "rig.toml", trigger_backend=backend, replay_dir="shoot", calibration_dir="calibration")
    cfg = load_rig_config(path)
    assert cfg.rig_id == rig.rig_id and cfg.store_dir == tmp_path / "store" and cfg.calibration_dir == tmp_path / "calibration"
    assert cfg.trigger.backend == backend and cfg.trigger.simulated and cfg.trigger.section() is not None
    assert [c.serial for c in cfg.cameras] == [c.serial for c in rig.cameras]
    assert [c.trigger_channel for c in cfg.cameras] == [c.trigger_channel for c in rig.cameras]
    buses = cfg.buses()
    assert len(buses) == 6 and all(len(cams) == 11 for cams in buses.values())
    assert cfg.camera_backend.backend == "replay" and cfg.camera_backend.replay.shoot_dir == tmp_path / "shoot"
    if backend == "esper":
        assert cfg.trigger.esper.n_channels >= 67 and len(cfg.trigger.esper.ports) == 3
    if backend == "usb":
        assert cfg.trigger.usb.channels_per_board == 8 and cfg.trigger.usb.n_channels == 72


def test_rig_toml_of_other_rigs_and_bad_options(tmp_path):
    small = make_rig(seed=0, n_cameras=7)
    cfg = parse_rig_config(small.toml(n_buses=2, feedback=False))
    assert len(cfg.cameras) == 7 and sorted(cfg.buses()) == ["usb0", "usb1"] and cfg.trigger.gpiod.feedback_lines == {}
    with pytest.raises(StudioError, match="trigger_backend"):
        small.toml(trigger_backend="relay")


def test_rig_toml_drives_the_simulated_trigger(rig):
    cfg = parse_rig_config(rig.toml(trigger_backend="gpiod"))
    fired: list[tuple[int, ...]] = []
    fake = FakeGpiod.for_config(cfg.trigger.gpiod, flash_delay_ms=2.0, on_release=lambda chans, t: fired.append(chans))
    trig = build_trigger(cfg.trigger, transport=fake)
    channels = sorted(cfg.trigger_channels())
    report = trig.fire(channels, pulse_ms=2.0)
    trig.close()
    assert sorted(c for chans in fired for c in chans) == channels == [c.trigger_channel for c in rig.cameras]
    assert sorted(report.feedback_ns) == channels  # every camera's flash feedback came back


def test_rig_toml_on_ch340_relay_boards(rig, tmp_path):
    cfg = load_rig_config(rig.write_toml(tmp_path / "rig.toml", trigger_backend="ch340", replay_dir="shoot",
                                         calibration_dir="calibration"))
    assert cfg.trigger.backend == "ch340" and cfg.trigger.ch340.channels_per_board == 8
    assert len(cfg.trigger.ch340.ports) == 9 and cfg.trigger.ch340.n_channels >= 67
