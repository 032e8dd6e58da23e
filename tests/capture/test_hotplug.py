"""Hot-plug and binding by serial in RigDevices (capture.hotplug), on replay bodies with simulated USB ports.

The checks are driven by hand (``check_presence(rig.present_ports())``: the polling path, one scan at a time)
on a fake clock; the thread that does the same every ``hotplug_poll_s`` runs in test_replay_rig's unplug shot.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from capture.devices import RigDevices
from capture.hotplug import CameraWatch
from hwmocks.devices.replay import ReplayRig
from rig.cameras.ports import PortMap
from tests.capture.fakes import ExposingTrigger, write_recorded_shoot
from tests.hwmocks.test_replay import FakeClock
from ui.wiring import mock_config


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    return write_recorded_shoot(tmp_path_factory.mktemp("rec") / "shoot", 4)


def until(cond, what: str, timeout_s: float = 10.0) -> None:
    """Wait for a worker thread to have done something (a deadline against hangs, not a timing check)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


def make(recorded: Path, tmp_path: Path, *, open_s: float = 10.0, cls=ReplayRig):
    cfg = mock_config(recorded, tmp_path / "store")
    cfg = cfg.model_copy(update={
        "camera_backend": cfg.camera_backend.model_copy(update={"hotplug_poll_s": 0.0}),  # checks by hand
        "timeouts": cfg.timeouts.model_copy(update={"camera_open_s": open_s}),
    })
    clock = FakeClock()
    rig = cls(recorded, cfg.cameras, clock=clock, sleep=clock.sleep)
    events: list[dict] = []
    dev = RigDevices(cfg, ExposingTrigger(rig.on_release), {c.serial: c for c in rig}, presence=rig.present_ports,
                     port_map=PortMap(tmp_path / "camera-ports.json"))
    dev.listeners.append(lambda kind, data: events.append({"kind": kind, **data}))
    return dev, rig, clock, events


def state(dev: RigDevices, serial: str) -> tuple[str, str | None]:
    (h,) = [h for h in dev.health(refresh=False) if h.details.get("serial") == serial]
    return h.state, h.cause


def test_unplugged_between_shots_offline_then_re_bound_by_serial(recorded: Path, tmp_path: Path) -> None:
    dev, rig, clock, events = make(recorded, tmp_path)
    try:
        assert all(h.ok for h in dev.open())
        cam = rig.camera(2)
        old_port, old_path = cam.port, cam.port_path
        assert PortMap(tmp_path / "camera-ports.json").get(cam.serial).port == old_port  # persisted at open
        rig.unplug(2, back_s=2.0)
        dev.check_presence(rig.present_ports())
        st, cause = state(dev, cam.serial)
        assert st == "offline" and f"unplugged from {old_port}" in cause and cam.serial not in dev.usable
        assert events[-1]["link"] == "offline" and events[-1]["position"] == 2
        dev.check_presence(rig.present_ports())  # still away: nothing to re-bind it to
        clock.sleep(2.0)
        dev.check_presence(rig.present_ports())  # back on a new port: opened again by serial
        until(lambda: cam.serial in dev.usable, "camera 2 re-bound")
        rec = dev.last_reconnection(cam.serial)
        assert rec["port"] == cam.port != old_port and rec["previous_port"] == old_port
        assert rec["port_path"] == cam.port_path != old_path and rec["at"]
        assert state(dev, cam.serial)[0] == "ready" and events[-1]["link"] == "reconnected"
        assert PortMap(tmp_path / "camera-ports.json").get(cam.serial).port == cam.port
        assert next(r["reconnections"] for r in dev.rig_json(refresh=False)["cameras"] if r["position"] == 2) == [rec]
    finally:
        dev.close()


def test_a_call_failing_under_an_old_binding_does_not_unbind_the_new_one(recorded: Path, tmp_path: Path) -> None:
    dev, rig, clock, _ = make(recorded, tmp_path)
    try:
        dev.open()
        serial = rig.camera(1).serial
        gen = dev.generation(serial)
        rig.unplug(1, back_s=1.0)
        dev.mark_offline(serial, "unplugged (seen by a shot)", generation=gen)
        clock.sleep(1.0)
        dev.check_presence(rig.present_ports())
        until(lambda: serial in dev.usable, "camera 1 re-bound")
        back = threading.Event()
        dev.mark_offline(serial, "late news of the old session", generation=gen, on_back=back.set)
        assert back.is_set() and serial in dev.usable  # re-bound since: told at once, still online
    finally:
        dev.close()


class SlowRig(ReplayRig):
    """Camera 3 takes until ``release`` is set to open (a body busy writing its card, a slow hub)."""

    release = threading.Event()

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        cam = self.camera(3)
        inner = cam.open

        def slow_open() -> None:
            assert self.release.wait(20)
            inner()

        cam.open = slow_open


