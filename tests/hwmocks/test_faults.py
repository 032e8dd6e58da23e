"""Fault injection: parsing, and every camera fault as the capture daemon would see it through the Camera protocol."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from hwmocks.devices.faults import FAULT_KINDS, Fault, FaultError, apply_trigger_fault, parse_fault, parse_faults
from hwmocks.devices.replay import ReplayRig
from hwmocks.errors import MockError
from rig.cameras.worker import WorkerPool
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, CameraTimeout
from tests.exif import restamped
from tests.hwmocks.test_replay import FakeClock, make_shoot


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def shoot(tmp_path):
    return make_shoot(tmp_path / "shoot")


def make_rig(shoot, clock, **kw) -> ReplayRig:
    rig = ReplayRig(shoot[0], shoot[1], clock=clock, sleep=clock.sleep, **kw)
    return rig


def opened(rig: ReplayRig, pos: int):
    cam = rig.camera(pos)
    cam.open()
    cam.arm()
    return cam


def image_of(shoot, cam) -> bytes:
    return (shoot[0] / "images" / f"pos{cam.position:02d}_{cam.serial}.jpg").read_bytes()


# ---------------------------------------------------------------------------------------------- parsing
def test_parse_forms_and_round_trip() -> None:
    assert parse_fault("drop:37") == Fault("drop", "37")
    assert parse_fault(" late:37:12 ") == Fault("late", "37", "12") and parse_fault("late:37:12").late_s == 12.0
    assert parse_fault("late:SN4DA1C3").late_s == 30.0
    assert parse_fault("swapped-serial:5:SN00AA00").param == "SN00AA00"
    assert parse_fault("box-no-ack:box-A").is_trigger_fault and not parse_fault("drop:1").is_trigger_fault
    for text in ("corrupt:3:garble", "no-frame:SN1", "usb-reset:relay0", "late:37:0.5", "clock-skew:30:-0.8"):
        assert str(parse_fault(text)) == text
    assert parse_faults(["drop:1", Fault("missing", "2")]) == (Fault("drop", "1"), Fault("missing", "2"))


@pytest.mark.parametrize(
    ("text", "message"),
    [("explode:3", "unknown fault kind 'explode' \\(valid: missing, drop, late, no-frame"),
     ("drop", "must be KIND:TARGET"), ("drop: ", "needs a target"), ("late:3:soon", "delay in seconds"),
     ("late:3:-1", "delay in seconds"), ("drop:3:now", "takes no parameter"), ("corrupt:3:melt", "truncate, garble"),
     ("clock-skew:30", "offset in seconds"), ("clock-skew:30:soon", "offset in seconds"), ("clock-skew:30:nan", "offset"),
     ("bumped:40", "degrees the camera turned"), ("bumped:40:0", "degrees"), ("bumped:40:90", "degrees"),
     ("defocus:12:-3", "blur diameter"), ("overexpose:12:lots", "number of stops")],
)
def test_parse_errors_name_the_problem(text: str, message: str) -> None:
    with pytest.raises(FaultError, match=message) as err:
        parse_fault(text)
    assert isinstance(err.value, MockError) and isinstance(err.value, ValueError)


def test_every_kind_is_known() -> None:
    assert len(FAULT_KINDS) == 15
    for kind in FAULT_KINDS:
        assert Fault(kind, "1", "0.8" if kind in ("clock-skew", "bumped") else None).kind == kind
    assert parse_fault("defocus:12").defocus_px == 8.0 and parse_fault("overexpose:5:1.5").overexpose_stops == 1.5
    assert parse_fault("bumped:40:2").bumped_deg == 2.0


def test_image_faults_change_the_frames_and_clearing_restores_them(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    cam = rig.camera(2)
    clean = cam.image
    grey = lambda b: cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_GRAYSCALE).astype(np.float32)  # noqa: E731
    detail = lambda g: float(np.abs(g - cv2.GaussianBlur(g, (0, 0), 1.0)).mean())  # noqa: E731
    rig.inject("overexpose:2")
    assert grey(cam.image).mean() > grey(clean).mean() + 20
    rig.clear_faults(2)
    assert cam.image == clean
    rig.inject("defocus:2:12")
    assert detail(grey(cam.image)) < detail(grey(clean)) and cam.image != clean
    rig.clear_faults()
    assert cam.image == clean and rig.camera(1).image == rig.camera(1).clean_image


# ---------------------------------------------------------------------------------------------- camera faults
def test_missing_at_start_and_plugged_back(shoot, clock) -> None:
    rig = make_rig(shoot, clock, faults=["missing:2"])
    cam = rig.camera(2)
    with pytest.raises(CameraNotFound, match="not on any USB port"):
        cam.open()
    assert not cam.health().ok and cam.health().state == "missing"
    rig.on_release((1,), clock.ns)  # an absent camera takes no picture
    rig.clear_faults(2)
    cam.open()
    assert cam.list_frames() == []


def test_missing_injected_while_open(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    cam = opened(rig, 1)
    rig.inject("missing:SN000001")
    with pytest.raises(CameraDisconnected, match="absent"):
        cam.wait_frame(0.1)
    st = cam.status()
    assert not st.connected and "missing" in (st.error or "")


def test_drop_before_the_shot_disconnects_after_the_trigger(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    cam = opened(rig, 3)
    rig.inject("drop:3")
    rig.on_release((2,), clock.ns)
    with pytest.raises(CameraDisconnected, match="after the trigger"):
        cam.wait_frame(1.0)
    with pytest.raises(CameraNotFound):
        cam.open()  # unplugged until someone plugs it back
    rig.clear_faults("SN000003")
    cam.open()
    (ref,) = cam.list_frames()  # the picture was taken: it is on the card
    data = cam.download(ref).data
    assert data == restamped(image_of(shoot, cam), data)


def test_drop_mid_shot_after_the_frame_before_download(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    cam = opened(rig, 4)
    rig.on_release((3,), clock.ns)
    ref = cam.wait_frame(1.0)
    rig.inject("drop:4")  # the frame event arrived; the download has not started
    with pytest.raises(CameraDisconnected, match="before download"):
        cam.download(ref)


def test_drop_while_the_exposure_is_pending(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    cam = opened(rig, 5)
    rig.on_release((4,), clock.ns)
    clock.sleep(0.01)  # the shutter has not opened yet
    rig.inject("drop:5")
    with pytest.raises(CameraDisconnected):
        cam.wait_frame(1.0)
    assert clock.t - 1000.0 > 0.05  # it went away at the exposure, not at injection


def test_unplug_loses_the_event_and_re_enumerates_on_another_port(shoot, clock) -> None:
    rig = make_rig(shoot, clock, old_frames=2)
    cam = opened(rig, 3)
    port, path = cam.port, cam.port_path
    assert port in rig.present_ports() and port.startswith("usb:") and path.count("-") == 1
    old = cam.list_frames()
    assert [r.name for r in old] == ["IMG_0001.JPG", "IMG_0002.JPG"]  # an earlier session's files
    rig.inject("unplug:3:2.5")
    rig.on_release((2,), clock.ns)
    with pytest.raises(CameraDisconnected, match="unplugged from " + port):
        cam.wait_frame(1.0)  # the file is on the card; its event never reached the host
    assert port not in rig.present_ports()
    with pytest.raises(CameraNotFound):
        cam.open()
    clock.sleep(2.5)
    now = rig.present_ports()
    assert len(now) == len(rig) and port not in now  # back, on a new device number ...
    with pytest.raises(CameraDisconnected):
        cam.list_frames()  # ... and the host must open it again
    cam.open()
    assert cam.port in now and cam.port != port and cam.port_path != path and "unplug" not in cam.faults
    frames = cam.list_frames()
    (new,) = [r for r in frames if r not in old]
    assert new.capture_time > old[-1].capture_time + 3600  # today's frame, the old ones a day older
    data = cam.download(new).data
    assert data == restamped(image_of(shoot, cam), data)


def test_late_frame_arrives_after_the_deadline(shoot, clock) -> None:
    rig = make_rig(shoot, clock, faults=[Fault("late", "1", "2")])
    cam = opened(rig, 1)
    t0 = clock.t
    rig.on_release((0,), clock.ns)
    with pytest.raises(CameraTimeout):
        cam.wait_frame(1.0)  # the daemon's deadline
    ref = cam.wait_frame(5.0)
    exposed = cam.exposures[-1] - rig.to_epoch(t0)
    assert clock.t - t0 == pytest.approx(2.0 + exposed, abs=1e-6)
    assert 0.05 < exposed < 0.15  # exposed on time, delivered late
    assert ref.capture_time == pytest.approx(rig.to_epoch(clock.t), abs=1e-6)  # stamped when it reached the host


def test_late_injected_during_the_shot_delays_the_pending_frame(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    cam = opened(rig, 2)
    rig.on_release((1,), clock.ns)
    rig.inject("late:2:3")
    with pytest.raises(CameraTimeout):
        cam.wait_frame(1.0)
    assert cam.wait_frame(5.0).name == "IMG_0001.JPG"


def test_no_frame_never_delivers(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    cam = opened(rig, 6)
    rig.on_release((5,), clock.ns)
    rig.inject("no-frame:6")  # also cancels the exposure already in flight
    with pytest.raises(CameraTimeout):
        cam.wait_frame(1.0)
    cam.software_trigger()
    with pytest.raises(CameraTimeout):
        cam.wait_frame(1.0)
    assert cam.list_frames() == [] and cam.status().connected


@pytest.mark.parametrize("mode", ["truncate", "garble"])
def test_corrupt_downloads(shoot, clock, mode: str) -> None:
    rig = make_rig(shoot, clock)
    cam = opened(rig, 1)
    rig.inject(f"corrupt:1:{mode}")
    rig.on_release((0,), clock.ns)
    data = cam.download(cam.wait_frame(1.0)).data
    good = restamped(image_of(shoot, cam), data)
    assert data != good and data[:2] == b"\xff\xd8"
    if mode == "truncate":
        assert len(data) == len(good) // 2 and not data.endswith(b"\xff\xd9")
    else:
        assert len(data) == len(good)
        decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        original = cv2.imdecode(np.frombuffer(good, np.uint8), cv2.IMREAD_COLOR)
        assert decoded is None or not np.array_equal(decoded, original)


def test_swapped_serial(shoot, clock) -> None:
    rig = make_rig(shoot, clock, faults=["swapped-serial:2", "swapped-serial:3:SNBEEF00"])
    with pytest.raises(CameraNotFound, match="reports serial SN000003") as err:
        rig.camera(2).open()  # default: the next camera's serial, as with two swapped cables
    assert err.value.serial == "SN000002"
    with pytest.raises(CameraNotFound, match="reports serial SNBEEF00"):
        rig.camera(3).open()
    rig.clear_faults()
    rig.camera(2).open()


def test_card_full(shoot, clock) -> None:
    rig = make_rig(shoot, clock, free_shots=500)
    cam = opened(rig, 3)
    rig.inject("card-full:3")
    st = cam.status()
    assert st.free_shots == 0 and "card full" in (cam.health().cause or "")
    with pytest.raises(CameraError, match="refuses to capture"):
        cam.software_trigger()
    rig.on_release((2,), clock.ns)
    with pytest.raises(CameraTimeout):
        cam.wait_frame(1.0)  # the hardware trigger is refused too
    rig.clear_faults(3)
    assert cam.status().free_shots == 500


def test_battery_low(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    cam = opened(rig, 4)
    rig.inject("battery-low:SN000004")
    assert cam.status().battery_pct == 5
    h = cam.health()
    assert not h.ok and h.cause == "battery 5 %"
    rig.on_release((3,), clock.ns)
    assert cam.wait_frame(1.0)  # still shoots
    rig.clear_faults(4)
    assert cam.status().battery_pct == 100


def test_unknown_targets_and_trigger_faults_are_refused_clearly(shoot, clock) -> None:
    rig = make_rig(shoot, clock)
    with pytest.raises(FaultError, match=r"no camera '99' .*positions: 1, 2, 3, 4, 5, 6; serials: SN000001"):
        rig.inject("drop:99")
    with pytest.raises(FaultError, match="trigger fault"):
        rig.inject("box-no-ack:box-A")
    with pytest.raises(FaultError, match="unknown fault kind"):
        make_rig(shoot, clock, faults=["melt:1"])
    assert rig.faults == []
    rig.inject("battery-low:2")
    assert [str(f) for f in rig.faults] == ["battery-low:2"]


class RecordingTrigger:
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple]] = []

    def set_fault(self, name: str) -> None:
        self.calls.append(("set_fault", (name,)))

    def reset(self) -> None:
        self.calls.append(("reset", ()))


def test_trigger_faults_reach_the_trigger_simulators() -> None:
    box, relay = RecordingTrigger(), RecordingTrigger()
    triggers = {"box-A": box, "relay0": relay}
    apply_trigger_fault("box-no-ack:box-A", triggers)
    apply_trigger_fault(Fault("usb-reset", "relay0"), triggers)
    assert box.calls == [("set_fault", ("no-ack",))] and relay.calls == [("reset", ())]
    with pytest.raises(FaultError, match=r"no trigger device named 'box-Z' \(valid: box-A, relay0\)"):
        apply_trigger_fault("box-no-ack:box-Z", triggers)
    with pytest.raises(FaultError, match="camera fault"):
        apply_trigger_fault("drop:3", triggers)


def test_faults_injected_while_a_shot_runs_through_workers(tmp_path) -> None:
    """Real threads and time: workers wait for frames while the trigger thread fires and faults land."""
    before = threading.active_count()
    root, entries = make_shoot(tmp_path / "s", n=6)
    rig = ReplayRig(root, entries, shutter_lag_ms=60, shutter_jitter_ms=1, bus_mb_per_s=50)
    with WorkerPool(rig.cameras, keepalive_s=30) as pool:
        assert pool.open(5) == {}
        WorkerPool.gather(pool.call("arm"), 5)
        waits = pool.call("wait_frame", 1.0)
        rig.on_release(tuple(range(6)), time.monotonic_ns())
        rig.inject("drop:2")  # during the shutter lag
        rig.inject("no-frame:3")
        rig.inject("late:4:5")
        failures = WorkerPool.gather(waits, 5)
        assert set(failures) == {"SN000002", "SN000003", "SN000004"}
        assert isinstance(failures["SN000002"], CameraDisconnected)
        assert isinstance(failures["SN000003"], CameraTimeout) and isinstance(failures["SN000004"], CameraTimeout)
        health = {h.device: h for h in pool.health(5)}
        assert not health["camera 2 (SN000002)"].ok and health["camera 1 (SN000001)"].ok
    assert threading.active_count() == before
