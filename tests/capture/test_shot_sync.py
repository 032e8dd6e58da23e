"""Sync levels through the whole daemon: replay bodies whose X-contacts close on a simulated GPIO chip read by the real
gpiod adapter, their frame events queued on their USB bus over seconds, their EXIF in their own clocks."""

from __future__ import annotations

import datetime as dt
import re
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest

from capture.daemon import Daemon
from capture.devices import RigDevices
from capture.events import EventBus
from capture.queue import PipelineQueue
from capture.state import ShotState
from capture.store import ShootStore
from hwmocks.devices.fake_gpiod import FakeGpiod
from hwmocks.devices.replay import ReplayRig
from recon.colmap_model import read_model
from recon.shoot import ShootWriter, load_shoot
from rig.config import GpiodConfig, TimeoutsConfig
from rig.triggers.factory import build_trigger
from tests.capture.fakes import rig_config, tiny_jpeg

S = ShotState


def _recorded(tmp: Path, cfg: Any) -> Path:
    w = ShootWriter(tmp / "recorded", shoot_id="rec", rig_id=cfg.rig_id, calibration_ref="test")
    w.write_calibration(read_model(cfg.calibration_dir))
    for e in cfg.cameras:
        w.add_image(position=e.position, serial=e.serial, data=tiny_jpeg(e.position))
    w.finish()
    return tmp / "recorded"


@pytest.fixture
def booth(tmp_path: Path) -> Iterator[Callable[..., tuple[Daemon, ReplayRig]]]:
    made: list[Daemon] = []
    before = {t.name for t in threading.enumerate()}

    def make(n: int = 4, *, feedback: bool = True, frame_s: float = 2.0, body_lag_ms: Mapping[int, float] | None = None,
             faults: Sequence[str] = (), checkpoint: Callable[[str], None] | None = None,
             **replay: Any) -> tuple[Daemon, ReplayRig]:
        cfg = rig_config(tmp_path, n, buses=1, timeouts=TimeoutsConfig(
            camera_open_s=2.0, frame_s=frame_s, download_s=5.0, max_capture_spread_ms=20.0, clock_tolerance_s=2.0, shot_s=30.0))
        gpiod = GpiodConfig(release_lines=dict(cfg.trigger.gpiod.release_lines), focus_lines=dict(cfg.trigger.gpiod.focus_lines),
                            feedback_chip="/dev/gpiochip1", feedback_lines={c: c for c in cfg.trigger.gpiod.release_lines}
                            if feedback else {}, feedback_timeout_ms=400.0)
        cfg = cfg.model_copy(update={"trigger": cfg.trigger.model_copy(update={"gpiod": gpiod})})
        rig = ReplayRig(_recorded(tmp_path, cfg), cfg.cameras, shutter_lag_ms=90.0, shutter_jitter_ms=0.2,
                        body_lag_ms=body_lag_ms, faults=faults, **replay)
        fake = FakeGpiod.for_config(gpiod, on_release=rig.on_release, feedback="camera")
        rig.on_exposure = fake.close_contact
        devices = RigDevices(cfg, build_trigger(cfg.trigger, transport=fake), {c.serial: c for c in rig.cameras})
        store = ShootStore(cfg.store_dir)
        events = EventBus()
        queue = PipelineQueue(store.queue_path, lambda d, p, **kw: {}, events=events)
        d = Daemon(cfg, devices, store, queue, events, checkpoint=checkpoint)
        made.append(d)
        d.start()
        return d, rig

    yield make
    for d in made:
        d.stop()
    leaked = {t.name for t in threading.enumerate()} - before
    assert not leaked, leaked


def _arrivals(manifest: Any) -> list[float]:
    return sorted(dt.datetime.fromisoformat(c.timestamp).timestamp() for c in manifest.ok_cameras)


