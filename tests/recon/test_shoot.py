"""The shoot folder contract: writer output validates; every inconsistency is reported at once."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.colmap_model import Camera, ColmapModel, Image, write_model
from recon.errors import ReconError, ShootError
from recon.imagefile import image_size
from recon.shoot import (
    MAX_NESTING,
    ShootWriter,
    decode_orientation,
    encode_orientation,
    file_digest,
    image_name,
    load_shoot,
    nested_deeper_than,
    read_manifest,
)

W, H = 48, 64
SERIALS = ["SN4DA1C3", "SN000001", "SNBEEF42"]


def jpeg(value: int, w: int = W, h: int = H) -> bytes:
    img = np.full((h, w, 3), value, np.uint8)
    img[::7] = 255 - value
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def calibration(names: list[str], *, size: tuple[int, int] = (W, H)) -> ColmapModel:
    cams = {i: Camera(i, "PINHOLE", size[0], size[1], [50.0, 50.0, size[0] / 2, size[1] / 2]) for i in range(1, len(names) + 1)}
    ims = {i: Image(i, [1, 0, 0, 0], [0, 0, 1000.0 + i], i, n) for i, n in enumerate(names, start=1)}
    return ColmapModel(cams, ims)


def make_shoot(root: Path, *, truth: bool = False, plates: bool = False) -> Path:
    w = ShootWriter(root, shoot_id="s1", rig_id="rig-test", calibration_ref="calib-1", trigger_time="2026-12-13T10:00:00+00:00")
    names = []
    for pos, serial in enumerate(SERIALS, start=7):
        w.add_image(position=pos, serial=serial, data=jpeg(20 * pos), timestamp="2026-12-13T10:00:00.002+00:00")
        names.append(image_name(pos, serial))
        if plates:
            w.add_plate(position=pos, serial=serial, data=jpeg(10))
        if truth:
            mask = np.zeros((H, W), bool)
            mask[10:20, 5:30] = True
            w.write_truth_maps(position=pos, serial=serial, mask=mask, angle=np.full((H, W), 0.3), valid=mask)
    if truth:
        (root / "truth" / "strands.hair").write_bytes(b"HAIR")
        (root / "truth" / "head.ply").write_bytes(b"ply")
    w.write_calibration(calibration(names))
    w.finish()
    return root


def problems_of(root: Path, **kw) -> list[str]:
    with pytest.raises(ShootError) as info:
        load_shoot(root, **kw)
    assert isinstance(info.value, ReconError) and isinstance(info.value, ValueError)
    return info.value.problems


def test_image_name_and_helpers(tmp_path):
    assert image_name(7, "SN4DA1C3") == "pos07_SN4DA1C3.jpg"
    assert image_name(66, "SN1") == "pos66_SN1.jpg"
    with pytest.raises(ShootError):
        image_name(1, "bad_serial")
    p = tmp_path / "a.jpg"
    p.write_bytes(jpeg(100, 31, 17))
    assert image_size(p) == (31, 17)
    assert file_digest(p)[0] == p.stat().st_size


def test_orientation_encoding_round_trip(rng):
    a = rng.uniform(-5, 5, (20, 30))
    valid = rng.random((20, 30)) > 0.3
    got, ok = decode_orientation(encode_orientation(a, valid))
    np.testing.assert_array_equal(ok, valid)
    diff = np.abs(got - np.mod(a, np.pi))
    diff = np.minimum(diff, np.pi - diff)  # angles are modulo π
    assert diff[valid].max() < 1e-4 and (got >= 0).all() and (got < np.pi).all()


def test_written_shoot_loads(tmp_path):
    root = make_shoot(tmp_path / "s", truth=True, plates=True)
    shoot = load_shoot(root)
    assert shoot.manifest.status == "complete" and shoot.manifest.rig_id == "rig-test"
    assert [c.serial for c in shoot.cameras] == SERIALS
    cam = shoot.cameras[0]
    assert shoot.read_image(cam).shape == (H, W, 3)
    assert shoot.read_mask(cam).sum() == 250
    angle, valid = shoot.read_orientation(cam)
    assert valid.sum() == 250 and abs(float(angle[valid].mean()) - 0.3) < 1e-4
    assert shoot.colmap_image(cam).name == cam.name
    assert shoot.read_plate(cam).shape == (H, W, 3)


def test_failed_camera_makes_a_partial_shoot(tmp_path):
    root = tmp_path / "s"
    w = ShootWriter(root, shoot_id="s2", rig_id="r", calibration_ref="c")
    w.add_image(position=1, serial="SNA", data=jpeg(50))
    w.add_failed(position=2, serial="SNB", error="camera did not fire")
    w.write_calibration(calibration([image_name(1, "SNA"), image_name(2, "SNB")]))
    assert w.finish().status == "partial"
    shoot = load_shoot(root)
    assert len(shoot.cameras) == 1 and len(shoot.manifest.cameras) == 2
    with pytest.raises(ShootError, match="already exists"):
        ShootWriter(root, shoot_id="s2", rig_id="r", calibration_ref="c")


def test_every_problem_is_reported_at_once(tmp_path):
    root = make_shoot(tmp_path / "s")
    names = [image_name(p, s) for p, s in zip(range(7, 10), SERIALS, strict=True)]
    (root / "images" / names[0]).unlink()  # missing image
    data = bytearray((root / "images" / names[1]).read_bytes())
    data[-10] ^= 0xFF  # same size, wrong checksum
    (root / "images" / names[1]).write_bytes(bytes(data))
    with open(root / "images" / names[2], "ab") as fh:  # size mismatch
        fh.write(b"\0\0")
    (root / "images" / "stray.jpg").write_bytes(jpeg(1))  # unlisted file
    # calibration: one image renamed, and one camera of the wrong size
    calib = calibration([names[0], "pos08_SNWRONG.jpg", names[2]])
    calib.cameras[3] = Camera(3, "PINHOLE", W * 2, H, [50.0, 50.0, W, H / 2])
    write_model(root / "calibration", calib)
    problems = problems_of(root)
    text = "\n".join(problems)
    assert f"image images/{names[0]} (pos 7, SN4DA1C3) is missing" in text
    assert f"image images/{names[1]}: SHA-256 does not match" in text
    assert f"image images/{names[2]}: size is" in text
    assert "images/stray.jpg is not listed in the manifest" in text
    assert f"calibration has no image named {names[1]}" in text
    assert "calibration image pos08_SNWRONG.jpg is not a camera of the manifest" in text
    assert (f"image images/{names[2]} is {W}x{H} px: neither the calibration's {2 * W}x{H} nor a whole multiple of it "
            "(calibration camera 3)") in text
    assert len(problems) == 7, problems
    # the exception message carries them all too
    with pytest.raises(ShootError, match="7 problem"):
        load_shoot(root)


def test_image_size_mismatch_with_calibration(tmp_path):
    root = make_shoot(tmp_path / "s")
    calib = calibration([image_name(p, s) for p, s in zip(range(7, 10), SERIALS, strict=True)], size=(W, H + 1))
    write_model(root / "calibration", calib)
    problems = problems_of(root)
    assert len(problems) == 3 and all(f"is {W}x{H} px: neither the calibration's {W}x{H + 1}" in p for p in problems)


def test_manifest_schema_errors_are_all_listed(tmp_path):
    root = make_shoot(tmp_path / "s")
    m = json.loads((root / "manifest.json").read_text())
    m["version"] = 2
    m["trigger_time"] = "yesterday"
    del m["rig_id"]
    m["status"] = "complete"
    m["cameras"][0]["sha256"] = "xyz"
    m["cameras"][1]["serial"] = SERIALS[2]  # duplicate serial (and file name now wrong)
    m["cameras"][2]["timestamp"] = "2026-12-13T10:00:00"  # no UTC offset
    (root / "manifest.json").write_text(json.dumps(m))
    text = "\n".join(problems_of(root))
    for want in (
        "version must be 1",
        "trigger_time 'yesterday' is not ISO 8601",
        "rig_id must be a non-empty string",
        "sha256 must be 64 lowercase hex",
        f"serial {SERIALS[2]} is also used",
        "file must be 'images/pos08_SNBEEF42.jpg'",
        "has no UTC offset",
    ):
        assert want in text, want


def test_missing_manifest_and_calibration(tmp_path):
    root = make_shoot(tmp_path / "s")
    (root / "manifest.json").unlink()
    shutil.rmtree(root / "calibration")
    problems = problems_of(root)
    assert any("manifest.json is missing" in p for p in problems)
    assert any(p.startswith("calibration:") and "missing" in p for p in problems)
    bad = make_shoot(tmp_path / "t")
    (bad / "manifest.json").write_text("{not json")
    assert "not valid JSON" in problems_of(bad)[0]


def test_truth_and_plates_are_checked(tmp_path):
    root = make_shoot(tmp_path / "s", truth=True, plates=True)
    name = image_name(8, SERIALS[1])
    (root / "plates" / name).unlink()
    (root / "truth" / "masks" / name.replace(".jpg", ".png")).unlink()
    (root / "truth" / "head.ply").unlink()
    text = "\n".join(problems_of(root, verify_checksums=False))
    assert f"clean plate plates/{name} is missing" in text
    assert "truth masks truth/masks/pos08_SN000001.png is missing" in text
    assert "truth head file truth/head.ply is missing" in text


@pytest.mark.parametrize("depth", [MAX_NESTING + 1, 100_000])
def test_a_deeply_nested_manifest_is_one_problem_not_a_recursion_error(tmp_path, depth):
    root = make_shoot(tmp_path / "s")
    (root / "manifest.json").write_text("[" * depth + "]" * depth)
    assert problems_of(root) == [f"manifest.json is nested deeper than {MAX_NESTING} levels"]
    # nested inside a valid manifest's free-form capture section: the same problem
    good = make_shoot(tmp_path / "t")
    text = (good / "manifest.json").read_text()
    deep = "[" * depth + "]" * depth
    (good / "manifest.json").write_text(text.rstrip().rstrip("}") + f', "capture": {{"x": {deep}}}}}')
    problems: list[str] = []
    assert read_manifest(good / "manifest.json", problems) is None
    assert problems == [f"manifest.json is nested deeper than {MAX_NESTING} levels"]


def test_nesting_depth_is_counted_without_recursion():
    deep: list = []
    for _ in range(200_000):
        deep = [deep]
    assert nested_deeper_than(deep, 10)
    assert not nested_deeper_than({"a": [1, {"b": [2]}]}, 4)
    assert nested_deeper_than({"a": [1, {"b": [2]}]}, 3)
    assert not nested_deeper_than("scalar", 0)


@pytest.mark.parametrize(("text", "problem"), [
    ('{"cameras": "x"}', "manifest: cameras must be a non-empty list"),
    ("[1, 2]", "manifest: top level must be a JSON object"),
    ("\xff not json", "manifest.json is not valid JSON"),
    ('{"format": "hairbooth-shoot", "cameras": [3]}', "manifest: cameras[0] must be an object"),
])
def test_read_manifest_names_each_kind_of_damage(tmp_path, text, problem):
    path = tmp_path / "manifest.json"
    path.write_text(text, encoding="latin-1")
    problems: list[str] = []
    read_manifest(path, problems)
    assert any(p.startswith(problem) for p in problems), problems
    assert all("\n" not in p for p in problems)


def test_read_manifest_of_a_written_shoot(tmp_path):
    root = make_shoot(tmp_path / "s")
    problems: list[str] = []
    read = read_manifest(root / "manifest.json", problems)
    assert problems == [] and read is not None
    raw, manifest = read
    assert raw["shoot_id"] == manifest.shoot_id == "s1" and len(manifest.cameras) == len(SERIALS)
    assert read_manifest(tmp_path / "none.json", problems) is None and problems == ["manifest.json is missing"]


def test_a_calibration_record_nested_too_deep_is_one_problem(tmp_path):
    root = make_shoot(tmp_path / "s")
    (root / "calibration" / "calibration.json").write_text("[" * 100_000 + "]" * 100_000)
    assert problems_of(root) == [f"calibration: calibration.json is nested deeper than {MAX_NESTING} levels"]
