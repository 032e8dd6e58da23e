"""Frames as DSLRs write them: RAW beside the JPEG (both checksummed in the manifest), a RAW-only rig developed
to its working image, full-size frames a whole multiple of the calibration (read downscaled by recon), and the
size a frame may not have."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from capture.state import ShotState
from recon.dataset import load_dataset, read_bgr
from recon.imagefile import develop_raw, image_size, imread
from recon.shoot import load_shoot
from tests.capture.fakes import write_recorded_shoot
from ui.wiring import build_daemon, mock_config

S = ShotState


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A recorded shoot of 3 cameras whose frames are smooth colour gradients (a scene a Bayer sensor can see)."""
    import cv2

    root = write_recorded_shoot(tmp_path_factory.mktemp("rec") / "shoot", 3)
    m = json.loads((root / "manifest.json").read_text())
    for k, c in enumerate(m["cameras"]):
        h, w = imread(root / c["file"], cv2.IMREAD_COLOR).shape[:2]
        y, x = np.mgrid[0:h, 0:w].astype(np.float32)
        img = np.stack([40 + 150 * x / w, 60 + 120 * y / h, np.full_like(x, 90.0 + 40 * k)], axis=-1).astype(np.uint8)
        data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 98])[1].tobytes()
        (root / c["file"]).write_bytes(data)
        c["bytes"], c["sha256"] = len(data), hashlib.sha256(data).hexdigest()
    (root / "manifest.json").write_text(json.dumps(m))
    return root


def _shoot(recorded: Path, tmp_path: Path, *, image_format: str = "jpeg", frame_scale: int = 1):
    cfg = mock_config(recorded, tmp_path / "store")
    cams = cfg.camera_backend
    cams = cams.model_copy(update={
        "settings": cams.settings.__class__(**{**cams.settings.to_json(), "image_format": image_format}),
        "replay": cams.replay.model_copy(update={"frame_scale": frame_scale}),
    })
    cfg = cfg.model_copy(update={
        "camera_backend": cams,
        "timeouts": cfg.timeouts.model_copy(update={"frame_s": 2.0, "download_s": 10.0, "shot_s": 30.0}),
    })
    d = build_daemon(cfg, pipeline=lambda p, pr, **k: {})
    try:
        d.start()
        return d.shoot_and_wait(60)
    finally:
        d.stop()


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_raw_and_jpeg_are_both_stored_with_their_checksums(recorded: Path, tmp_path: Path) -> None:
    r = _shoot(recorded, tmp_path, image_format="raw+jpeg")
    assert r.state is S.STORED, r.missing
    shoot = load_shoot(r.shoot_dir)  # checks the RAW files' sizes and digests too
    for cam in shoot.cameras:
        assert cam.file.endswith(".jpg") and (r.shoot_dir / cam.file).read_bytes()[:2] == b"\xff\xd8"
        assert cam.raw is not None and cam.raw["file"] == f"raw/pos{cam.position:02d}_{cam.serial}.dng"
        assert not cam.raw["developed"] and cam.raw["sha256"] == _sha(r.shoot_dir / cam.raw["file"])
    # a RAW changed on disk after the shot is caught by the shoot check
    cam = shoot.cameras[0]
    p = r.shoot_dir / cam.raw["file"]
    data = bytearray(p.read_bytes())
    data[-1] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(Exception, match="SHA-256 does not match"):
        load_shoot(r.shoot_dir)


def test_a_raw_only_rig_is_developed_to_its_working_image(recorded: Path, tmp_path: Path) -> None:
    r = _shoot(recorded, tmp_path, image_format="raw")
    assert r.state is S.STORED, r.missing
    shoot = load_shoot(r.shoot_dir)
    for cam in shoot.cameras:
        assert cam.raw is not None and cam.raw["developed"] and cam.raw["file"].endswith(".dng")
        developed = shoot.read_image(cam).astype(np.float32)
        original = read_bgr(recorded / cam.file).astype(np.float32)  # what the body's sensor saw
        assert developed.shape == original.shape
        # the working image is the stored RAW as LibRaw develops it, and that is the scene the body saw
        again = develop_raw((r.shoot_dir / cam.raw["file"]).read_bytes()).astype(np.float32)
        assert np.abs(developed - again).mean() < 1.5
        assert np.abs(developed - original)[2:-2, 2:-2].mean() < 2.0


