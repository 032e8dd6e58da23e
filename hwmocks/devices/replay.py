"""Replay cameras: a simulated rig that serves a recorded shoot through the :class:`~rig.cameras.base.Camera` protocol.

:class:`ReplayRig` builds one :class:`ReplayCamera` per rig entry from a shoot folder (:mod:`recon.shoot`
layout). Hand :meth:`ReplayRig.on_release` to a trigger simulator: every camera wired to a fired channel
"exposes" after its shutter lag — the body's own mean lag (``shutter_lag_ms`` + a seeded normal of sd
``body_lag_spread_ms`` drawn once per body) plus a per-shot normal of sd ``shutter_jitter_ms``, never negative.
At that instant its X-contact closes (:attr:`ReplayRig.on_exposure` ``(channel, t_ns)``, wired to the feedback
input of a simulated GPIO chip: :meth:`hwmocks.devices.fake_gpiod.FakeGpiod.close_contact`).
:meth:`~ReplayCamera.software_trigger` does the same for cameras without a trigger channel. A camera whose
shoot record failed (or that the shoot lacks) fires but never delivers, as it did when recorded.

What reaches the host, as from a real body:

* **The frame event** (FILE_ADDED, :meth:`~ReplayCamera.wait_frame`): the body first writes the file
  (``processing_s`` ± ``processing_jitter_s`` after the exposure), then its event is served by its USB bus,
  which serves its cameras' events one after another in the order their files are ready, each holding the bus
  for ``event_slot_s`` (default: the frame's bytes at ``bus_mb_per_s``: the host serves the bodies of a bus one
  at a time at USB 2.0 rates). So on 66 cameras over a few buses the events arrive over seconds, in bus
  order; the event's ``capture_time`` is its arrival time (epoch seconds), as the real adapter stamps it.
* **The JPEG**: that serial's JPEG in the shoot, with EXIF ``DateTimeOriginal`` + ``SubSecTimeOriginal``
  (10 ms steps, truncated) of the exposure in the *body's own clock* (:mod:`hwmocks.devices.exif`).
* **The body's clock**: off the host's by a seeded uniform offset of up to ``clock_offset_max_s`` and drifting
  by a seeded normal of sd ``clock_drift_ppm``. :meth:`~ReplayCamera.sync_clock` sets it the way a PTP
  ``DateTime`` does — to the whole second the host sends, so a set clock runs up to 1 s behind — and reads it
  back in whole seconds. The fault ``clock-skew:CAM:SECONDS`` puts the clock SECONDS off and makes the body
  ignore being set (as libgphoto2's virtual camera ignores it): the read-back offset shows it.
* **The card's file time** (:meth:`~ReplayCamera.list_frames`): the exposure in the body's clock, whole seconds.
* **Its USB port**: each body is enumerated on a port of its bus (``port`` ``usb:BBB,DDD``, ``port_path``
  ``B-1.K``; :meth:`ReplayRig.present_ports` is what an autodetect would list). The fault ``unplug:CAM[:S]``
  pulls its cable during the shot — its frame is on the card, the host never gets the event — and plugs it
  into another port ``S`` s later (default 3): a new device number and port path, the card as it was; the host
  must re-open it by serial (until then every call fails as disconnected). ``old_frames`` leaves that many
  files of an earlier session on every card (a day older, in the body's clock).

State that persists like on a real body: settings (a camera may start with settings that differ from the
rig's), battery (drains ``battery_drain_pct`` per shot), free shots, the card (frames stay until deleted, so
a restarted daemon finds an interrupted shot's frames with :meth:`~ReplayCamera.list_frames`) and the
connection. A body keeps shooting while no host is connected (the trigger line does not need USB), but
only a connected host gets the FILE_ADDED.

Downloads go through a :class:`SimulatedBus` per bus name (processor sharing: concurrent transfers on a bus
split its bandwidth equally, ``bus_mb_per_s`` MB/s with MB = 10^6 bytes), so 66 cameras on 4 USB buses take
as long to empty as the real ones. Faults (:mod:`hwmocks.devices.faults`) are applied at construction or at
run time with :meth:`ReplayRig.inject`.

Time: ``clock`` (seconds, monotonic; ``on_release``'s ``t_ns`` is ``clock() * 1e9``, i.e.
``time.monotonic_ns()`` by default) and ``sleep`` are injectable. With the real ``time.sleep``, waits are
condition waits that wake on triggers; with an injected ``sleep`` the simulation calls it for the whole wait,
which suits single-threaded tests on a fake clock. No threads are created: exposures and transfers are
computed from the clock when a camera is asked.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hwmocks.devices.exif import stamp_exif
from hwmocks.devices.faults import CAMERA_FAULTS, IMAGE_FAULTS, Fault, FaultError, parse_faults
from hwmocks.devices.frames import dng_from_bgr, full_size_jpeg
from hwmocks.devices.optics import bump_rotation, defocus_jpeg, overexpose_jpeg, rotate_view_jpeg
from hwmocks.errors import MockError
from recon.shoot import MANIFEST_NAME, parse_manifest
from rig.cameras.base import (
    OPTIONAL_SETTINGS,
    CameraSettings,
    CameraStatus,
    ClockReading,
    Frame,
    FrameRef,
    camera_health,
    clock_reading,
    same_setting,
)
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, CameraTimeout, CameraUnsupported
from rig.health import DeviceHealth

__all__ = ["DEFAULT_SETTINGS", "ReplayCamera", "ReplayRig", "SimulatedBus"]

log = logging.getLogger(__name__)

MB = 1_000_000
#: what a replay body offers for the booth settings (a Canon EOS's choices, as libgphoto2 names them); a colour
#: temperature may be 2500-10000 K in 100 K steps; mirror lock-up every body has unless the rig says otherwise
BODY_CHOICES: dict[str, tuple[str, ...]] = {
    "white_balance": ("Auto", "Daylight", "Shadow", "Cloudy", "Tungsten", "Fluorescent", "Flash", "Manual"),
    "picture_style": ("Auto", "Standard", "Portrait", "Landscape", "Neutral", "Faithful", "Monochrome"),
    "focus_mode": ("One Shot", "AI Focus", "AI Servo", "Manual"),
    "drive_mode": ("Single", "Continuous", "Single Silent", "Timer 10 sec", "Timer 2 sec"),
    "image_quality": ("Large Fine", "Large Normal", "Medium Fine", "Medium Normal", "Small Fine", "Small Normal"),
}
KELVIN_RANGE = (2500, 10000, 100)
DEFAULT_SETTINGS = CameraSettings(iso=100, aperture="8", shutter="1/125", capture_target="card", image_format="jpeg",
                                  white_balance="Auto", picture_style="Standard", focus_mode="One Shot",
                                  drive_mode="Single", image_quality="Large Fine", mirror_lockup=False)
CARD_FOLDER = "/store_00020001/DCIM/100CANON"
_CAPTURE_TARGETS = ("card", "ram")
_IMAGE_FORMATS = ("jpeg", "raw", "raw+jpeg")


def _wait(cond: threading.Condition, seconds: float, sleep: Callable[[float], None]) -> None:
    """Wait up to ``seconds`` holding ``cond`` on return: a condition wait for real time, else ``sleep``."""
    if seconds <= 0:
        return
    if sleep is time.sleep:
        cond.wait(seconds)
        return
    cond.release()
    try:
        sleep(seconds)
    finally:
        cond.acquire()


# ---------------------------------------------------------------------------------------------- the bus
class SimulatedBus:
    """A shared transfer link: ``n`` concurrent transfers each get ``mb_per_s / n`` (processor sharing).

    :meth:`transfer` blocks the calling thread for as long as its bytes take given everything else on the
    bus at the same time, computed exactly from the clock at every arrival and departure.
    """

    def __init__(self, name: str, *, mb_per_s: float = 18.0, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not mb_per_s > 0:
            raise MockError(f"bus {name}: bandwidth must be > 0 MB/s, got {mb_per_s!r}")
        self.name = name
        self.rate = float(mb_per_s) * MB  # bytes per second
        self._clock, self._sleep = clock, sleep
        self._cond = threading.Condition()
        self._remaining: dict[int, float] = {}
        self._done: set[int] = set()
        self._next_id = 0
        self._t = clock()
        self.bytes_total = 0
        self.transfers_total = 0
        self.peak_concurrency = 0
        #: clock times of the first transfer's start and the last one's end (None before any): the bus's busy window
        self.first_start: float | None = None
        self.last_end: float | None = None

    @property
    def active(self) -> int:
        with self._cond:
            return len(self._remaining)

    def _advance(self, now: float) -> None:
        """Serve the active transfers from ``self._t`` to ``now`` (lock held), retiring those that finish."""
        dt, self._t = now - self._t, max(self._t, now)
        while dt > 0 and self._remaining:
            n = len(self._remaining)
            smallest = min(self._remaining.values())
            t_small = smallest * n / self.rate
            step = min(dt, t_small)
            served = self.rate * step / n
            for tid in list(self._remaining):
                self._remaining[tid] -= served
                if self._remaining[tid] <= 0.5:  # under a byte: done (a smaller eta is below the clock's resolution)
                    del self._remaining[tid]
                    self._done.add(tid)
            dt -= step
        if self._done:
            self._cond.notify_all()

    def transfer(self, nbytes: int) -> float:
        """Move ``nbytes`` over the bus; returns the simulated seconds it took."""
        with self._cond:
            start = self._clock()
            self._advance(start)
            tid = self._next_id
            self._next_id += 1
            self.transfers_total += 1
            self.bytes_total += int(nbytes)
            if nbytes <= 0:
                return 0.0
            self._remaining[tid] = float(nbytes)
            if self.first_start is None:
                self.first_start = start
            self.peak_concurrency = max(self.peak_concurrency, len(self._remaining))
            self._cond.notify_all()  # the others slow down: let them recompute
            while True:
                now = self._clock()
                self._advance(now)
                if tid in self._done:
                    self._done.discard(tid)
                    self.last_end = now if self.last_end is None else max(self.last_end, now)
                    self._cond.notify_all()  # the others speed up
                    return now - start
                eta = self._remaining[tid] * len(self._remaining) / self.rate
                _wait(self._cond, eta, self._sleep)


# ---------------------------------------------------------------------------------------------- one camera
@dataclass
class _CardFile:
    ref: FrameRef
    data: bytes
    shot: int
    downloaded: bool = False


@dataclass
class _Exposure:
    expose_at: float  # rig clock, s
    ready_at: float  # when the frame's event reaches the host (later still under a "late" fault)
    shot: int
    written_at: float = 0.0  # when the body has the file on its card (rig clock, s)
    event_at: float = 0.0  # when the bus serves its event, before any "late" fault (rig clock, s)


class ReplayCamera:
    """One simulated DSLR of a :class:`ReplayRig` (implements :class:`~rig.cameras.base.Camera`).

    Thread-safe: the trigger simulator's thread calls the rig's ``on_release`` while the camera's worker
    thread waits in :meth:`wait_frame`.
    """

    def __init__(self, rig: ReplayRig, serial: str, position: int, bus: str, trigger_channel: int | None,
                 image: bytes | None, settings: CameraSettings, *, battery_pct: float, free_shots: int) -> None:
        self.rig = rig
        self.serial = serial
        self.position = int(position)
        self.bus = bus
        self.trigger_channel = trigger_channel
        self.image = image
        #: the recorded frame before any image fault (``defocus``, ``overexpose``, ``bumped``) changed it
        self.clean_image = image
        self.settings = settings
        self.battery = float(battery_pct)
        self.free_shots = int(free_shots)
        self.present = True
        self.connected = False
        self.reported_serial = serial
        self.disconnect_reason = "not open"
        self.faults: dict[str, Fault] = {}
        self.keepalives = 0
        self.settings_pushes = 0
        self._rng = np.random.default_rng([rig.seed, self.position, 0x5E7A])
        body = np.random.default_rng([rig.seed, self.position, 0xB0D7])
        #: this body's mean shutter lag (ms): the rig's plus the body's own deviation (or as the rig was told)
        self.lag_ms = max(0.0, rig.shutter_lag_ms + float(body.normal(0.0, rig.body_lag_spread_ms)))
        told = rig._body_lag_ms.get(serial, rig._body_lag_ms.get(self.position))
        if told is not None:
            self.lag_ms = float(told)
        #: the body's clock: camera epoch = _cam_base + (host epoch - _host_base) * (1 + drift) + skew
        self.drift = float(body.normal(0.0, rig.clock_drift_ppm)) * 1e-6
        self._host_base = rig.to_epoch(rig.clock())
        self._cam_base = self._host_base + float(body.uniform(-rig.clock_offset_max_s, rig.clock_offset_max_s))
        #: ground truth: when each trigger opened the shutter (epoch seconds, host clock), for tests and diagnostics
        self.exposures: list[float] = []
        self._cond = threading.Condition()
        self._card: dict[str, _CardFile] = {}
        self._events: deque[FrameRef] = deque()
        self._scheduled: list[_Exposure] = []
        self._shot = 0
        self._counter = 0
        self._drop_pending = False
        self._saved: dict[str, float] = {}
        #: the port the host opened it on (kept after an unplug, like an adapter's last port) and where it is now
        self.port: str | None = None
        self.port_path: str | None = None
        self._where: tuple[str, str] = ("", "")
        self._unplug_pending = False
        self._back_at: float | None = None
        self.unplugs = 0
        self._raw: bytes | None = None
        self.has_mirror_lockup = True

    @property
    def label(self) -> str:
        return f"camera {self.position} ({self.serial})"

    # ------------------------------------------------------------------ the card (kept on disk with card_dir)
    def _card_folder(self) -> Path | None:
        return None if self.rig.card_dir is None else self.rig.card_dir / self.serial

    def _put(self, f: _CardFile) -> None:
        self._card[f.ref.name] = f
        folder = self._card_folder()
        if folder is None:
            return
        folder.mkdir(parents=True, exist_ok=True)
        meta = json.dumps({"folder": f.ref.folder, "name": f.ref.name, "capture_time": f.ref.capture_time,
                           "downloaded": f.downloaded, "counter": self._counter}).encode()
        for target, payload in ((folder / f.ref.name, f.data), (folder / (f.ref.name + ".json"), meta)):
            tmp = target.with_name(target.name + ".part")
            tmp.write_bytes(payload)
            tmp.replace(target)  # a body's card is never half-written when the host process dies

    def _pop(self, name: str) -> _CardFile | None:
        f = self._card.pop(name, None)
        folder = self._card_folder()
        if f is not None and folder is not None:
            for p in (folder / (name + ".json"), folder / name):
                p.unlink(missing_ok=True)
        return f

    def _save_state(self) -> None:
        """With ``card_dir``: what the body itself keeps through a host restart — its clock, and the exposures
        it took whose files are not on the card yet (epoch seconds; lock held)."""
        folder = self._card_folder()
        if folder is None:
            return
        folder.mkdir(parents=True, exist_ok=True)
        state = {"host_base": self._host_base, "cam_base": self._cam_base,
                 "pending": [self.rig.to_epoch(e.expose_at) for e in self._scheduled],
                 "written": [self.rig.to_epoch(e.written_at) for e in self._scheduled]}
        tmp = folder / ".state.part"
        tmp.write_text(json.dumps(state))
        tmp.replace(folder / ".state")

    def _load_card(self) -> bool:
        """The card as a previous process left it in ``card_dir`` (False: nothing there): its files, the body's
        clock, and the exposures taken before the restart, their files now written (no host got their events)."""
        folder = self._card_folder()
        if folder is None or not folder.is_dir():
            return False
        found = False
        for meta in sorted(folder.glob("*.json")):
            try:
                m = json.loads(meta.read_text())
                data = (folder / str(m["name"])).read_bytes()
            except (OSError, ValueError, KeyError):
                continue
            ref = FrameRef(self.serial, str(m["folder"]), str(m["name"]), float(m["capture_time"]))
            self._card[ref.name] = _CardFile(ref, data, -1, downloaded=bool(m.get("downloaded")))
            self._counter = max(self._counter, int(m.get("counter") or 0))
            found = True
        with contextlib.suppress(OSError, ValueError, KeyError):
            state = json.loads((folder / ".state").read_text())
            self._host_base, self._cam_base = float(state["host_base"]), float(state["cam_base"])
            offset = self.rig.to_epoch(0.0)
            for exposed, written in zip(state["pending"], state["written"], strict=True):
                e = _Exposure(float(exposed) - offset, float(written) - offset, -1, written_at=float(written) - offset)
                self._land(e)  # not connected yet: on the card, no event
            found = True
        self._save_state()
        return found

    # ------------------------------------------------------------------ simulation core (lock held)
    def _advance(self) -> float:
        """Bring the simulated body up to the rig clock: land every exposure whose frame is due."""
        now = self.rig.clock()
        if self._back_at is not None and now >= self._back_at:
            self._replug()
        due = sorted((e for e in self._scheduled if e.ready_at <= now), key=lambda e: e.ready_at)
        for e in due:
            self._scheduled.remove(e)
            self._land(e)
        if due:
            self._save_state()
        return now

    def _land(self, e: _Exposure) -> None:
        if not self.present:
            return
        if "no-frame" in self.faults:
            log.info("%s: no-frame fault, exposure at %.3f never delivered", self.label, e.expose_at)
            return
        if self.free_shots <= 0:
            log.info("%s: card full, exposure refused", self.label)
            return
        self.battery = max(0.0, self.battery - self.rig.battery_drain_pct)
        if self.image is None:
            log.info("%s: the shoot has no image for this camera; nothing delivered", self.label)
            return
        self._counter += 1
        exposed = self.rig.to_epoch(e.expose_at)
        cam_t = self.camera_time(exposed)
        whole = math.floor(cam_t)
        wall = _dt.datetime.fromtimestamp(whole)
        for name, data in self._files(f"IMG_{self._counter:04d}", wall, f"{int((cam_t - whole) * 100):02d}"):
            ref = FrameRef(self.serial, CARD_FOLDER, name, float(whole))
            self._put(_CardFile(ref, data, e.shot))
            if self._unplug_pending:  # the cable comes out as the file is written: the host never gets its event
                self._unplug()
            if self.connected:
                self._events.append(FrameRef(self.serial, CARD_FOLDER, name, self.rig.to_epoch(e.ready_at)))
        self.free_shots -= 1
        if self._drop_pending:
            self._drop_pending = False
            self._disconnect("disconnected after the trigger (drop fault)")

    def _files(self, stem: str, wall: _dt.datetime, subsec: str) -> list[tuple[str, bytes]]:
        """The files one exposure writes, in the order the body announces them: the RAW (a DNG, see
        :mod:`hwmocks.devices.frames`) when the image format has one, then the JPEG when it has one."""
        assert self.image is not None
        out = []
        if self.settings.image_format in ("raw", "raw+jpeg"):
            out.append((f"{stem}.DNG", self.raw_bytes()))
        if self.settings.image_format in ("jpeg", "raw+jpeg"):
            out.append((f"{stem}.JPG", stamp_exif(self.image, wall, subsec)))
        return out

    def _render_image_faults(self) -> None:
        """The frame this body writes under its image faults (lock held): the recorded one turned by a ``bumped``
        fault, then blurred by ``defocus``, then brightened by ``overexpose`` (the order light takes: pose, lens,
        exposure). Made once per change of faults, so a shot costs no more under a fault."""
        img = self.clean_image
        if img is not None:
            scale = self.rig.frame_scale
            if "bumped" in self.faults:
                K = self.rig.intrinsics(self)
                img = rotate_view_jpeg(img, K=K, R=bump_rotation(self.faults["bumped"].bumped_deg),
                                       quality=self.rig.jpeg_quality)
            if "defocus" in self.faults:
                img = defocus_jpeg(img, blur_px=self.faults["defocus"].defocus_px, scale=scale,
                                   seed=self.rig.seed * 1000 + self.position, quality=self.rig.jpeg_quality)
            if "overexpose" in self.faults:
                img = overexpose_jpeg(img, stops=self.faults["overexpose"].overexpose_stops, quality=self.rig.jpeg_quality)
        self.image = img
        self._raw = None

    def raw_bytes(self) -> bytes:
        """This body's RAW frame (made once from its JPEG: an uncompressed Bayer DNG of the same size)."""
        if self._raw is None:
            import cv2

            img = cv2.imdecode(np.frombuffer(self.image or b"", np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
            if img is None:
                raise MockError(f"{self.label}: its image does not decode, no RAW can be made")
            self._raw = dng_from_bgr(img, model=f"hairbooth replay {self.serial}")
        return self._raw

    def frame_bytes(self) -> int:
        """Bytes one exposure puts on the bus with the current image format."""
        n = len(self.image or b"") if self.settings.image_format != "raw" else 0
        return n + (len(self.raw_bytes()) if self.image is not None and self.settings.image_format != "jpeg" else 0)

    def _disconnect(self, reason: str) -> None:
        self.connected = False
        self.present = False
        self.disconnect_reason = reason
        self._events.clear()
        log.warning("%s: %s", self.label, reason)

    def _unplug(self) -> None:
        """Off the bus now (lock held); back on another port after the fault's delay."""
        f = self.faults.get("unplug")
        self._unplug_pending = False
        self.unplugs += 1
        self._disconnect(f"unplugged from {self.port or self._where[0]} (unplug fault)")
        self._back_at = self.rig.clock() + (f.unplug_s if f is not None else 3.0)

    def _replug(self) -> None:
        """Plugged into another port (lock held): a new device number and port path; the host must re-open it."""
        self._back_at = None
        self.faults.pop("unplug", None)
        self.present = True
        self.disconnect_reason = "not open (re-plugged: open it again)"
        self._where = self.rig._enumerate(self, moved=True)
        log.warning("%s: plugged in again on %s (%s)", self.label, *self._where)

    def forget(self) -> None:
        """The host lost this body (it is off the bus): drop the session."""
        self.close()

    def _require_connected(self) -> None:
        self._advance()
        if not self.connected:
            raise CameraDisconnected(self.serial, self.disconnect_reason)

    def camera_time(self, epoch: float) -> float:
        """The body's clock (epoch seconds as it counts them) at host epoch ``epoch``."""
        if "clock-skew" in self.faults:  # the body's clock runs SECONDS off the host's, whatever it was set to
            return epoch + float(self.faults["clock-skew"].param or 0.0)
        return self._cam_base + (epoch - self._host_base) * (1.0 + self.drift)

    def _plan(self, t: float) -> _Exposure | None:
        """An exposure triggered at rig time ``t`` (s): the shutter opens after this body's lag, the file is on
        the card after the processing time (lock held; the rig schedules its event on the bus)."""
        if not self.present:
            return None
        lag = max(0.0, float(self._rng.normal(self.lag_ms, self.rig.shutter_jitter_ms))) / 1000.0
        expose = t + lag
        written = expose + max(0.0, float(self._rng.normal(self.rig.processing_s, self.rig.processing_jitter_s)))
        return _Exposure(expose, written, self._shot, written_at=written)

    def _exposes(self) -> bool:
        """Whether a trigger now opens the shutter (a body refusing it, or a dead one, stays dark)."""
        return self.present and "no-frame" not in self.faults and self.free_shots > 0

    def _old_frame(self) -> None:
        """A file of an earlier session on the card: a day older, in the body's clock (construction only)."""
        if self.image is None:
            return
        self._counter += 1
        name = f"IMG_{self._counter:04d}.JPG"
        when = math.floor(self.camera_time(self.rig.to_epoch(self.rig.clock())) - 86_400.0 + self._counter)
        self._put(_CardFile(FrameRef(self.serial, CARD_FOLDER, name, float(when)), self.image, -1, downloaded=True))

    def _enqueue(self, e: _Exposure, event_at: float) -> None:
        """The bus serves this exposure's event at rig time ``event_at`` (lock held)."""
        e.event_at = event_at
        late = self.faults["late"].late_s if "late" in self.faults else 0.0
        e.ready_at = event_at + late
        self._scheduled.append(e)
        self._save_state()
        self._cond.notify_all()

    def trigger_at(self, t: float) -> None:
        """The release line went active at rig time ``t`` (s)."""
        self.rig._trigger([self], t)

    # ------------------------------------------------------------------ faults
    def inject(self, fault: Fault) -> None:
        """Apply a camera fault now (also in the middle of a shot)."""
        with self._cond:
            self._advance()
            k = fault.kind
            self.faults[k] = fault
            if k == "missing":
                self._disconnect("absent (missing fault)")
            elif k == "drop":
                current = [f for f in self._card.values() if f.shot == self._shot and not f.downloaded]
                if current and self.connected:
                    self._disconnect("disconnected before download (drop fault)")
                else:
                    self._drop_pending = True  # at the next exposure: after the trigger, before download
            elif k == "unplug":
                current = [f for f in self._card.values() if f.shot == self._shot and not f.downloaded]
                if current and self.connected:
                    self._unplug()
                else:
                    self._unplug_pending = True  # at the next exposure: the frame on the card, the event lost
            elif k == "late":
                for e in self._scheduled:
                    e.ready_at = e.event_at + fault.late_s
            elif k == "no-frame":
                self._scheduled.clear()
            elif k == "swapped-serial":
                self.reported_serial = fault.param or self.rig.neighbour_serial(self)
            elif k == "card-full":
                self._saved.setdefault("free_shots", self.free_shots)
                self.free_shots = 0
            elif k == "battery-low":
                self._saved.setdefault("battery", self.battery)
                self.battery = 5.0
            elif k in IMAGE_FAULTS:
                self._render_image_faults()
            self._cond.notify_all()
        log.warning("%s: injected fault %s", self.label, fault)

    def clear_faults(self) -> None:
        """Remove every fault: an absent or dropped body is plugged back in (``open()`` reconnects it)."""
        with self._cond:
            if "missing" in self.faults or "drop" in self.faults or not self.present:
                self.present = True
                self.disconnect_reason = "not open"
            self._drop_pending = False
            self._unplug_pending = False
            if self._back_at is not None:
                self._replug()
            self.reported_serial = self.serial
            if "free_shots" in self._saved:
                self.free_shots = int(self._saved.pop("free_shots"))
            if "battery" in self._saved:
                self.battery = self._saved.pop("battery")
            had_image_fault = any(k in IMAGE_FAULTS for k in self.faults)
            self.faults.clear()
            if had_image_fault:
                self._render_image_faults()

    # ------------------------------------------------------------------ the Camera protocol
    def open(self) -> None:
        with self._cond:
            self._advance()
            if not self.present:
                raise CameraNotFound(self.serial, f"not on any USB port ({self.disconnect_reason})")
            if self.reported_serial != self.serial:
                raise CameraNotFound(self.serial, f"the camera at its port reports serial {self.reported_serial}")
            self.port, self.port_path = self._where
            self.connected = True
            self.disconnect_reason = "disconnected"
            self._events.clear()

    def close(self) -> None:
        with self._cond:
            if self.connected:
                self.connected = False
                self.disconnect_reason = "not open"

    def status(self) -> CameraStatus:
        with self._cond:
            self._advance()
            if not self.connected:
                return CameraStatus(self.serial, False, error=self.disconnect_reason)
            return CameraStatus(self.serial, True, round(self.battery), self.free_shots, self.settings)

    def read_settings(self) -> CameraSettings:
        with self._cond:
            self._require_connected()
            return self.settings

    def apply_settings(self, settings: CameraSettings) -> None:
        with self._cond:
            self._require_connected()
            bad = {}
            if settings.capture_target not in _CAPTURE_TARGETS:
                bad["capture_target"] = f"{settings.capture_target!r} is not one of {', '.join(_CAPTURE_TARGETS)}"
            if settings.image_format not in _IMAGE_FORMATS:
                bad["image_format"] = f"{settings.image_format!r} is not one of {', '.join(_IMAGE_FORMATS)}"
            if bad:
                raise CameraUnsupported(self.serial, "cannot apply " + "; ".join(bad.values()), unsupported=bad)
            values = settings.to_json()
            for field in OPTIONAL_SETTINGS:
                want = values[field]
                if want is None:  # not asked for: the body keeps its own
                    values[field] = getattr(self.settings, field)
                    continue
                ok, values[field] = self._offered(field, want)
                if not ok:
                    bad[field] = values[field]
                    values[field] = getattr(self.settings, field)
            new = CameraSettings(**values)
            if self.settings.differences(new):
                self.settings = new
                self.settings_pushes += 1
            if new.image_format != "jpeg" and self.image is not None:
                self.raw_bytes()  # the body is set up for RAW now, not at the shutter
            if bad:
                raise CameraUnsupported(self.serial, "cannot apply " + "; ".join(f"{k}: {v}" for k, v in bad.items()),
                                        unsupported=bad)

    def _offered(self, field: str, want: Any) -> tuple[bool, Any]:
        """``(True, the body's spelling of want)`` if this body offers it for ``field``, else ``(False, why)``."""
        if field == "mirror_lockup":
            return (True, bool(want)) if self.has_mirror_lockup or not want else (
                False, "this model has no mirror lock-up")
        text = str(want).strip()
        if field == "white_balance" and text[:-1].strip().isdigit() and text[-1:] in "kK":
            k = int(text[:-1])
            lo, hi, step = KELVIN_RANGE
            if lo <= k <= hi and k % step == 0:
                return True, f"{k}K"
            return False, f"{text!r} is not offered (colour temperature {lo}-{hi} K in {step} K steps)"
        choices = BODY_CHOICES[field]
        match = next((c for c in choices if same_setting(field, c, text)), None)
        if match is None:
            return False, f"{text!r} is not offered (choices: {', '.join(choices)})"
        return True, match

    def arm(self) -> None:
        """Drain the FILE_ADDED events already delivered; the next one is this shot's."""
        with self._cond:
            self._require_connected()
            self._events.clear()
            self._shot += 1

    def software_trigger(self) -> None:
        with self._cond:
            self._require_connected()
            if self.free_shots <= 0:
                raise CameraError(self.serial, "card full (0 free shots): the camera refuses to capture")
        self.rig._trigger([self], self.rig.clock())

    def sync_clock(self) -> ClockReading | None:
        """Set the body's clock to the host's whole second (as a PTP DateTime does), read it back.

        Under a ``clock-skew`` fault the body accepts the time and keeps its own (the read-back shows it).
        """
        with self._cond:
            self._require_connected()
            host = self.rig.to_epoch(self.rig.clock())
            sent = math.floor(host)
            if "clock-skew" not in self.faults:
                self._host_base, self._cam_base = host, float(sent)
                self._save_state()
            shown = math.floor(self.camera_time(host))
            return clock_reading(shown, host, host, widget="datetime", sent=sent, set_start=host, set_end=host)

    def wait_frame(self, timeout_s: float) -> FrameRef:
        with self._cond:
            now = self._advance()
            deadline = now + float(timeout_s)
            while True:
                if not self.connected:
                    raise CameraDisconnected(self.serial, self.disconnect_reason)
                if self._events:
                    return self._events.popleft()
                if now >= deadline:
                    raise CameraTimeout(self.serial, f"no new frame within {timeout_s:g} s")
                nxt = min((e.ready_at for e in self._scheduled), default=deadline)
                _wait(self._cond, min(deadline, nxt) - now, self.rig.sleep)
                now = self._advance()

    def download(self, ref: FrameRef) -> Frame:
        with self._cond:
            self._require_connected()
            f = self._card.get(ref.name)
            if f is None or f.ref.folder != ref.folder:
                raise CameraError(self.serial, f"download {ref.folder}/{ref.name} failed: no such file on the card")
            data = f.data
            if "corrupt" in self.faults:
                data = _corrupt(data, self.faults["corrupt"].corrupt_mode, self._rng)
        self.rig.bus(self.bus).transfer(len(data))  # outside the lock: triggers and other calls go on meanwhile
        with self._cond:
            self._advance()
            if not self.connected:
                raise CameraDisconnected(self.serial, f"connection lost while downloading {ref.name}")
            f.downloaded = True
            if self.settings.capture_target == "ram" and self._pop(ref.name) is not None:
                self.free_shots += 1  # a RAM capture is gone once the host has it
            return Frame(ref, data, "image/x-adobe-dng" if ref.name.endswith(".DNG") else "image/jpeg")

    def delete(self, ref: FrameRef) -> None:
        with self._cond:
            self._require_connected()
            if self._pop(ref.name) is None:
                raise CameraError(self.serial, f"delete {ref.folder}/{ref.name} failed: no such file on the card")
            self.free_shots += 1

    def list_frames(self) -> list[FrameRef]:
        with self._cond:
            self._require_connected()
            return sorted((f.ref for f in self._card.values()), key=lambda r: (r.capture_time, r.name))

    def keepalive(self) -> None:
        with self._cond:
            self._require_connected()
            self.keepalives += 1

    def health(self) -> DeviceHealth:
        return camera_health(self.status(), label=self.label)


def _corrupt(data: bytes, mode: str, rng: np.random.Generator) -> bytes:
    """Damage a JPEG: ``truncate`` keeps the first half (no EOI marker); ``garble`` scrambles 1 KiB mid-scan."""
    if mode == "truncate":
        return data[: max(2, len(data) // 2)]
    buf = bytearray(data)
    start = min(len(buf) // 2, max(0, len(buf) - 1026))
    n = min(1024, max(0, len(buf) - 2 - start))
    buf[start:start + n] = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    return bytes(buf)


# ---------------------------------------------------------------------------------------------- the rig
@dataclass(frozen=True)
class _Entry:
    serial: str
    position: int
    bus: str
    trigger_channel: int | None


def _entry(e: Any) -> _Entry:
    if hasattr(e, "serial"):
        return _Entry(str(e.serial), int(e.position), str(e.bus), e.trigger_channel)
    serial, position, bus, channel = e
    return _Entry(str(serial), int(position), str(bus), None if channel is None else int(channel))


class ReplayRig:
    """Replay cameras for every rig entry, serving the JPEGs of a recorded shoot.

    Args:
        shoot_dir: a shoot folder (``manifest.json`` + ``images/``).
        entries: ``(serial, position, bus, trigger_channel)`` tuples or ``rig.config.CameraEntry`` objects;
            ``trigger_channel`` None means the camera is fired with ``software_trigger()``.
        shutter_lag_ms, shutter_jitter_ms: release-to-exposure lag, mean and per-shot standard deviation (ms).
        body_lag_spread_ms: standard deviation (ms) of each body's own mean lag around ``shutter_lag_ms``.
        processing_s, processing_jitter_s: exposure to file on the card, mean and standard deviation (s).
        event_slot_s: how long one camera's frame event holds its bus (s); None: its frame's bytes at the bus rate.
        clock_offset_max_s, clock_drift_ppm: the bodies' clocks before they are set: uniform offset within
            ± ``clock_offset_max_s`` (s), drift normal with this sd (parts per million).
        body_lag_ms: some bodies' mean shutter lag (ms), by serial or position, instead of the drawn one.
        bus_mb_per_s: bandwidth of each bus, shared by its concurrent downloads (MB/s, 10^6 bytes).
        seed: seeds every camera's lag draws (per rig position, so independent of entry order).
        clock, sleep: time source (monotonic seconds) and sleeper; see the module docstring.
        faults: faults present from the start (:class:`~hwmocks.devices.faults.Fault` or ``"drop:37"``).
        settings: every camera's starting settings; ``camera_settings`` overrides some (by serial or position).
        battery_pct, free_shots, battery_drain_pct: starting battery (%), free shots, drain per shot (%).
        old_frames: files of an earlier session left on every card (module docstring).
        frame_scale: the bodies write full-size frames, ``frame_scale`` × the recorded size (6-9 MB JPEGs at ×4;
            :func:`~hwmocks.devices.frames.full_size_jpeg`, encoded at ``jpeg_quality``); 1: the recorded JPEGs.
        no_mirror_lockup: bodies (serial or position) whose model has no mirror lock-up (they refuse it).
        card_dir: the bodies' cards are kept in ``card_dir/<serial>/`` (a file and its ``.json`` each) and read
            back by the next rig on the same folder, as a real body's card outlives the host process (a mock
            capture node killed and restarted finds its frames); None: in memory.
    """

    def __init__(
        self,
        shoot_dir: str | Path,
        entries: Sequence[Any],
        *,
        shutter_lag_ms: float = 97.0,
        shutter_jitter_ms: float = 7.0,
        body_lag_spread_ms: float = 0.0,
        processing_s: float = 0.0,
        processing_jitter_s: float = 0.0,
        event_slot_s: float | None = None,
        clock_offset_max_s: float = 0.0,
        clock_drift_ppm: float = 0.0,
        body_lag_ms: Mapping[str | int, float] | None = None,
        bus_mb_per_s: float = 18.0,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        faults: Iterable[Fault | str] = (),
        settings: CameraSettings = DEFAULT_SETTINGS,
        camera_settings: Mapping[str | int, CameraSettings] | None = None,
        battery_pct: float = 100.0,
        free_shots: int = 1000,
        battery_drain_pct: float = 0.1,
        old_frames: int = 0,
        frame_scale: int = 1,
        jpeg_quality: int = 95,
        no_mirror_lockup: Iterable[str | int] = (),
        card_dir: str | Path | None = None,
    ) -> None:
        problems = []
        if shutter_lag_ms < 0 or shutter_jitter_ms < 0 or body_lag_spread_ms < 0:
            problems.append(f"shutter lag {shutter_lag_ms} ms, jitter {shutter_jitter_ms} ms and body lag spread "
                            f"{body_lag_spread_ms} ms must be >= 0")
        if processing_s < 0 or processing_jitter_s < 0 or (event_slot_s is not None and event_slot_s < 0):
            problems.append(f"processing {processing_s} s ± {processing_jitter_s} s and event slot {event_slot_s} s "
                            f"must be >= 0")
        if clock_offset_max_s < 0 or clock_drift_ppm < 0:
            problems.append(f"clock offset {clock_offset_max_s} s and drift {clock_drift_ppm} ppm must be >= 0")
        if not bus_mb_per_s > 0:
            problems.append(f"bus_mb_per_s must be > 0, got {bus_mb_per_s}")
        if not (isinstance(frame_scale, int) and 1 <= frame_scale <= 16) or not 1 <= jpeg_quality <= 100:
            problems.append(f"frame_scale must be a whole number 1-16 and jpeg_quality 1-100, got {frame_scale!r}, "
                            f"{jpeg_quality!r}")
        if not 0 <= battery_pct <= 100 or free_shots < 0 or battery_drain_pct < 0:
            problems.append(f"battery {battery_pct} %, free shots {free_shots}, drain {battery_drain_pct} % are out of range")
        ents = [_entry(e) for e in entries]
        if not ents:
            problems.append("no camera entries")
        for key in ("serial", "position"):
            values = [getattr(e, key) for e in ents]
            dups = sorted({v for v in values if values.count(v) > 1}, key=str)
            if dups:
                problems.append(f"duplicate camera {key}(s): {', '.join(map(str, dups))}")
        if problems:
            raise MockError("replay rig: " + "; ".join(problems))
        self.shoot_dir = Path(shoot_dir)
        self.card_dir = None if card_dir is None else Path(card_dir)
        self.shutter_lag_ms = float(shutter_lag_ms)
        self.shutter_jitter_ms = float(shutter_jitter_ms)
        self.body_lag_spread_ms = float(body_lag_spread_ms)
        self.processing_s = float(processing_s)
        self.processing_jitter_s = float(processing_jitter_s)
        self.event_slot_s = None if event_slot_s is None else float(event_slot_s)
        self.clock_offset_max_s = float(clock_offset_max_s)
        self.clock_drift_ppm = float(clock_drift_ppm)
        self._body_lag_ms = {k: float(v) for k, v in (body_lag_ms or {}).items()}
        if any(v < 0 for v in self._body_lag_ms.values()):
            raise MockError(f"replay rig: body_lag_ms must be >= 0, got {self._body_lag_ms}")
        #: ``(channel, t_ns)`` when a hardware-triggered camera's shutter opens (its X-contact closes)
        self.on_exposure: Callable[[int, int], None] | None = None
        self._bus_free: dict[str, float] = {}  # bus -> rig time its last scheduled event is done
        self._event_lock = threading.Lock()
        self.bus_mb_per_s = float(bus_mb_per_s)
        self.seed = int(seed)
        self.clock = clock
        self.sleep = sleep
        self.battery_drain_pct = float(battery_drain_pct)
        self._epoch_offset = time.time() - clock()
        self._buses: dict[str, SimulatedBus] = {}
        self._bus_lock = threading.Lock()
        self.frame_scale = int(frame_scale)
        self.jpeg_quality = int(jpeg_quality)
        images = self._load_images(ents)
        overrides = dict(camera_settings or {})
        self._cameras: dict[str, ReplayCamera] = {}
        for e in ents:
            s = overrides.get(e.serial, overrides.get(e.position, settings))
            self._cameras[e.serial] = ReplayCamera(self, e.serial, e.position, e.bus, e.trigger_channel,
                                                   images.get(e.serial), s, battery_pct=battery_pct, free_shots=free_shots)
        self._by_position = {c.position: c for c in self._cameras.values()}
        # bus "usbN" is USB bus N, so the bus a port path names (rig.cameras.ports.bus_of_path) is the camera's
        labels = sorted({c.bus for c in self._cameras.values()})
        nums = [int(b[3:]) for b in labels if b[:3] == "usb" and b[3:].isdigit()]
        self._busnum = {b: int(b[3:]) if b[:3] == "usb" and b[3:].isdigit() else max(nums, default=0) + 1 + i
                        for i, b in enumerate(labels)}
        self._devnum = dict.fromkeys(self._busnum.values(), 1)  # device 1 is the root hub
        self._hub_ports: dict[int, int] = {}
        for cam in sorted(self._cameras.values(), key=lambda c: c.position):
            cam._where = self._enumerate(cam)
            if cam._load_card():
                continue
            for _ in range(int(old_frames)):
                cam._old_frame()
        for target in no_mirror_lockup:
            self.camera(target).has_mirror_lockup = False
        for f in parse_faults(faults):
            self.inject(f)

    def _load_images(self, ents: list[_Entry]) -> dict[str, bytes]:
        path = self.shoot_dir / MANIFEST_NAME
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise MockError(f"replay rig: cannot read {path}: {exc}") from exc
        problems: list[str] = []
        manifest = parse_manifest(data, problems)
        if manifest is None:
            raise MockError(f"replay rig: {path}: " + "; ".join(problems))
        self._calibration_dir = self.shoot_dir / manifest.calibration_dir
        self._image_names = {c.serial: c.rig_name for c in manifest.cameras}
        images: dict[str, bytes] = {}
        by_serial = {c.serial: c for c in manifest.cameras}
        for e in ents:
            rec = by_serial.get(e.serial)
            if rec is None or rec.status != "ok":
                why = "is not in the shoot" if rec is None else f"failed in the shoot ({rec.error})"
                log.warning("replay: camera %s (pos %d) %s: it will not deliver", e.serial, e.position, why)
                continue
            try:
                images[e.serial] = (self.shoot_dir / rec.file).read_bytes()
            except OSError as exc:
                raise MockError(f"replay rig: image of camera {e.serial} unreadable: {exc}") from exc
        if self.frame_scale > 1:  # the bodies' full-size frames, made once (OpenCV releases the GIL: 2 threads)
            from concurrent.futures import ThreadPoolExecutor

            pos = {e.serial: e.position for e in ents}
            with ThreadPoolExecutor(max_workers=2) as pool:
                full = pool.map(lambda kv: (kv[0], full_size_jpeg(kv[1], scale=self.frame_scale, quality=self.jpeg_quality,
                                                                  seed=self.seed * 1000 + pos[kv[0]])), images.items())
                images = dict(full)
        return images

    def intrinsics(self, cam: ReplayCamera) -> np.ndarray:
        """``(3, 3)`` pinhole matrix of ``cam``'s frames as the body writes them (the shoot's calibration scaled by
        ``frame_scale``; OpenCV pixel centres), for rendering it from another pose. MockError when the shoot's
        calibration does not have it."""
        from recon.colmap_model import read_model
        from recon.errors import ColmapModelError

        try:
            model = read_model(self._calibration_dir)
            calib = model.camera_of(model.image_by_name(self._image_names[cam.serial]))
        except (ColmapModelError, OSError, KeyError) as exc:
            raise MockError(f"{cam.label}: no calibration of it in {self._calibration_dir} to turn it by ({exc})") from None
        K = calib.K.copy()
        K[:2] *= self.frame_scale
        K[:2, 2] -= 0.5  # COLMAP pixel corners -> OpenCV pixel centres
        return np.asarray(K, dtype=np.float64)

    # ------------------------------------------------------------------ access
    @property
    def cameras(self) -> tuple[ReplayCamera, ...]:
        return tuple(self._cameras.values())

    def __iter__(self) -> Iterator[ReplayCamera]:
        return iter(self._cameras.values())

    def __len__(self) -> int:
        return len(self._cameras)

    def camera(self, target: str | int) -> ReplayCamera:
        """A camera by serial or rig position (``37`` or ``"37"``); FaultError listing the valid ones."""
        key = str(target).strip()
        cam = self._cameras.get(key)
        if cam is None and key.lstrip("-").isdigit():
            cam = self._by_position.get(int(key))
        if cam is None:
            positions = ", ".join(str(p) for p in sorted(self._by_position))
            raise FaultError(f"no camera {key!r} in the replay rig (positions: {positions}; serials: {', '.join(self._cameras)})")
        return cam

    def bus(self, name: str) -> SimulatedBus:
        with self._bus_lock:
            if name not in self._buses:
                self._buses[name] = SimulatedBus(name, mb_per_s=self.bus_mb_per_s, clock=self.clock, sleep=self.sleep)
            return self._buses[name]

    @property
    def buses(self) -> dict[str, SimulatedBus]:
        with self._bus_lock:
            return dict(self._buses)

    def _enumerate(self, cam: ReplayCamera, *, moved: bool = False) -> tuple[str, str]:
        """A port for ``cam`` on its bus: the next device number, and the next free hub port (``moved``: a spare
        one, past the rig's own); ``(port, port_path)``."""
        with self._bus_lock:
            bus = self._busnum[cam.bus]
            self._devnum[bus] = self._devnum[bus] % 127 + 1
            self._hub_ports[bus] = self._hub_ports.get(bus, 0) + 1
            hub = self._hub_ports[bus] + (16 if moved else 0)
            return f"usb:{bus:03d},{self._devnum[bus]:03d}", f"{bus}-1.{hub}"

    def present_ports(self) -> set[str]:
        """The USB ports an autodetect would list now (every body on the bus, open or not)."""
        out = set()
        for cam in self._cameras.values():
            with cam._cond:
                cam._advance()
                if cam.present:
                    out.add(cam._where[0])
        return out

    def to_epoch(self, t: float) -> float:
        """Rig clock seconds → UNIX epoch seconds."""
        return t + self._epoch_offset

    def neighbour_serial(self, cam: ReplayCamera) -> str:
        """The serial of the next camera by position (what a swapped cable would report)."""
        order = sorted(self._by_position)
        return self._by_position[order[(order.index(cam.position) + 1) % len(order)]].serial

    # ------------------------------------------------------------------ triggering and faults
    def on_release(self, channels: tuple[int, ...], t_ns: int) -> None:
        """Trigger-simulator callback: release lines ``channels`` went active at ``t_ns`` (clock() * 1e9)."""
        fired = set(channels)
        self._trigger([c for c in self._cameras.values() if c.trigger_channel is not None and c.trigger_channel in fired],
                      t_ns / 1e9)

    def _event_slot(self, cam: ReplayCamera) -> float:
        if self.event_slot_s is not None:
            return self.event_slot_s
        return cam.frame_bytes() / (self.bus_mb_per_s * MB)

    def _trigger(self, cams: Sequence[ReplayCamera], t: float) -> None:
        """Expose ``cams`` (triggered at rig time ``t``) and queue their events on their buses (module docstring).

        Lock order: a camera's lock, or the rig's event lock, never one inside the other from here (a
        software trigger calls in holding its own camera's re-entrant lock, which phase 1 and 3 take again).
        """
        planned: list[tuple[ReplayCamera, _Exposure]] = []
        contacts: list[tuple[int, int]] = []
        for cam in cams:
            with cam._cond:
                cam._advance()
                e = cam._plan(t)
                if e is None:
                    continue
                planned.append((cam, e))
                if cam._exposes():
                    cam.exposures.append(self.to_epoch(e.expose_at))
                    if cam.trigger_channel is not None:
                        contacts.append((cam.trigger_channel, round(e.expose_at * 1e9)))
        with self._event_lock:
            events = []
            for cam, e in sorted(planned, key=lambda ce: (ce[1].written_at, ce[0].position)):
                at = max(e.written_at, self._bus_free.get(cam.bus, -math.inf))
                if cam._exposes() and cam.image is not None:  # only a file to announce holds the bus
                    self._bus_free[cam.bus] = at + self._event_slot(cam)
                events.append((cam, e, at))
        for cam, e, at in events:
            with cam._cond:
                cam._enqueue(e, at)
        if self.on_exposure is not None:
            for channel, t_ns in contacts:
                self.on_exposure(channel, t_ns)

    def inject(self, fault: Fault | str) -> None:
        """Apply a camera fault at run time (FaultError for trigger faults, unknown kinds or targets)."""
        (f,) = parse_faults([fault])
        if f.is_trigger_fault:
            raise FaultError(f"{f} is a trigger fault: apply it to the trigger simulator "
                             f"(faults.apply_trigger_fault); camera faults are {', '.join(CAMERA_FAULTS)}")
        self.camera(f.target).inject(f)

    def unplug(self, target: str | int, back_s: float = 3.0) -> None:
        """Pull a camera's cable now (between shots, say); it is back on another port ``back_s`` seconds later."""
        cam = self.camera(target)
        f = Fault("unplug", str(cam.position), f"{float(back_s):g}")
        with cam._cond:
            cam._advance()
            cam.faults["unplug"] = f
            cam._unplug()
            cam._cond.notify_all()

    def clear_faults(self, target: str | int | None = None) -> None:
        """Remove the faults of one camera (or all): absent/dropped bodies are plugged back in."""
        for cam in [self.camera(target)] if target is not None else self._cameras.values():
            cam.clear_faults()

    @property
    def faults(self) -> list[Fault]:
        return [f for cam in self._cameras.values() for f in cam.faults.values()]
