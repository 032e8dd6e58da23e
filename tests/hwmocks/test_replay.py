"""Replay cameras: triggering, shutter lag, card state, settings, the shared-bus transfer model, no threads."""

from __future__ import annotations

import threading
import time
from collections import namedtuple
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from hwmocks.devices.replay import DEFAULT_SETTINGS, ReplayRig, SimulatedBus
from hwmocks.errors import MockError
from recon.shoot import ShootWriter
from rig.cameras.base import Camera, CameraSettings
from rig.cameras.worker import WorkerPool
from rig.errors import CameraDisconnected, CameraError, CameraTimeout, CameraUnsupported
from tests.exif import restamped

Entry = namedtuple("Entry", "serial position bus trigger_channel")


class FakeClock:
    """Monotonic seconds that only move when someone sleeps (single-threaded simulations)."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t
        self._lock = threading.Lock()

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        with self._lock:
            self.t += max(0.0, dt)

    @property
    def ns(self) -> int:
        return round(self.t * 1e9)


def jpeg(seed: int, size: int = 64) -> bytes:
    img = (np.random.default_rng(seed).random((size, size, 3)) * 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


def make_shoot(root: Path, n: int = 6, *, failed: tuple[int, ...] = (), size: int = 64) -> tuple[Path, list[Entry]]:
    """A shoot of ``n`` cameras (positions 1..n, two buses, channel = position - 1); ``failed`` positions have no image."""
    writer = ShootWriter(root, shoot_id="replay-test", rig_id="test-rig", calibration_ref="none")
    entries = []
    for pos in range(1, n + 1):
        serial = f"SN{pos:06X}"
        entries.append(Entry(serial, pos, f"usb{pos % 2}", pos - 1))
        if pos in failed:
            writer.add_failed(position=pos, serial=serial, error="no frame")
        else:
            writer.add_image(position=pos, serial=serial, data=jpeg(pos, size))
    writer.finish()
    return root, entries


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def shoot(tmp_path: Path) -> tuple[Path, list[Entry]]:
    return make_shoot(tmp_path / "shoot")


def rig_on(shoot, clock: FakeClock, **kw) -> ReplayRig:
    root, entries = shoot
    return ReplayRig(root, entries, clock=clock, sleep=clock.sleep, **kw)


def test_cameras_implement_the_protocol_and_take_tuples_or_entries(shoot, clock) -> None:
    root, entries = shoot
    rig = ReplayRig(root, [tuple(e) for e in entries], clock=clock, sleep=clock.sleep)
    assert len(rig) == 6 and all(isinstance(c, Camera) for c in rig)
    assert rig.camera(3) is rig.camera("3") is rig.camera("SN000003")
    assert rig.camera(3).bus == "usb1" and rig.camera(4).trigger_channel == 3


def test_trigger_delivers_the_shoots_jpeg_after_the_shutter_lag(shoot, clock) -> None:
    rig = rig_on(shoot, clock)
    cams = rig.cameras
    for c in cams:
        c.open()
        c.arm()
    t0 = clock.t
    rig.on_release((0, 1, 2), clock.ns)  # positions 1-3 only
    refs = {}
    for c in cams[:3]:
        refs[c.serial] = c.wait_frame(1.0)
        lag = c.exposures[-1] - rig.to_epoch(t0)
        assert 0.06 < lag < 0.14
        data = c.download(refs[c.serial]).data
        assert data == restamped((shoot[0] / "images" / f"pos{c.position:02d}_{c.serial}.jpg").read_bytes(), data)
    assert clock.t - t0 == pytest.approx(max(r.capture_time for r in refs.values()) - rig.to_epoch(t0), abs=0.05)
    for c in cams[3:]:
        with pytest.raises(CameraTimeout):
            c.wait_frame(0.5)


def test_shutter_lag_distribution_is_seeded_normal(tmp_path, clock) -> None:
    shoot = make_shoot(tmp_path / "s", n=66)
    lags = []
    rig = rig_on(shoot, clock, free_shots=100)
    for c in rig:
        c.open()
    for _ in range(20):
        t0 = clock.t
        rig.on_release(tuple(range(66)), clock.ns)
        for c in rig:
            c.wait_frame(1.0)
            lags.append((c.exposures[-1] - rig.to_epoch(t0)) * 1000)
        clock.sleep(1.0)
    lags = np.array(lags)
    assert lags.size == 1320
    assert lags.mean() == pytest.approx(97.0, abs=0.8)  # standard error 0.19 ms
    assert lags.std() == pytest.approx(7.0, abs=0.6)
    assert (lags >= 0).all()
    # the same seed replays the same lags; another seed does not
    def first_lags(seed: int) -> list[float]:
        c2 = FakeClock()
        r = ReplayRig(shoot[0], shoot[1], clock=c2, sleep=c2.sleep, seed=seed)
        for c in r:
            c.open()
        r.on_release(tuple(range(66)), c2.ns)
        for c in r:
            c.wait_frame(1.0)
        return [c.exposures[-1] - r.to_epoch(1000.0) for c in r]
    assert first_lags(0) == pytest.approx(first_lags(0), abs=1e-9)
    assert first_lags(0) != pytest.approx(first_lags(1), abs=1e-6)


def test_software_trigger_and_arm_drains_stale_events(shoot, clock) -> None:
    root, entries = shoot
    entries = [entries[0]._replace(trigger_channel=None), *entries[1:]]
    rig = ReplayRig(root, entries, clock=clock, sleep=clock.sleep)
    cam = rig.camera(1)
    cam.open()
    rig.on_release((0,), clock.ns)  # channel 0 is no longer wired to it
    with pytest.raises(CameraTimeout):
        cam.wait_frame(0.3)
    cam.software_trigger()
    clock.sleep(0.5)  # the frame arrives; nobody asks
    cam.arm()
    with pytest.raises(CameraTimeout):
        cam.wait_frame(0.3)  # drained: not this shot's
    assert len(cam.list_frames()) == 1  # but it is still on the card
    cam.software_trigger()
    assert cam.wait_frame(1.0).name == "IMG_0002.JPG"


def test_card_battery_and_a_restarted_daemon(shoot, clock) -> None:
    rig = rig_on(shoot, clock, battery_pct=50.0, battery_drain_pct=1.0, free_shots=10)
    cam = rig.camera(2)
    cam.open()
    for _ in range(3):
        cam.arm()
        rig.on_release((1,), clock.ns)
        cam.wait_frame(1.0)
    st = cam.status()
    assert st.battery_pct == 47 and st.free_shots == 7
    first = cam.list_frames()
    assert [r.name for r in first] == ["IMG_0001.JPG", "IMG_0002.JPG", "IMG_0003.JPG"]
    cam.download(first[0])
    cam.delete(first[0])
    assert cam.status().free_shots == 8
    with pytest.raises(CameraError, match="no such file"):
        cam.delete(first[0])
    cam.close()  # the daemon dies ...
    with pytest.raises(CameraDisconnected):
        cam.list_frames()
    cam.open()  # ... and the next one finds the frames it had not fetched
    assert [r.name for r in cam.list_frames()] == ["IMG_0002.JPG", "IMG_0003.JPG"]
    assert cam.download(cam.list_frames()[0]).data[:2] == b"\xff\xd8"


def test_settings_start_different_and_can_be_applied(shoot, clock) -> None:
    odd = CameraSettings(iso=400, aperture="5.6", shutter="1/60", capture_target="card", image_format="raw")
    rig = rig_on(shoot, clock, camera_settings={"SN000004": odd, 5: odd})
    for c in rig:
        c.open()
    differing = {c.serial for c in rig if c.read_settings().differences(DEFAULT_SETTINGS)}
    assert differing == {"SN000004", "SN000005"}
    cam = rig.camera(4)
    cam.apply_settings(DEFAULT_SETTINGS)
    assert cam.read_settings() == DEFAULT_SETTINGS and cam.settings_pushes == 1
    cam.apply_settings(DEFAULT_SETTINGS)
    assert cam.settings_pushes == 1  # nothing differed
    with pytest.raises(CameraUnsupported, match="'tape'"):
        cam.apply_settings(CameraSettings(100, "8", "1/125", "tape", "jpeg"))


def test_ram_capture_target_frames_leave_the_camera_once_downloaded(shoot, clock) -> None:
    ram = CameraSettings(iso=100, aperture="8", shutter="1/125", capture_target="ram", image_format="jpeg")
    rig = rig_on(shoot, clock, settings=ram)
    cam = rig.camera(1)
    cam.open()
    rig.on_release((0,), clock.ns)
    ref = cam.wait_frame(1.0)
    free = cam.status().free_shots
    cam.download(ref)
    assert cam.list_frames() == [] and cam.status().free_shots == free + 1


def test_a_camera_that_failed_in_the_shoot_never_delivers(tmp_path, clock) -> None:
    rig = rig_on(make_shoot(tmp_path / "s", failed=(3,)), clock)
    cam = rig.camera(3)
    cam.open()
    rig.on_release((2,), clock.ns)
    with pytest.raises(CameraTimeout):
        cam.wait_frame(1.0)
    assert cam.status().connected and cam.list_frames() == []


def test_health_labels_and_protocol_errors(shoot, clock) -> None:
    rig = rig_on(shoot, clock)
    cam = rig.camera(6)
    h = cam.health()
    assert h.device == "camera 6 (SN000006)" and not h.ok and h.state == "missing"
    with pytest.raises(CameraDisconnected, match="not open"):
        cam.arm()
    cam.open()
    assert cam.health().ok and cam.health().details["battery_pct"] == 100
    cam.keepalive()
    assert cam.keepalives == 1


def test_construction_errors_are_clear(shoot, tmp_path) -> None:
    root, entries = shoot
    with pytest.raises(MockError, match="duplicate camera serial"):
        ReplayRig(root, [entries[0], entries[0]._replace(position=9)])
    with pytest.raises(MockError, match="shutter lag"):
        ReplayRig(root, entries, shutter_lag_ms=-1)
    with pytest.raises(MockError, match="cannot read"):
        ReplayRig(tmp_path / "nothing", entries)
    with pytest.raises(MockError, match="bandwidth"):
        SimulatedBus("usb0", mb_per_s=0)


# ---------------------------------------------------------------------------------------------- the bus model
def test_bus_transfer_time_on_a_fake_clock(clock) -> None:
    bus = SimulatedBus("usb0", mb_per_s=18.0, clock=clock, sleep=clock.sleep)
    took = bus.transfer(9_000_000)
    assert took == pytest.approx(0.5) and clock.t == pytest.approx(1000.5)
    assert bus.transfer(0) == 0.0 and bus.transfers_total == 2 and bus.bytes_total == 9_000_000


def test_two_concurrent_downloads_on_one_bus_take_twice_as_long(tmp_path) -> None:
    """Real threads, small real times: 0.5 MB/s per bus, ~40 KB frames (≈ 80 ms alone)."""
    root, entries = make_shoot(tmp_path / "s", n=4, size=160)
    rig = ReplayRig(root, entries, bus_mb_per_s=0.5, shutter_lag_ms=5, shutter_jitter_ms=0)
    cams = {c.position: c for c in rig}
    for c in rig:
        c.open()
    rig.on_release((0, 1, 2, 3), time.monotonic_ns())
    refs = {p: c.wait_frame(2.0) for p, c in cams.items()}
    size = len(cams[2].download(refs[2]).data)

    def timed(cam, ref) -> float:
        t0 = time.monotonic()
        cam.download(ref)
        return time.monotonic() - t0

    alone = min(timed(cams[2], refs[2]) for _ in range(2))
    assert alone == pytest.approx(size / 0.5e6, rel=0.25)
    with ThreadPoolExecutor(2) as pool:  # positions 2 and 4 share bus usb0
        shared = list(pool.map(timed, [cams[2], cams[4]], [refs[2], refs[4]]))
        separate = list(pool.map(timed, [cams[2], cams[3]], [refs[2], refs[3]]))  # usb0 and usb1
    sizes = [len(cams[p].download(refs[p]).data) for p in (2, 4)]
    expected_shared = sum(sizes) / 0.5e6  # both finish when the bus has moved both frames
    assert max(shared) == pytest.approx(expected_shared, rel=0.25)
    assert 1.6 < max(shared) / alone < 2.6
    assert max(separate) / alone < 1.4
    assert rig.bus("usb0").peak_concurrency == 2


def test_processor_sharing_is_exact_for_unequal_transfers() -> None:
    """A 1 MB and a 3 MB transfer at 1 MB/s start together: 2 s and 4 s (the small one leaves at 2 s)."""
    bus = SimulatedBus("x", mb_per_s=10.0)  # real time, scaled: 0.1 MB and 0.3 MB → 0.02 s and 0.04 s
    with ThreadPoolExecutor(2) as pool:
        small, big = pool.map(bus.transfer, [100_000, 300_000])
    assert small == pytest.approx(0.02, abs=0.012) and big == pytest.approx(0.04, abs=0.015)
    assert big > small


# ---------------------------------------------------------------------------------------------- workers, threads
def test_a_shot_through_a_worker_pool_leaks_no_threads(tmp_path) -> None:
    before = threading.active_count()
    root, entries = make_shoot(tmp_path / "s", n=8)
    rig = ReplayRig(root, entries, shutter_lag_ms=20, shutter_jitter_ms=2, bus_mb_per_s=50)
    assert threading.active_count() == before  # the simulation itself runs no threads
    with WorkerPool(rig.cameras, keepalive_s=30) as pool:
        assert pool.open(5) == {}
        assert WorkerPool.gather(pool.call("arm"), 5) == {}
        waits = pool.call("wait_frame", 2.0)
        trigger = threading.Thread(target=rig.on_release, args=(tuple(range(8)), time.monotonic_ns()))
        trigger.start()  # the trigger simulator's thread
        trigger.join()
        assert WorkerPool.gather(waits, 5) == {}
        frames = {s: pool[s].download(f.result()).result(5) for s, f in waits.items()}
    assert all(f.data[:2] == b"\xff\xd8" for f in frames.values())
    assert threading.active_count() == before


def test_rig_config_entries_are_accepted(shoot, clock) -> None:
    from rig.config import CameraEntry

    root, entries = shoot
    cfg = [CameraEntry(serial=e.serial, position=e.position, bus=e.bus, trigger_channel=e.trigger_channel) for e in entries]
    rig = ReplayRig(root, cfg, clock=clock, sleep=clock.sleep)
    cam = rig.camera(6)
    cam.open()
    rig.on_release((5,), clock.ns)
    assert cam.wait_frame(1.0).serial == "SN000006" and cam.bus == "usb0"


# ---------------------------------------------------------------------------------------------- events, EXIF, clocks
def test_frame_events_arrive_over_seconds_in_bus_order_while_the_exposures_coincide(tmp_path, clock) -> None:
    shoot = make_shoot(tmp_path / "s", n=8)  # 4 cameras on each of usb0 / usb1
    rig = rig_on(shoot, clock, shutter_jitter_ms=0.5, processing_s=0.3, processing_jitter_s=0.02, event_slot_s=0.8)
    for c in rig:
        c.open()
        c.arm()
    t0 = rig.to_epoch(clock.t)
    rig.on_release(tuple(range(8)), clock.ns)
    arrived = {c.serial: c.wait_frame(10.0).capture_time for c in rig}  # stamped when each event reached the host
    exposed = {c.serial: c.exposures[-1] for c in rig}
    assert max(exposed.values()) - min(exposed.values()) < 0.01  # the shutters opened together ...
    assert max(arrived.values()) - t0 > 2.4  # ... the events took seconds: 4 per bus, 0.8 s each
    for bus in ("usb0", "usb1"):
        times = sorted(arrived[c.serial] for c in rig if c.bus == bus)
        assert np.diff(times) == pytest.approx([0.8, 0.8, 0.8], abs=1e-6)  # one after another on the bus
        assert times[0] - t0 == pytest.approx(0.097 + 0.3, abs=0.08)  # the first right once its file was written


def test_the_default_event_slot_is_the_frame_at_the_bus_rate(tmp_path, clock) -> None:
    shoot = make_shoot(tmp_path / "s", n=4, size=300)
    rig = rig_on(shoot, clock, bus_mb_per_s=1.0, shutter_jitter_ms=0.0)
    for c in rig:
        c.open()
    rig.on_release((0, 2), clock.ns)  # positions 1 and 3 share usb1
    a, b = rig.camera(1).wait_frame(5.0), rig.camera(3).wait_frame(5.0)
    first = min((a, rig.camera(1)), (b, rig.camera(3)), key=lambda x: x[0].capture_time)
    assert abs(b.capture_time - a.capture_time) == pytest.approx(len(first[1].image) / 1e6, abs=1e-5)


def test_exif_is_stamped_in_each_bodys_own_clock_in_10_ms_steps(tmp_path, clock) -> None:
    from rig.cameras.exif import exif_time

    shoot = make_shoot(tmp_path / "s", n=6)
    rig = rig_on(shoot, clock, clock_offset_max_s=30.0, clock_drift_ppm=50.0)
    offsets = []
    for c in rig:
        c.open()
    clock.sleep(3600.0)  # an hour later the drift shows
    rig.on_release(tuple(range(6)), clock.ns)
    for c in rig:
        data = c.download(c.wait_frame(1.0)).data
        t = exif_time(data)
        assert t is not None and len(t.subsec) == 2
        body = c.camera_time(c.exposures[-1])
        assert t.epoch <= body < t.epoch + 0.01 + 1e-6  # truncated to 10 ms, as DSLRs write it
        offsets.append(t.epoch - c.exposures[-1])
    assert np.ptp(offsets) > 1.0 and max(abs(o) for o in offsets) < 30.0 + 3600 * 150e-6  # each body its own clock
    # after the clocks are set (at arm), each reading corrects its body's EXIF to the true exposure
    readings = {c.serial: c.sync_clock() for c in rig}
    assert all(r is not None and r.was_set for r in readings.values())
    clock.sleep(0.3)
    rig.on_release(tuple(range(6)), clock.ns)
    for c in rig:
        t = exif_time(c.download(c.wait_frame(1.0)).data)
        r = readings[c.serial]
        assert t is not None and r is not None
        assert abs(t.epoch - r.offset_s - c.exposures[-1]) <= r.uncertainty_s + t.resolution_s


def test_clock_skew_fault_shows_in_the_read_back_and_in_exif(shoot, clock) -> None:
    from rig.cameras.exif import exif_time

    rig = rig_on(shoot, clock, faults=["clock-skew:3:-40"])
    cam = rig.camera(3)
    cam.open()
    r = cam.sync_clock()
    assert r is not None and not r.was_set and abs(r.offset_s + 40.0) <= r.uncertainty_s  # it ignored the new time
    rig.on_release((2,), clock.ns)
    t = exif_time(cam.download(cam.wait_frame(1.0)).data)
    assert t is not None and abs(t.epoch - r.offset_s - cam.exposures[-1]) <= r.uncertainty_s + 0.01
    rig.inject("clock-skew:3:5")  # the clock jumps after the arm: its EXIF is 45 s off what the reading says
    rig.on_release((2,), clock.ns)
    t = exif_time(cam.download(cam.wait_frame(1.0)).data)
    assert t is not None and t.epoch - r.offset_s - cam.exposures[-1] == pytest.approx(45.0, abs=0.51)


def test_bodies_close_their_x_contacts_when_they_expose(tmp_path) -> None:
    from hwmocks.devices.fake_gpiod import FakeGpiod
    from rig.config import GpiodConfig
    from rig.triggers.gpio import GpiodTrigger

    root, entries = make_shoot(tmp_path / "s", n=4)
    cfg = GpiodConfig(release_lines={c: 2 * c for c in range(4)}, feedback_chip="/dev/gpiochip1",
                      feedback_lines={c: c for c in range(4)})
    rig = ReplayRig(root, entries, shutter_lag_ms=30.0, shutter_jitter_ms=0.0, body_lag_ms={2: 55.0},
                    faults=["no-frame:4"])
    fake = FakeGpiod.for_config(cfg, on_release=rig.on_release, feedback="camera")
    rig.on_exposure = fake.close_contact
    trig = GpiodTrigger(cfg, gpiod_module=fake, feedback_timeout_ms=200)
    report = trig.fire(range(4), pulse_ms=5)
    for c in rig:
        if c.position != 4:  # the X-contact edge is the body's own exposure, exactly
            assert abs(report.feedback_ns[c.trigger_channel] / 1e9 - (c.exposures[-1] - rig.to_epoch(0.0))) < 1e-6
    lag = {c: (report.feedback_ns[c] - report.asserted_ns[c]) / 1e6 for c in report.feedback_ns}
    assert lag[1] - lag[0] == pytest.approx(25.0, abs=1.0) and report.feedback_missing == (3,)  # no-frame: never exposed
    trig.close()


def test_booth_settings_take_the_bodys_choices_and_refuse_what_it_lacks(shoot, clock) -> None:
    from dataclasses import replace

    rig = rig_on(shoot, clock, no_mirror_lockup=[2])
    booth = replace(DEFAULT_SETTINGS, white_balance="5500 k", picture_style="neutral", focus_mode="MF",
                    drive_mode="Single", image_quality="Large Fine", mirror_lockup=True)
    cam = rig.camera(1)
    cam.open()
    cam.apply_settings(booth)
    have = cam.read_settings()
    assert (have.white_balance, have.picture_style, have.focus_mode, have.mirror_lockup) == (
        "5500K", "Neutral", "Manual", True)  # the body's own spelling
    assert booth.differences(have) == {}
    old = rig.camera(2)
    old.open()
    with pytest.raises(CameraUnsupported) as err:
        old.apply_settings(replace(booth, white_balance="12000K", picture_style="Fine Detail"))
    assert set(err.value.unsupported) == {"white_balance", "picture_style", "mirror_lockup"}
    assert "no mirror lock-up" in str(err.value) and "2500-10000 K" in str(err.value)
    assert old.read_settings().focus_mode == "Manual"  # what the body has was applied


def test_raw_and_full_size_frames_at_bus_rates(shoot, clock) -> None:
    from dataclasses import replace

    from recon.imagefile import image_size

    rig = rig_on(shoot, clock, frame_scale=3, bus_mb_per_s=30.0)
    cam = rig.camera(1)
    cam.open()
    cam.apply_settings(replace(DEFAULT_SETTINGS, image_format="raw+jpeg"))
    cam.arm()
    t0 = clock.t
    cam.trigger_at(t0)
    first, second = cam.wait_frame(2.0), cam.wait_frame(2.0)
    assert (first.name, second.name) == ("IMG_0001.DNG", "IMG_0001.JPG")  # the RAW, then the JPEG: two events
    raw, jpg = cam.download(first), cam.download(second)
    assert raw.mime == "image/x-adobe-dng" and raw.data[:4] == b"II*\x00" and len(raw.data) > 2 * (3 * 64) ** 2
    assert jpg.data[:2] == b"\xff\xd8"
    path = shoot[0] / "full.jpg"
    path.write_bytes(jpg.data)
    assert image_size(path) == (3 * 64, 3 * 64)  # the full frame, a whole multiple of the recorded one
    bus = rig.bus(cam.bus)
    assert bus.bytes_total == len(raw.data) + len(jpg.data)
