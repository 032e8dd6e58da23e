"""Every injected fault of the mock rig (real trigger adapters over their simulators, replay cameras) ends in a
clear state and a complete, honest manifest — and a restarted daemon fetches an interrupted shot from the cards."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from capture.state import ShotState
from recon.shoot import load_shoot
from tests.capture.fakes import write_recorded_shoot
from tests.exif import restamped
from ui.wiring import build_daemon, mock_config

S = ShotState


def _config(recorded: Path, store: Path, **kw):
    cfg = mock_config(recorded, store, **kw)
    trigger = cfg.trigger.model_copy(update={"focus_lead_ms": 5.0})
    if trigger.esper is not None:  # the pty boxes answer from a thread: on 2 busy cores 50 ms is too tight a deadline
        trigger = trigger.model_copy(update={"esper": trigger.esper.model_copy(update={"ack_timeout_ms": 500.0})})
    return cfg.model_copy(update={
        "trigger": trigger,
        "timeouts": cfg.timeouts.model_copy(update={"frame_s": 1.0, "download_s": 5.0, "shot_s": 20.0,
                                                    "reconnect_s": 3.0}),
    })


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    return write_recorded_shoot(tmp_path_factory.mktemp("rec") / "shoot", 6)


def _shoot(recorded: Path, tmp_path: Path, faults: list[str], **kw):
    before = {t.name for t in threading.enumerate()}
    d = build_daemon(_config(recorded, tmp_path / "store", **kw), faults=faults, pipeline=lambda p, pr, **k: {})
    try:
        d.start()
        r = d.shoot_and_wait(30)
    finally:
        d.stop()
    leaked = {t.name for t in threading.enumerate()} - before
    assert not leaked, leaked
    return r


@pytest.mark.parametrize(("fault", "why"), [
    ("missing:3", "not on any USB port"),
    ("drop:3", "disconnected"),
    ("late:3:3", "no new frame within 1 s"),
    ("no-frame:3", "no new frame within 1 s"),
    ("corrupt:3", "truncated JPEG"),
    ("corrupt:3:garble", "corrupt JPEG"),
    ("swapped-serial:3", "reports serial SNR0004"),
    ("card-full:3", "card full"),
])
def test_camera_fault_gives_an_honest_partial_shoot(recorded: Path, tmp_path: Path, fault: str, why: str) -> None:
    r = _shoot(recorded, tmp_path, [fault])
    assert r.state is S.INCOMPLETE and list(r.missing) == ["SNR0003"] and why in r.missing["SNR0003"], r.missing
    shoot = load_shoot(r.shoot_dir)
    m = shoot.manifest
    assert m.status == "partial" and len(m.cameras) == 6 and len(m.ok_cameras) == 5
    (bad,) = [c for c in m.cameras if c.status == "failed"]
    assert (bad.position, bad.serial) == (3, "SNR0003") and why in bad.error
    assert m.capture["state"] == "incomplete" and "camera 3 (SNR0003)" in m.capture["note"]
    # the healthy cameras' frames are exactly the recorded ones, stamped with this exposure's EXIF time
    for c in m.ok_cameras:
        data = (r.shoot_dir / c.file).read_bytes()
        assert data == restamped((recorded / c.file).read_bytes(), data)


def test_battery_low_is_a_warning_and_the_shoot_complete(recorded: Path, tmp_path: Path) -> None:
    r = _shoot(recorded, tmp_path, ["battery-low:2"])
    assert r.state is S.STORED
    assert load_shoot(r.shoot_dir).manifest.capture["warnings"] == {"SNR0002": "battery 5 %"}


@pytest.mark.hwsim
@pytest.mark.parametrize("backend", ["gpiod", "esper", "usb"])
def test_every_trigger_backend_shoots(recorded: Path, tmp_path: Path, backend: str) -> None:
    r = _shoot(recorded, tmp_path, [], trigger_backend=backend)
    assert r.state is S.STORED, r.note
    trig = load_shoot(r.shoot_dir).manifest.capture["trigger"]
    assert trig["channels"] == [0, 1, 2, 3, 4, 5] and trig["error"] is None and trig["report"]["spread_ms"] < 50


@pytest.mark.hwsim
def test_trigger_box_not_acknowledging_fails_the_shot_clearly(recorded: Path, tmp_path: Path) -> None:
    r = _shoot(recorded, tmp_path, ["box-no-ack:A"], trigger_backend="esper")
    assert r.state is S.FAILED and "no camera delivered a usable frame" in r.note
    m = json.loads((r.shoot_dir / "manifest.json").read_text())
    assert m["status"] == "failed" and m["capture"]["trigger"]["error"]
    assert "box A" in m["capture"]["trigger"]["error"] or "A" in m["capture"]["trigger"]["error"]


@pytest.mark.hwsim
def test_usb_reset_at_the_fire_ends_in_a_clear_state(recorded: Path, tmp_path: Path) -> None:
    r = _shoot(recorded, tmp_path, ["usb-reset:usb"], trigger_backend="usb")
    if r.state is S.STORED:  # the adapter found the board again and fired
        assert load_shoot(r.shoot_dir).manifest.capture["trigger"]["error"] is None
    else:
        assert r.state is S.FAILED
        assert json.loads((r.shoot_dir / "manifest.json").read_text())["capture"]["trigger"]["error"]


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_restart_fetches_the_frames_from_the_replay_cards(recorded: Path, tmp_path: Path) -> None:
    class Crash(BaseException):
        pass

    def crash(name: str) -> None:
        if name == "frame-2":
            raise Crash(name)

    cfg = _config(recorded, tmp_path / "store")
    d = build_daemon(cfg, pipeline=lambda p, pr, **k: {}, checkpoint=crash)
    d.start()
    sid = d.shoot()
    d._shot_thread.join(20)
    d._shot = None
    d.stop()  # the process is gone; the camera bodies (and their cards) are not
    from capture.devices import RigDevices

    d2 = build_daemon(cfg, pipeline=lambda p, pr, **k: {})
    d2.devices.close()
    d2.devices = RigDevices(cfg, d.devices.trigger, d.devices.cameras)  # the same bodies, reconnected
    try:
        d2.start()
        (res,) = d2.resumed
        assert res.shot_id == sid and res.state is S.STORED, res.note
        m = load_shoot(res.shoot_dir).manifest
        assert len(m.ok_cameras) == 6 and "resuming" in [h["state"] for h in m.capture["history"]]
        for c in m.ok_cameras:
            data = (res.shoot_dir / c.file).read_bytes()
            assert data == restamped((recorded / c.file).read_bytes(), data)
    finally:
        d2.stop()


def test_a_usb_booth_with_x_contact_inputs_is_feedback_synced(recorded: Path, tmp_path: Path) -> None:
    from rig.config import FeedbackConfig

    cfg = _config(recorded, tmp_path / "store", trigger_backend="usb")
    lines = {e.trigger_channel: k for k, e in enumerate(cfg.cameras) if e.trigger_channel is not None}
    cfg = cfg.model_copy(update={"trigger": cfg.trigger.model_copy(update={"feedback": FeedbackConfig(lines=lines)})})
    d = build_daemon(cfg, pipeline=lambda p, pr, **k: {})
    try:
        d.start()
        r = d.shoot_and_wait(30)
    finally:
        d.stop()
    assert r.state is S.STORED, r.note
    m = load_shoot(r.shoot_dir).manifest
    assert {c.sync for c in m.cameras} == {"feedback"} and m.capture["verification"]["capture_spread_ms"] is not None
    assert m.capture["trigger"]["report"]["feedback_missing"] == []


def test_a_booth_on_stock_ch340_relay_boards_with_x_contact_inputs(recorded: Path, tmp_path: Path) -> None:
    from rig.config import Ch340RelayConfig, FeedbackConfig

    cfg = _config(recorded, tmp_path / "store", trigger_backend="usb")
    lines = {e.trigger_channel: k for k, e in enumerate(cfg.cameras) if e.trigger_channel is not None}
    trigger = cfg.trigger.model_copy(update={
        "backend": "ch340", "usb": None, "feedback": FeedbackConfig(lines=lines),
        "ch340": Ch340RelayConfig(ports=("/dev/ttyUSB0", "/dev/ttyUSB1"), channels_per_board=4)})
    d = build_daemon(cfg.model_copy(update={"trigger": trigger}), pipeline=lambda p, pr, **k: {})
    try:
        d.start()
        r = d.shoot_and_wait(30)
    finally:
        d.stop()
    assert r.state is S.STORED, r.note
    m = load_shoot(r.shoot_dir).manifest
    rep = m.capture["trigger"]["report"]
    assert {c.sync for c in m.cameras} == {"feedback"} and rep["backend"].startswith("ch340 relay boards")
    # 6 relays, 4 on the first board: its frames follow one another on the 9600 baud line
    assert rep["spread_ms"] == pytest.approx(3 * 40 / 9600 * 1000, abs=1.0)


def test_a_camera_unplugged_during_the_shot_is_re_bound_and_its_frame_fetched(recorded: Path, tmp_path: Path) -> None:
    """The hot-plug thread finds the body on its new port; the shot fetches the frame the host never heard of."""
    cfg = _config(recorded, tmp_path / "store")
    cfg = cfg.model_copy(update={"timeouts": cfg.timeouts.model_copy(update={"reconnect_s": 15.0})})
    before = {t.name for t in threading.enumerate()}
    d = build_daemon(cfg, faults=["unplug:3:1"], pipeline=lambda p, pr, **k: {})
    try:
        d.start()
        r = d.shoot_and_wait(30)
        history = d.events.since(0)
    finally:
        d.stop()
    assert not {t.name for t in threading.enumerate()} - before
    assert r.state is S.STORED, r.note
    m = load_shoot(r.shoot_dir).manifest
    rec = m.capture["reconnected"]["SNR0003"]
    assert rec["position"] == 3 and rec["port"] != rec["previous_port"] and rec["at"] > rec["offline_at"]
    assert set(m.capture["reconnected"]) == {"SNR0003"} and "dropped off USB" in m.capture["warnings"]["SNR0003"]
    (cam3,) = [c for c in m.cameras if c.position == 3]
    data = (r.shoot_dir / cam3.file).read_bytes()
    assert cam3.sync and data == restamped((recorded / cam3.file).read_bytes(), data)  # this shot's, not an old file
    links = [e.data.get("link") for e in history if e.kind == "camera" and e.data.get("serial") == "SNR0003"]
    assert links[:2] == ["offline", "reconnected"]


def test_a_camera_re_bound_between_shots_is_named_by_the_next_shot_only(recorded: Path, tmp_path: Path) -> None:
    d = build_daemon(_config(recorded, tmp_path / "store"), pipeline=lambda p, pr, **k: {})
    try:
        d.start()
        first = d.shoot_and_wait(30)
        assert first.state is S.STORED and load_shoot(first.shoot_dir).manifest.capture["reconnected"] == {}
        rig = d.devices.presence.__self__  # the replay rig whose simulated ports the hot-plug watch scans
        cam = rig.camera(2)
        old_port = cam.port
        rig.unplug(2, back_s=0.5)  # the booth is idle: pulled out and plugged back in on another port
        deadline = time.monotonic() + 20
        while d.devices.last_reconnection(cam.serial) is None:  # the watch polls every 0.5 s
            assert time.monotonic() < deadline, "camera 2 was not re-bound"
            time.sleep(0.05)
        second = d.shoot_and_wait(30)
        assert second.state is S.STORED, second.note
        rec = load_shoot(second.shoot_dir).manifest.capture["reconnected"]
        assert set(rec) == {cam.serial} and rec[cam.serial]["between_shots"] is True
        assert rec[cam.serial]["position"] == 2 and rec[cam.serial]["previous_port"] == old_port
        assert rec[cam.serial]["port"] == cam.port != old_port
        third = d.shoot_and_wait(30)
        assert load_shoot(third.shoot_dir).manifest.capture["reconnected"] == {}  # named once
    finally:
        d.stop()
