"""Small fakes for the capture tests: a card-backed camera, a trigger that "exposes" cameras, tiny rigs.

The camera implements :class:`rig.cameras.base.Camera` with a card held in a folder (so a second process
— the restarted daemon of the SIGKILL tests — sees the frames the first one left on the cards), and faults
settable per camera. The trigger implements :class:`rig.triggers.base.TriggerOutput` and calls
``on_release(channels, t_ns)`` like the hardware simulators do.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from hwmocks.devices.exif import stamp_exif
from recon.colmap_model import Camera as ColmapCamera
from recon.colmap_model import ColmapModel, Image, write_model
from recon.shoot import image_name
from rig.cameras.base import CameraSettings, CameraStatus, ClockReading, Frame, FrameRef
from rig.config import (
    ApiConfig,
    CameraEntry,
    CamerasConfig,
    GpiodConfig,
    PipelineConfig,
    RigConfig,
    TimeoutsConfig,
    TriggerConfig,
)
from rig.errors import CameraError, CameraNotFound, CameraTimeout, TriggerError
from rig.health import DeviceHealth
from rig.triggers.base import FireReport

W, H = 64, 48
SETTINGS = CameraSettings(iso=100, aperture="8", shutter="1/125", capture_target="card", image_format="jpeg")


def tiny_jpeg(seed: int, w: int = W, h: int = H) -> bytes:
    img = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return buf.tobytes()


class CardCamera:
    """A camera whose card is ``card_dir/<serial>/`` (JPEG + ``.json`` capture time). Faults: see ``fault``.

    ``fault`` is one of None, ``"missing"`` (open fails), ``"no-frame"`` (never delivers), ``"late"``
    (delivers after ``late_s``), ``"drop"`` (download fails), ``"corrupt"`` (truncated JPEG), ``"swapped"``
    (reports another serial), ``"card-full"``, ``"battery-low"``, ``"settings"`` (starts with ISO 800 and
    ignores apply_settings), ``"stale"`` (its frame's EXIF says it was exposed 10 s early), ``"hang"`` (download blocks
    ``late_s``), ``"bug"`` (download raises a ValueError, as a driver bug would), ``"open-bug"`` (open
    raises a RuntimeError), ``"status-bug"`` (status raises a KeyError once the camera has been opened and
    asked once).

    Its frames carry EXIF ``DateTimeOriginal`` + ``SubSecTimeOriginal`` of the exposure in ``clock`` + ``clock_offset_s``
    (the body's clock), and :meth:`sync_clock` reads that offset back.
    """

    def __init__(self, serial: str, bus: str, card_dir: Path, *, fault: str | None = None, late_s: float = 3.0,
                 size: tuple[int, int] = (W, H), clock: Callable[[], float] = time.time, clock_offset_s: float = 0.0) -> None:
        self.serial = serial
        self.bus = bus
        self.card = Path(card_dir) / serial
        self.card.mkdir(parents=True, exist_ok=True)
        self.fault = fault
        self.late_s = late_s
        self.size = size
        self.clock = clock
        self.clock_offset_s = clock_offset_s
        self.settings = replace(SETTINGS, iso=800) if fault == "settings" else SETTINGS
        self.opened = False
        self._cond = threading.Condition()
        self._new: list[FrameRef] = []
        self.calls: list[tuple[str, str]] = []  # (method, thread name)
        self.deleted: list[str] = []
        self.shots = 0
        self.status_calls = 0

    def _note(self, what: str) -> None:
        self.calls.append((what, threading.current_thread().name))

    def open(self) -> None:
        self._note("open")
        if self.fault == "missing":
            raise CameraNotFound(self.serial, "not found")
        if self.fault == "open-bug":
            raise RuntimeError("libusb context lost")
        self.opened = True

    def status(self) -> CameraStatus:
        self._note("status")
        self.status_calls += 1
        if self.fault == "status-bug" and self.status_calls > 1:
            raise KeyError("batterylevel")
        serial = "SWAPPED1" if self.fault == "swapped" else self.serial
        return CameraStatus(serial, self.opened, battery_pct=5 if self.fault == "battery-low" else 80,
                            free_shots=0 if self.fault == "card-full" else 500, settings=self.settings)

    def read_settings(self) -> CameraSettings:
        return self.settings

    def apply_settings(self, settings: CameraSettings) -> None:
        self._note("apply_settings")
        if self.fault != "settings":
            self.settings = settings

    def arm(self) -> None:
        self._note("arm")
        with self._cond:
            self._new.clear()

    def expose(self, t: float | None = None) -> FrameRef | None:
        """Take a picture now (what the shutter does when the trigger line fires)."""
        if self.fault in ("no-frame", "missing", "card-full"):
            return None
        t = self.clock() if t is None else t
        if self.fault == "stale":
            t -= 10.0
        self.shots += 1
        name = f"IMG_{int(t * 1e6)}_{self.shots:04d}.jpg"
        seed = int(t * 1000) % (2**31) + sum(map(ord, self.serial))
        cam_t = t + self.clock_offset_s
        whole = int(cam_t // 1)
        data = stamp_exif(tiny_jpeg(seed, *self.size), dt.datetime.fromtimestamp(whole), f"{int((cam_t - whole) * 100):02d}")
        # a camera's card is not half-written when the host's process dies: write, then rename
        meta = json.dumps({"capture_time": t}).encode()
        for target, payload in ((self.card / name, data), (self.card / (name + ".json"), meta)):
            tmp = target.with_name(target.name + ".part")
            tmp.write_bytes(payload)
            os.replace(tmp, target)
        ref = FrameRef(self.serial, str(self.card), name, t)

        def announce() -> None:
            with self._cond:
                self._new.append(ref)
                self._cond.notify_all()

        if self.fault == "late":
            threading.Timer(self.late_s, announce).start()
        else:
            announce()
        return ref

    def sync_clock(self) -> ClockReading:
        self._note("sync_clock")
        return ClockReading(self.clock_offset_s, 0.01, True, "fake")

    def software_trigger(self) -> None:
        self._note("software_trigger")
        self.expose()

    def wait_frame(self, timeout_s: float) -> FrameRef:
        self._note("wait_frame")
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self._new:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CameraTimeout(self.serial, f"no frame within {timeout_s:g} s")
                self._cond.wait(left)
            return self._new.pop(0)

    def download(self, ref: FrameRef) -> Frame:
        self._note("download")
        if self.fault == "drop":
            raise CameraError(self.serial, "disconnected")
        if self.fault == "bug":
            raise ValueError("frame table index out of range")
        if self.fault == "hang":
            time.sleep(self.late_s)
        data = (Path(ref.folder) / ref.name).read_bytes()
        if self.fault == "corrupt":
            data = data[: len(data) // 2]
        return Frame(ref, data)

    def delete(self, ref: FrameRef) -> None:
        self._note("delete")
        for p in (self.card / ref.name, self.card / (ref.name + ".json")):
            p.unlink(missing_ok=True)
        self.deleted.append(ref.name)

    def list_frames(self) -> list[FrameRef]:
        self._note("list_frames")
        out = []
        for meta in sorted(self.card.glob("*.jpg.json")):
            t = json.loads(meta.read_text())["capture_time"]
            out.append(FrameRef(self.serial, str(self.card), meta.name[:-5], t))
        return out

    def keepalive(self) -> None:
        pass

    def health(self) -> DeviceHealth:
        return DeviceHealth(f"camera {self.serial}", self.opened, "ready" if self.opened else "closed")

    def close(self) -> None:
        self._note("close")
        self.opened = False


class ExposingTrigger:
    """A trigger output whose fire "exposes" every camera on the fired channels (after ``lag_s``)."""

    name = "fake-trigger"

    def __init__(self, on_release: Callable[[tuple[int, ...], int], None] | None = None, *, fail: str | None = None) -> None:
        self.on_release = on_release
        self.fail = fail
        self.fired: list[tuple[int, ...]] = []
        self.focused: list[tuple[tuple[int, ...], bool]] = []
        self.opened = False
        self.channels: tuple[int, ...] = ()

    def open(self) -> None:
        if self.fail == "open":
            raise TriggerError("fake trigger: box not found")
        self.opened = True

    def focus(self, channels: Sequence[int], on: bool) -> None:
        self.focused.append((tuple(channels), on))

    def fire(self, channels: Sequence[int], *, pulse_ms: float, delays_ms: Mapping[int, float] | None = None) -> FireReport:
        if self.fail == "fire":
            raise TriggerError("fake trigger: no acknowledgement from box A")
        t = time.monotonic_ns()
        chans = tuple(channels)
        self.fired.append(chans)
        if self.on_release is not None:
            self.on_release(chans, t)
        return FireReport(chans, {c: t + 1000 * i for i, c in enumerate(chans)}, {c: t + int(pulse_ms * 1e6) for c in chans})

    def health(self) -> DeviceHealth:
        return DeviceHealth("trigger fake", self.opened, "ready" if self.opened else "closed")

    def close(self) -> None:
        self.opened = False


def rig_config(tmp: Path, n: int = 6, *, software: Sequence[int] = (), rig_id: str = "test-rig", buses: int = 2,
               timeouts: TimeoutsConfig | None = None, delete_after_download: bool = False,
               calibration: bool = True, size: tuple[int, int] = (W, H), api: ApiConfig | None = None,
               pipeline_config: PipelineConfig | None = None) -> RigConfig:
    """A rig of ``n`` cameras (positions 1..n, serials SNT0001..), channels = position - 1, calibration in tmp."""
    entries = tuple(
        CameraEntry(serial=f"SNT{p:04d}", position=p, bus=f"usb{p % buses}", trigger_channel=None if p in software else p - 1)
        for p in range(1, n + 1)
    )
    lines = {e.trigger_channel: 100 + e.trigger_channel for e in entries if e.trigger_channel is not None}
    calib_dir = tmp / "calibration"
    if calibration:
        write_calibration(calib_dir, entries, size)
    return RigConfig(
        rig_id=rig_id,
        store_dir=tmp / "store",
        calibration_dir=calib_dir,
        cameras=entries,
        trigger=TriggerConfig(backend="gpiod", simulated=True, pulse_ms=5.0, focus_lead_ms=1.0,
                              gpiod=GpiodConfig(release_lines=lines, focus_lines={c: 200 + c for c in lines})),
        camera_backend=CamerasConfig(backend="replay", settings=SETTINGS, max_downloads_per_bus=2, keepalive_s=30.0,
                                     delete_after_download=delete_after_download),
        timeouts=timeouts or TimeoutsConfig(camera_open_s=2.0, frame_s=1.0, download_s=2.0, max_capture_spread_ms=200.0,
                                            shot_s=10.0),
        api=api or ApiConfig(),
        pipeline=pipeline_config or PipelineConfig(),
    )


def write_calibration(directory: Path, entries: Sequence[CameraEntry], size: tuple[int, int] = (W, H)) -> None:
    cams, ims = {}, {}
    for e in entries:
        cams[e.position] = ColmapCamera(e.position, "PINHOLE", size[0], size[1], np.array([60.0, 60.0, size[0] / 2, size[1] / 2]))
        ims[e.position] = Image(e.position, np.array([1.0, 0, 0, 0]), np.array([0.0, 0, 1000.0 + e.position]), e.position,
                                image_name(e.position, e.serial))
    write_model(directory, ColmapModel(cams, ims), ext=".txt")


class FakeRig:
    """Cameras on cards under ``card_dir`` plus an exposing trigger wired channel -> camera."""

    def __init__(self, config: RigConfig, card_dir: Path, *, faults: Mapping[int, str] | None = None,
                 trigger_fail: str | None = None, late_s: float = 3.0) -> None:
        faults = dict(faults or {})
        self.config = config
        self.cameras = {
            e.serial: CardCamera(e.serial, e.bus, card_dir, fault=faults.get(e.position), late_s=late_s) for e in config.cameras
        }
        self._by_channel = {e.trigger_channel: e.serial for e in config.cameras if e.trigger_channel is not None}
        self.trigger = ExposingTrigger(self.on_release, fail=trigger_fail)

    def on_release(self, channels: tuple[int, ...], t_ns: int) -> None:
        for c in channels:
            s = self._by_channel.get(c)
            if s is not None:
                self.cameras[s].expose()

    def camera_at(self, position: int) -> CardCamera:
        return self.cameras[self.config.camera_by_position(position).serial]


def write_recorded_shoot(directory: Path, n: int = 6, *, size: tuple[int, int] = (W, H), seed: int = 0,
                         rig_id: str = "recorded-rig") -> Path:
    """A small recorded shoot (recon.shoot layout) of ``n`` cameras with noise JPEGs; passes load_shoot."""
    import datetime as dt

    from recon.shoot import ShootWriter

    entries = [CameraEntry(serial=f"SNR{p:04d}", position=p, bus="usb0", trigger_channel=p - 1) for p in range(1, n + 1)]
    w = ShootWriter(directory, shoot_id=f"recorded-{seed}", rig_id=rig_id, calibration_ref="test:calib",
                    trigger_time=dt.datetime(2026, 1, 1, 9, 0, tzinfo=dt.UTC))
    calib = directory / "_calib"
    write_calibration(calib, entries, size)
    from recon.colmap_model import read_model

    w.write_calibration(read_model(calib))
    for e in entries:
        w.add_image(position=e.position, serial=e.serial, data=tiny_jpeg(seed * 1000 + e.position, *size))
    w.finish()
    import shutil

    shutil.rmtree(calib)
    return directory
