"""Shots on the fake card rig: the complete path, every fault kind, bounded downloads, one thread per camera."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from capture.calibration import load_calibration
from capture.daemon import DaemonBusy
from capture.state import ShotState
from recon.colmap_model import read_model
from recon.shoot import load_shoot
from rig.config import TimeoutsConfig

S = ShotState


def _manifest(result) -> dict:
    return json.loads((result.shoot_dir / "manifest.json").read_text())


def test_complete_shot_is_stored_validated_and_queued(make_daemon) -> None:
    d, rig = make_daemon(6, software=(6,))
    r = d.shoot_and_wait(20)
    assert r.state is S.STORED and r.status == "complete" and r.missing == {}
    assert r.shoot_dir == d.store.shoots_dir / r.shot_id
    shoot = load_shoot(r.shoot_dir)
    m = shoot.manifest
    assert m.rig_id == "test-rig" and len(m.ok_cameras) == 6
    cap = m.capture
    assert [h["state"] for h in cap["history"]] == ["idle", "arming", "firing", "collecting", "verifying", "storing", "stored"]
    assert cap["state"] == "stored" and cap["trigger"]["channels"] == [0, 1, 2, 3, 4]
    assert cap["trigger"]["software"] == ["SNT0006"] and cap["trigger"]["report"]["spread_ms"] >= 0
    # no X-contact feedback on this trigger: every camera is timed by its EXIF, none by the host's arrival times
    assert cap["verification"]["ok"] == 6 and cap["verification"]["capture_spread_ms"] is None
    assert cap["verification"]["sync"] == {"feedback": 0, "exif": 6, "unverified": 0}
    assert {c.sync for c in m.ok_cameras} == {"exif"} and all(c.exposure_time for c in m.ok_cameras)
    # calibration restricted to this shoot's names, calibration ref recorded
    assert sorted(shoot.calibration.names()) == sorted(c.name for c in m.cameras)
    assert m.calibration_ref == load_calibration(d.config.calibration_dir).ref
    # every frame came from its own camera's card, byte for byte
    for cam in m.cameras:
        card = rig.cameras[cam.serial].card
        assert (r.shoot_dir / cam.file).read_bytes() in {p.read_bytes() for p in card.glob("*.jpg")}
    assert rig.trigger.fired == [(0, 1, 2, 3, 4)]
    assert rig.trigger.focused == [((0, 1, 2, 3, 4), True), ((0, 1, 2, 3, 4), False)]
    assert d.queue.wait_idle(10) and d.queue.latest_for(r.shot_id).state == "done"
    assert list(d.store.staging_dir.iterdir()) == []
    kinds = [e.kind for e in d.events.since(0)]
    assert kinds.count("frame") == 6 and "verify" in kinds and "stored" in kinds


def test_each_camera_is_driven_from_one_thread(make_daemon) -> None:
    d, rig = make_daemon(4)
    d.shoot_and_wait(20)
    d.shoot_and_wait(20)
    for cam in rig.cameras.values():
        names = {t for _, t in cam.calls}
        assert names == {f"camera-{cam.serial}"}, names


@pytest.mark.parametrize(("fault", "why"), [
    ("missing", "not found"),
    ("no-frame", "no frame within"),
    ("late", "no frame within"),
    ("drop", "download failed: disconnected"),
    ("bug", "download failed: driver error: ValueError: frame table index out of range"),
    ("corrupt", "truncated JPEG"),
    ("swapped", "reports serial SWAPPED1"),
    ("card-full", "card full"),
    ("stale", "s before the trigger (camera clock offset +0.00 s at arm; tolerance 2 s): not this shot's frame"),
])
def test_a_faulty_camera_gives_an_incomplete_shoot_naming_it(make_daemon, fault: str, why: str) -> None:
    d, rig = make_daemon(5, faults={3: fault}, late_s=2.0,
                         timeouts=TimeoutsConfig(camera_open_s=2.0, frame_s=0.5, download_s=2.0, max_capture_spread_ms=200.0,
                                                 shot_s=10.0))
    r = d.shoot_and_wait(20)
    assert r.state is S.INCOMPLETE and r.status == "partial"
    assert list(r.missing) == ["SNT0003"] and why in r.missing["SNT0003"]
    shoot = load_shoot(r.shoot_dir)  # an honest partial shoot still validates
    bad = [c for c in shoot.manifest.cameras if c.status == "failed"]
    assert [(c.position, c.serial) for c in bad] == [(3, "SNT0003")] and why in bad[0].error
    assert "camera 3 (SNT0003)" in shoot.manifest.capture["note"]
    assert shoot.manifest.capture["missing"] == r.missing
    assert len(shoot.manifest.ok_cameras) == 4
    if fault in ("corrupt", "stale"):  # the frame reached the host: it is kept, outside images/
        kept = r.shoot_dir / "rejected" / "pos03_SNT0003.jpg"
        assert kept.is_file() and shoot.manifest.capture["rejected"] == {"SNT0003": "rejected/pos03_SNT0003.jpg"}
    if fault in ("drop", "late", "bug"):  # never downloaded: still on its card
        assert list(rig.camera_at(3).card.glob("*.jpg"))


def test_low_battery_and_settings_differences_are_recorded_not_fatal(make_daemon) -> None:
    d, rig = make_daemon(4, faults={2: "battery-low", 4: "settings"})
    health = {h.device: h for h in d.devices.health()}
    assert health["camera 2 (SNT0002)"].cause == "battery 5 %"
    r = d.shoot_and_wait(20)
    assert r.state is S.STORED
    cap = load_shoot(r.shoot_dir).manifest.capture
    assert cap["warnings"] == {"SNT0002": "battery 5 %"}
    assert cap["settings_differences"] == {"SNT0004": {"iso": [100, 800]}}
    assert ("apply_settings", "camera-SNT0004") in rig.camera_at(4).calls
    rig_json = d.rig()
    cam4 = next(c for c in rig_json["cameras"] if c["position"] == 4)
    assert cam4["settings_differences"] == {"iso": [100, 800]} and cam4["battery_pct"] == 80


def test_trigger_failure_keeps_software_cameras_and_names_the_trigger(make_daemon) -> None:
    d, _rig = make_daemon(4, software=(4,), trigger_fail="fire",
                         timeouts=TimeoutsConfig(camera_open_s=2.0, frame_s=0.3, download_s=2.0, shot_s=10.0))
    r = d.shoot_and_wait(20)
    assert r.state is S.INCOMPLETE and set(r.missing) == {"SNT0001", "SNT0002", "SNT0003"}
    cap = load_shoot(r.shoot_dir).manifest.capture
    assert cap["trigger"]["error"] == "fake trigger: no acknowledgement from box A"
    assert any(e.kind == "fault" for e in d.events.since(0))


def test_nothing_delivered_ends_failed_with_a_reason_and_is_not_presented(make_daemon) -> None:
    d, _rig = make_daemon(3, trigger_fail="fire", timeouts=TimeoutsConfig(camera_open_s=2.0, frame_s=0.3, shot_s=10.0))
    r = d.shoot_and_wait(20)
    assert r.state is S.FAILED and "no camera delivered a usable frame" in r.note
    assert r.shoot_dir == d.store.failed_dir / r.shot_id / "shoot"
    assert d.store.stored_ids() == []
    m = json.loads((r.shoot_dir / "manifest.json").read_text())
    assert m["status"] == "failed" and m["capture"]["state"] == "failed" and "no camera" in m["capture"]["note"]
    assert all(c["status"] == "failed" and c["error"] for c in m["cameras"])
    journal = json.loads((d.store.failed_dir / r.shot_id / "journal.json").read_text())
    assert journal["state"] == "failed"
    assert d.queue.jobs() == []


def test_all_cameras_missing_fails_before_firing(make_daemon) -> None:
    d, rig = make_daemon(2, faults={1: "missing", 2: "missing"})
    r = d.shoot_and_wait(20)
    assert r.state is S.FAILED and "no camera is usable" in r.note and rig.trigger.fired == []
    hist = json.loads((r.shoot_dir / "manifest.json").read_text())["capture"]["history"]
    assert [h["state"] for h in hist] == ["idle", "arming", "failed"]


def test_a_driver_bug_on_open_fails_that_camera_not_the_daemon(make_daemon, caplog) -> None:
    d, _rig = make_daemon(3, faults={2: "open-bug"})  # open() raises a RuntimeError: the daemon still starts
    assert d.started and d.devices.usable == ["SNT0001", "SNT0003"]
    bad = {h.device: h for h in d.devices.health(refresh=False)}["camera 2 (SNT0002)"]
    assert not bad.ok and bad.cause == "driver error: RuntimeError: libusb context lost"
    assert "Traceback" in caplog.text  # the bug is logged with its traceback, for the developer
    r = d.shoot_and_wait(20)
    assert r.state is S.INCOMPLETE and list(r.missing) == ["SNT0002"]
    assert "driver error: RuntimeError: libusb context lost" in r.missing["SNT0002"]


def test_a_driver_bug_on_a_status_poll_marks_that_camera(make_daemon) -> None:
    d, _rig = make_daemon(3, faults={3: "status-bug"})  # opens, then status() raises a KeyError
    health = {h.device: h for h in d.devices.health(refresh=True)}  # does not raise
    bad = health["camera 3 (SNT0003)"]
    assert not bad.ok and bad.cause == "driver error: KeyError: 'batterylevel'"
    assert all(h.ok for name, h in health.items() if name != "camera 3 (SNT0003)")
    cam = next(c for c in d.rig()["cameras"] if c["position"] == 3)
    assert "driver error: KeyError" in str(cam)


def test_second_shot_while_busy_is_refused(make_daemon) -> None:
    d, _rig = make_daemon(3, faults={2: "late"}, late_s=0.6,
                         timeouts=TimeoutsConfig(camera_open_s=2.0, frame_s=1.0, shot_s=10.0))
    first = d.shoot()
    with pytest.raises(DaemonBusy, match=f"busy: shot {first}"):
        d.shoot()
    assert d.wait(first, 20).state is S.STORED
    assert d.shoot_and_wait(20).stored


def test_abort_while_collecting(make_daemon) -> None:
    d, _rig = make_daemon(3, faults={2: "no-frame"}, timeouts=TimeoutsConfig(camera_open_s=2.0, frame_s=2.0, shot_s=30.0))
    sid = d.shoot()
    deadline = time.monotonic() + 5
    while d.status()["shot"] is None or d.status()["shot"]["state"] != "collecting":
        assert time.monotonic() < deadline
        time.sleep(0.01)
    time.sleep(0.2)
    assert d.abort()
    r = d.wait(sid, 10)
    assert r.state is S.ABORTED and r.shoot_dir.parent.parent == d.store.failed_dir
    m = json.loads((r.shoot_dir / "manifest.json").read_text())
    assert m["capture"]["state"] == "aborted" and sum(c["status"] == "ok" for c in m["cameras"]) == 2


def test_downloads_are_bounded_per_bus(make_daemon) -> None:
    d, rig = make_daemon(8, buses=1)
    active: dict[str, int] = {}
    peak: dict[str, int] = {}
    lock = threading.Lock()
    for cam in rig.cameras.values():
        orig = cam.download

        def slow(ref, orig=orig, bus=cam.bus):
            with lock:
                active[bus] = active.get(bus, 0) + 1
                peak[bus] = max(peak.get(bus, 0), active[bus])
            try:
                time.sleep(0.05)
                return orig(ref)
            finally:
                with lock:
                    active[bus] -= 1

        cam.download = slow
    r = d.shoot_and_wait(20)
    assert r.state is S.STORED
    assert peak == {"usb0": 2}  # max_downloads_per_bus = 2 of the fake rig


def test_hung_download_times_out_and_frees_the_bus(make_daemon) -> None:
    d, _rig = make_daemon(4, buses=1, faults={1: "hang"}, late_s=1.5,
                         timeouts=TimeoutsConfig(camera_open_s=2.0, frame_s=1.0, download_s=0.3, shot_s=10.0))
    r = d.shoot_and_wait(20)
    assert r.state is S.INCOMPLETE and "download did not finish within 0.3 s" in r.missing["SNT0001"]


def test_delete_after_download_only_deletes_stored_frames(make_daemon) -> None:
    d, rig = make_daemon(3, faults={2: "drop"}, delete_after_download=True)
    r = d.shoot_and_wait(20)
    assert r.state is S.INCOMPLETE
    deadline = time.monotonic() + 5
    while not (rig.camera_at(1).deleted and rig.camera_at(3).deleted) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rig.camera_at(1).deleted and rig.camera_at(3).deleted
    assert rig.camera_at(2).deleted == [] and list(rig.camera_at(2).card.glob("*.jpg"))


def test_camera_missing_from_the_calibration_is_rejected_honestly(make_daemon, tmp_path: Path) -> None:
    d, _rig = make_daemon(3)
    calib = d.config.calibration_dir
    text = (calib / "images.txt").read_text().splitlines()
    (calib / "images.txt").write_text("\n".join(ln for ln in text if "pos02_" not in ln) + "\n")
    d._calibration = load_calibration(calib)
    r = d.shoot_and_wait(20)
    assert r.state is S.INCOMPLETE and "not in the calibration" in r.missing["SNT0002"]
    assert "pos02_SNT0002.jpg" not in read_model(r.shoot_dir / "calibration").names()


def test_shot_result_timings(make_daemon) -> None:
    d, _rig = make_daemon(3)
    r = d.shoot_and_wait(20)
    for k in ("settings_s", "arm_s", "fire_s", "collect_s", "verify_s", "store_s", "total_s", "last_transfer_to_stored_s"):
        assert r.timings_s[k] >= 0, k


def test_a_refused_software_trigger_is_the_reason_given(make_daemon) -> None:
    from rig.errors import CameraError

    d, rig = make_daemon(3, software=(3,))

    def refuse() -> None:
        raise CameraError("SNT0003", "mirror up, cannot capture")

    rig.camera_at(3).software_trigger = refuse
    r = d.shoot_and_wait(20)
    assert r.state is S.INCOMPLETE and r.missing == {"SNT0003": "software trigger failed: mirror up, cannot capture"}


def test_a_rig_calibration_record_names_the_shoots_calibration(make_daemon) -> None:
    d, _rig = make_daemon(3)
    calib = d.config.calibration_dir
    record = {"calibration_id": "test-rig@0123456789ab", "rig_id": "test-rig", "reprojection_error_px": 0.31}
    (calib / "calibration.json").write_text(json.dumps(record))
    d._calibration = load_calibration(calib)
    r = d.shoot_and_wait(20)
    shoot = load_shoot(r.shoot_dir)  # checks calibration.json against the manifest's calibration.ref
    assert shoot.manifest.calibration_ref == "test-rig@0123456789ab"
    assert json.loads((r.shoot_dir / "calibration" / "calibration.json").read_text()) == record


def test_a_calibration_of_another_rig_refuses_shots(make_daemon) -> None:
    from capture.calibration import CalibrationMissing

    d, _rig = make_daemon(2, start=False)
    (d.config.calibration_dir / "calibration.json").write_text(json.dumps({"calibration_id": "x@1", "rig_id": "other"}))
    d.start()
    assert "is of rig 'other', this rig is 'test-rig'" in d.calibration_error
    with pytest.raises(CalibrationMissing, match="of rig 'other'"):
        d.shoot()
    assert d.status()["calibration_error"] == d.calibration_error