def test_a_camera_that_misses_its_open_deadline_is_online_when_it_opens(recorded: Path, tmp_path: Path) -> None:
    SlowRig.release.clear()
    dev, rig, _clock, _ = make(recorded, tmp_path, open_s=0.3, cls=SlowRig)
    try:
        health = dev.open()
        slow = rig.camera(3).serial
        assert [h.ok for h in health[1:]] == [True, True, False, True]  # the others' time is their own
        st, cause = state(dev, slow)
        assert st == "timeout" and "did not open within 0.3 s (still trying)" in cause
        SlowRig.release.set()
        until(lambda: slow in dev.usable, "the slow camera online")
        assert state(dev, slow)[0] == "ready" and dev.last_reconnection(slow) is None  # a first bind, not a re-bind
    finally:
        SlowRig.release.set()
        dev.close()


def test_a_missing_camera_is_opened_when_it_is_plugged_in(recorded: Path, tmp_path: Path) -> None:
    dev, rig, _clock, _ = make(recorded, tmp_path)
    rig.inject("missing:4")
    try:
        dev.open()
        serial = rig.camera(4).serial
        assert state(dev, serial)[0] == "missing"
        dev.check_presence(rig.present_ports())
        rig.clear_faults(4)  # plugged in
        dev.check_presence(rig.present_ports())
        until(lambda: serial in dev.usable, "camera 4 opened")
    finally:
        dev.close()


def test_the_watch_thread_polls_and_stops(recorded: Path, tmp_path: Path) -> None:
    calls: list[set[str] | None] = []

    class Devices:
        def check_presence(self, present):
            calls.append(present)

    def scan() -> set[str]:
        if len(calls) == 1:
            raise OSError("usb scan failed")  # a failed scan marks nobody offline
        return {"usb:001,002"}

    watch = CameraWatch(Devices(), scan, poll_s=0.01).start()
    until(lambda: len(calls) >= 3, "three polls")
    watch.stop()
    assert calls[0] == {"usb:001,002"} and calls[1] is None and watch.checks >= 3
    assert not watch._thread.is_alive()


def test_card_frames_are_matched_by_name_and_time_in_the_cameras_clock() -> None:
    from types import SimpleNamespace

    from capture.shot import Shot
    from rig.cameras.base import FrameRef

    frames = [FrameRef("S", "/d", "IMG_0007.JPG", 1000.0), FrameRef("S", "/d", "IMG_0042.JPG", 5003.0),
              FrameRef("S", "/d", "IMG_0043.JPG", 5004.0)]
    shot = Shot.__new__(Shot)
    shot.devices = SimpleNamespace(cameras={"S": SimpleNamespace(list_frames=lambda: frames)})
    cam: dict = {"clock": {"offset_s": 3.2, "uncertainty_s": 0.5}}
    shot.staging = SimpleNamespace(journal={"cameras": {"S": cam}})

    def pick(name: str | None) -> str | None:
        cam["ref"] = None if name is None else {"folder": "/d", "name": name}
        got = shot._card_job("S", 5000.0, 5.0)()  # triggered at host 5000 s: 5003.2 s in this camera's clock
        return None if got is None else got.name

    assert pick("IMG_0043.JPG") == "IMG_0043.JPG"  # the file the event named, at a time that fits
    assert pick("IMG_0007.JPG") == "IMG_0042.JPG"  # that name on the card is an old file (a renumbered card)
    assert pick(None) == "IMG_0042.JPG"  # no event reached the host: the first file of the shot window
    cam["clock"] = {"offset_s": 4000.0, "uncertainty_s": 0.5}
    assert pick(None) is None  # nothing in the window of a clock that far off
    cam["clock"] = None
    assert pick("IMG_0007.JPG") == "IMG_0007.JPG"  # a clock never read: the name is all there is


def test_a_lost_session_on_a_present_port_is_re_bound_from_the_status_poll(recorded: Path, tmp_path: Path,
                                                                          monkeypatch) -> None:
    import capture.devices

    dev, rig, _clock, _ = make(recorded, tmp_path)
    try:
        dev.open()
        cam = rig.camera(2)
        port = cam.port
        cam.close()  # the session dies (a USB reset), the body stays on its port
        dev.statuses()  # the health poll sees it
        st, cause = state(dev, cam.serial)
        assert st == "offline" and "lost its connection" in cause
        dev.check_presence(rig.present_ports())  # no port appeared, and it was tried a moment ago: not yet
        assert cam.serial not in dev.usable and not dev._opening
        monkeypatch.setattr(capture.devices, "RETRY_OFFLINE_S", 0.0)  # its retry spacing has passed
        dev.check_presence(rig.present_ports())
        until(lambda: cam.serial in dev.usable, "camera 2 re-bound")
        assert dev.last_reconnection(cam.serial)["port"] == port == cam.port
    finally:
        dev.close()
