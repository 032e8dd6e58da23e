"""Shot checks (capture.checks): every image fault of the replay rig is caught by its check and names its camera,
a clean shoot raises nothing, and the result reaches the manifest (still a valid shoot) and the event stream."""

from __future__ import annotations

import json
import shutil
import threading
from pathlib import Path

import pytest

from capture.checks import CHECKS_FILE, CheckConfig, ShotChecker
from recon.colmap_model import read_model
from recon.shoot import load_shoot

#: rig positions of the rendered shoot: two groups of neighbours, around camera 12 and camera 40
POSITIONS = (10, 11, 12, 13, 14, 38, 39, 40, 41, 42)


def render_check_shoot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 10-camera synthetic shoot (the 66-camera rig's cameras 10-14 and 38-42), rendered once per session."""
    from studio.head import default_head
    from studio.rig import VirtualRig, make_rig
    from studio.shoot import write_synthetic_shoot
    from studio.styles import generate_style

    out = tmp_path_factory.getbasetemp() / "checks-10cam"
    if not (out / "manifest.json").is_file():
        full = make_rig(seed=0)
        cams = tuple(c for c in full.cameras if c.position in POSITIONS)
        strands = generate_style("short_straight", n_strands=3000, seed=0)
        write_synthetic_shoot(out, strands, default_head().mesh(resolution_mm=6.0), seed=0,
                              rig=VirtualRig(full.rig_id, cams), shoot_id="checks-10cam", exist_ok=True)
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return render_check_shoot(tmp_path_factory)


def _faulted(recorded: Path, out: Path, faults: list[str]) -> Path:
    """A copy of the recorded shoot whose images are what the replay bodies write under ``faults``."""
    from hwmocks.devices.replay import ReplayRig

    shutil.copytree(recorded, out)
    m = json.loads((recorded / "manifest.json").read_text())
    rig = ReplayRig(recorded, [(c["serial"], c["position"], "usb1", None) for c in m["cameras"]], faults=faults)
    for c in m["cameras"]:
        (out / c["file"]).write_bytes(rig.camera(c["serial"]).image or b"")
    return out


def _checker(recorded: Path, **kw) -> ShotChecker:
    return ShotChecker(read_model(recorded / "calibration"), reference_dir=recorded / "images",
                       config=CheckConfig(workers=2), **kw)


@pytest.mark.slow
def test_a_clean_shoot_raises_nothing_and_stays_a_valid_shoot(recorded: Path, tmp_path: Path) -> None:
    shoot = _faulted(recorded, tmp_path / "clean", [])
    checker = _checker(recorded)
    assert checker.prepare() == len(POSITIONS)
    for _ in range(2):  # the first against the neighbours, the second against each camera's own last shot
        r = checker.check("clean", shoot)
        assert r.ok and r.failures == [] and not r.recalibrate, r.failures
    assert all(c.measures["drift_px"] == 0.0 for c in r.cameras.values())
    manifest = load_shoot(shoot).manifest  # the rewritten manifest still validates
    assert manifest.capture["checks"]["ok"] is True and manifest.capture["checks"]["file"] == CHECKS_FILE
    assert set(json.loads((shoot / CHECKS_FILE).read_text())["cameras"]) == {c.serial for c in manifest.cameras}


@pytest.mark.slow
@pytest.mark.parametrize(("fault", "position", "check", "words"), [
    ("defocus:12", 12, "focus", "camera 12 is out of focus"),
    ("defocus:40:5", 40, "focus", "camera 40 is out of focus"),
    ("overexpose:12", 12, "exposure", "camera 12 is overexposed"),
    ("bumped:40:2", 40, "drift", "camera 40 has moved since the calibration"),
    ("bumped:12:-1", 12, "drift", "camera 12 has moved since the calibration"),
])
def test_each_fault_is_caught_by_its_check_and_names_its_camera(recorded: Path, tmp_path: Path, fault: str,
                                                                position: int, check: str, words: str) -> None:
    r = _checker(recorded).check("faulty", _faulted(recorded, tmp_path / "shoot", [fault]))
    assert [(f["position"], f["check"]) for f in r.failures] == [(position, check)], r.failures
    assert r.failures[0]["message"].startswith(words)
    assert r.recalibrate is (check == "drift")
    assert r.summary()["retake"] and words in r.summary()["reason"]


@pytest.mark.slow
def test_hair_cut_off_by_the_frame_is_named_with_its_edge(recorded: Path, tmp_path: Path) -> None:
    """Camera 13's picture moved up until the top of the hair (by the truth mask) is 40 px out of the frame."""
    import cv2
    import numpy as np

    shoot = _faulted(recorded, tmp_path / "shoot", [])
    cam = next(c for c in load_shoot(shoot, verify_checksums=False).cameras if c.position == 13)
    img = cv2.imread(str(shoot / cam.file))
    truth = cv2.imread(str(shoot / "truth" / "masks" / (Path(cam.name).stem + ".png")), cv2.IMREAD_GRAYSCALE)
    top = int(np.nonzero(truth.any(axis=1))[0][0])
    moved = cv2.warpAffine(img, np.float32([[1, 0, 0], [0, 1, -(top + 40)]]), (img.shape[1], img.shape[0]),
                           borderMode=cv2.BORDER_REPLICATE)
    cv2.imwrite(str(shoot / cam.file), moved)
    r = _checker(recorded).check("cut", shoot)
    by = {(f["position"], f["check"]): f["message"] for f in r.failures}
    assert by.get((13, "coverage")) == "camera 13 cuts the hair off at its top edge", r.failures
    assert {p for p, _ in by} == {13}


@pytest.mark.slow
def test_replay_names_both_cameras_in_the_manifest_and_on_the_event_stream(recorded: Path, tmp_path: Path) -> None:
    """The done-when: ``hairbooth replay SHOOT --store DIR --fault defocus:12 --fault bumped:40:2``."""
    from ui.wiring import build_daemon, mock_config

    before = {t.name for t in threading.enumerate()}
    cfg = mock_config(recorded, tmp_path / "store")
    d = build_daemon(cfg, faults=["defocus:12", "bumped:40:2"], pipeline=lambda p, pr, **k: {})
    try:
        d.start()
        sub = d.events.subscribe()
        result = d.shoot_and_wait(60)
        summary = d.wait_checks(result.shot_id, 120)
        events = [e for e in iter(lambda: sub.get(timeout=0.0), None) if e.kind == "checks"]
        sub.close()
        clean = d.shoot_and_wait(60)
        clean_summary = d.wait_checks(clean.shot_id, 120)
    finally:
        d.stop()
    assert {t.name for t in threading.enumerate()} - before == set()
    named = {(f["position"], f["check"]) for f in summary["failures"]}
    assert named == {(12, "focus"), (40, "drift")} and summary["recalibrate"]
    assert {(f["position"], f["check"]) for f in load_shoot(result.shoot_dir).manifest.capture["checks"]["failures"]} == named
    (ev,) = events
    assert ev.data["shot"] == result.shot_id and {(f["position"], f["check"]) for f in ev.data["failures"]} == named
    # the faults stay injected, so the second shot is named again; its focus is now judged by camera 12's own
    # history, which holds no blurred shot (a failed one is never remembered)
    assert {(f["position"], f["check"]) for f in clean_summary["failures"]} == named