def test_events_over_3_s_with_feedback_within_2_ms_pass(booth) -> None:
    d, rig = booth(4, frame_s=6.0, processing_s=0.1, event_slot_s=1.05)
    r = d.shoot_and_wait(30)
    assert r.state is S.STORED, r.note
    m = load_shoot(r.shoot_dir).manifest
    arrived = _arrivals(m)
    assert arrived[-1] - arrived[0] > 3.0  # the host got the frames over seconds, one after another on the bus
    assert {c.sync for c in m.ok_cameras} == {"feedback"} and len(m.ok_cameras) == 4
    ver = m.capture["verification"]
    assert ver["sync"] == {"feedback": 4, "exif": 0, "unverified": 0} and ver["capture_spread_ms"] < 2.0
    for c in m.ok_cameras:  # the manifest's exposure time is the body's X-contact, not the arrival
        truth = rig.camera(c.position).exposures[-1]
        assert abs(dt.datetime.fromisoformat(c.exposure_time).timestamp() - truth) < 0.002


def test_a_camera_whose_feedback_shows_40_ms_late_is_rejected_in_one_line(booth) -> None:
    d, _ = booth(5, body_lag_ms={3: 130.0})  # the others expose 90 ms after the release
    r = d.shoot_and_wait(30)
    assert r.state is S.INCOMPLETE and list(r.missing) == ["SNT0003"]
    why = r.missing["SNT0003"]
    assert re.match(r"its X-contact closed \+(39|40)\.\d ms from the other cameras' median \(spread limit 20 ms\)", why), why
    assert "\n" not in why and "rejected/pos03_SNT0003.jpg" in why  # the frame is kept, out of the shoot
    m = load_shoot(r.shoot_dir).manifest
    assert m.capture["verification"]["capture_spread_ms"] < 2.0 and len(m.ok_cameras) == 4


def test_an_exif_only_rig_passes_the_coarse_window_and_is_marked_exif(booth) -> None:
    d, rig = booth(4, feedback=False, clock_offset_max_s=30.0, clock_drift_ppm=20.0)
    r = d.shoot_and_wait(30)
    assert r.state is S.STORED, r.note
    m = load_shoot(r.shoot_dir).manifest
    assert {c.sync for c in m.ok_cameras} == {"exif"}
    assert m.capture["verification"]["capture_spread_ms"] is None  # no sync claim without feedback
    for c in m.ok_cameras:  # clocks 30 s apart, set at arm: the EXIF time corrected to the second
        sync = m.capture["sync"][c.serial]
        assert sync["clock"]["was_set"] and "read back at arm" in sync["how"]
        truth = rig.camera(c.position).exposures[-1]
        assert abs(dt.datetime.fromisoformat(c.exposure_time).timestamp() - truth) <= sync["clock"]["uncertainty_s"] + 0.01


def test_clock_skew_is_corrected_by_the_offset_read_at_arm_and_a_jump_after_it_is_named(booth) -> None:
    holder: dict[str, ReplayRig] = {}

    def at(name: str) -> None:
        if name == "armed":  # camera 2's clock jumps 8 s after its offset was read
            holder["rig"].inject("clock-skew:2:8")

    d, rig = booth(4, feedback=False, faults=["clock-skew:3:-40"], checkpoint=at)
    holder["rig"] = rig
    r = d.shoot_and_wait(30)
    assert r.state is S.INCOMPLETE and list(r.missing) == ["SNT0002"]
    why = r.missing["SNT0002"]
    assert "EXIF exposure time" in why and "s after the trigger, past the 2 s frame window" in why and "\n" not in why
    m = load_shoot(r.shoot_dir).manifest
    skewed = next(c for c in m.ok_cameras if c.position == 3)
    assert skewed.sync == "exif"  # 40 s off and ignoring the new time, but its read-back offset corrects it
    assert "its clock did not take the host's time (it reads -" in m.capture["warnings"]["SNT0003"]
    assert abs(m.capture["sync"]["SNT0003"]["clock"]["offset_s"] + 40.0) <= 0.5