def test_full_size_frames_are_stored_whole_and_read_at_the_working_size(recorded: Path, tmp_path: Path) -> None:
    r = _shoot(recorded, tmp_path, frame_scale=2)
    assert r.state is S.STORED, r.missing
    ds = load_dataset(r.shoot_dir)
    v = ds.views[0]
    full = image_size(v.image_path)
    assert full == (2 * v.camera.width, 2 * v.camera.height)  # stored as the body wrote it
    img = read_bgr(v.image_path, size=v.size)
    assert img.shape[:2] == (v.camera.height, v.camera.width)  # the calibration's intrinsics hold for this
    original = read_bgr(recorded / Path(v.image_path).relative_to(r.shoot_dir)).astype(np.float32)
    assert np.abs(img.astype(np.float32) - original).mean() < 4.0


def test_a_size_that_is_no_whole_scale_of_the_calibration_is_one_clear_line(recorded: Path, tmp_path: Path) -> None:
    import cv2

    odd = tmp_path / "odd.jpg"
    h, w = imread(next((recorded / "images").iterdir()), cv2.IMREAD_COLOR).shape[:2]
    cv2.imwrite(str(odd), np.zeros((h * 2 + 1, w * 2, 3), np.uint8))
    with pytest.raises(Exception) as err:
        read_bgr(odd, size=(w, h))
    msg = str(err.value)
    assert "\n" not in msg and f"is {2 * w}x{2 * h + 1} px: neither the calibration's {w}x{h} nor a whole multiple" in msg


def test_machine_vision_png_and_tiff_frames_are_accepted_and_stored_as_such(tmp_path: Path) -> None:
    import cv2

    from capture.calibration import load_calibration
    from capture.jpeg import image_problem
    from capture.verify import frame_problem
    from recon.colmap_model import read_model
    from recon.shoot import ShootWriter, image_name
    from rig.config import CameraEntry
    from tests.capture.fakes import H, W, write_calibration

    entries = [CameraEntry(serial=f"SNA{p}", position=p, bus="usb0", trigger_channel=p) for p in (1, 2)]
    write_calibration(tmp_path / "calib", entries)  # the rig calibration names posNN_SERIAL.jpg
    calib = load_calibration(tmp_path / "calib")
    grey16 = (np.arange(W * H, dtype=np.uint16).reshape(H, W) * 7)
    png = cv2.imencode(".png", grey16)[1].tobytes()
    tif = cv2.imencode(".tif", np.zeros((H, W, 3), np.uint8))[1].tobytes()
    w = ShootWriter(tmp_path / "s", shoot_id="s", rig_id="r", calibration_ref=calib.ref)
    for e, data in zip(entries, (png, tif), strict=True):
        rec = w.add_image(position=e.position, serial=e.serial, data=data)
        path = tmp_path / "s" / rec.file
        assert path.suffix == (".png" if data is png else ".tif")
        assert frame_problem(path, data, nbytes=rec.size, sha256=rec.sha256, calibration=calib) is None
    w.write_calibration(calib.subset([image_name(e.position, e.serial, ".png") for e in entries]))
    w.finish()
    shoot = load_shoot(tmp_path / "s")  # found in the calibration under the rig's .jpg names
    assert [c.name for c in shoot.cameras] == ["pos01_SNA1.png", "pos02_SNA2.tif"]
    assert {im.name for im in read_model(tmp_path / "s" / "calibration").images.values()} == {
        "pos01_SNA1.jpg", "pos02_SNA2.jpg"}
    assert image_problem(png[:-12]) == "truncated PNG (no IEND chunk at the end)"
    assert image_problem(b"GIF89a....") == "not a JPEG, PNG or TIFF image"


def test_raw_problem_checks_the_size_and_hashes_only_when_asked(tmp_path: Path) -> None:
    import hashlib

    from capture.verify import raw_problem

    p = tmp_path / "pos01_SN1.dng"
    p.write_bytes(b"II*\0" + bytes(100))
    good = hashlib.sha256(p.read_bytes()).hexdigest()
    assert raw_problem(p, nbytes=104) is None and raw_problem(p, nbytes=104, sha256=good) is None
    assert raw_problem(p, nbytes=105) == "RAW file is 104 bytes, download was 105"
    p.write_bytes(b"II*\0" + bytes(99) + b"x")  # same size, other bytes: only a hash sees it (a file from before a crash)
    assert raw_problem(p, nbytes=104) is None
    assert raw_problem(p, nbytes=104, sha256=good) == "SHA-256 of the stored RAW file differs from the download"
    assert "unreadable" in (raw_problem(tmp_path / "gone.dng", nbytes=1) or "")


def test_two_cameras_on_one_output_fire_together_and_are_both_stored(recorded: Path, tmp_path: Path) -> None:
    """A splitter cable: cameras 2 and 3 share trigger channel 1 (channel 2's output unused); the shared channel has
    no X-contact line (the rig check refuses one), so those two are EXIF-synced while camera 1 is feedback-synced."""
    from rig.config import parse_rig_config
    from ui.wiring import build_daemon, mock_config_toml

    text = mock_config_toml(recorded, tmp_path / "store")
    text = text.replace("trigger_channel = 2", "trigger_channel = 1")
    text = text.replace('[trigger.gpiod.feedback_lines]\n"0" = 0\n"1" = 1\n"2" = 2', '[trigger.gpiod.feedback_lines]\n"0" = 0')
    cfg = parse_rig_config(text, base_dir=recorded)
    assert [e.position for e in cfg.trigger_channels()[1]] == [2, 3]
    d = build_daemon(cfg, pipeline=lambda p, pr, **k: {}, checks=False)
    try:
        d.start()
        r = d.shoot_and_wait(60)
    finally:
        d.stop()
    assert r.state is S.STORED, r
    m = load_shoot(r.shoot_dir).manifest
    assert [c.status for c in m.cameras] == ["ok", "ok", "ok"]
    assert [c.sync for c in m.cameras] == ["feedback", "exif", "exif"]


def test_a_restart_takes_a_stored_cameras_raw_file_back_with_its_image(tmp_path: Path) -> None:
    """Resume after a crash re-adds what the journal says was stored: the JPEG and the RAW beside it, both
    checked against their journalled digests; a RAW that changed on disk sends the camera back to its card."""
    from capture.shot import readopt_stored
    from recon.shoot import ShootWriter

    first = ShootWriter(tmp_path / "shoot", shoot_id="s1", rig_id="r", calibration_ref="c")
    rec = first.add_image(position=3, serial="SN3", data=b"\xff\xd8jpeg bytes\xff\xd9", timestamp="2026-12-18T10:00:00Z")
    rec = first.add_raw(position=3, data=b"II*\x00raw bytes", suffix=".CR2")
    cam = {"position": 3, "file": rec.file, "bytes": rec.size, "sha256": rec.sha256, "timestamp": rec.timestamp,
           "raw": rec.raw}
    again = ShootWriter(tmp_path / "shoot", shoot_id="s1", rig_id="r", calibration_ref="c", exist_ok=True)
    assert readopt_stored(again, tmp_path / "shoot", "SN3", cam)
    (c,) = again.finish().cameras
    assert c.raw == rec.raw and c.sha256 == rec.sha256
    assert (tmp_path / "shoot" / rec.raw["file"]).read_bytes() == b"II*\x00raw bytes"
    (tmp_path / "shoot" / rec.raw["file"]).write_bytes(b"II*\x00changed!")
    third = ShootWriter(tmp_path / "shoot", shoot_id="s1", rig_id="r", calibration_ref="c", exist_ok=True)
    assert not readopt_stored(third, tmp_path / "shoot", "SN3", cam)
    assert not readopt_stored(third, tmp_path / "shoot", "SN3", {**cam, "file": "images/gone.jpg"})
