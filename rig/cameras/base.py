"""The camera protocol every backend (libgphoto2 DSLRs, Aravis machine-vision cameras, replay mocks) implements.

A camera is identified by its serial number, never by its port (ports change on replug). Calls on one camera
must come from one thread: :class:`rig.cameras.worker.CameraWorker` owns that thread. Times are UNIX epoch
seconds (float); timeouts are seconds.

A :class:`FrameRef`'s ``capture_time`` is *bookkeeping*, never a measure of when the shutter opened: for a frame
from :meth:`Camera.wait_frame` it is when the host received the new-file event (with 66 cameras on shared USB
buses those arrive over seconds), for one from :meth:`Camera.list_frames` the file time the camera reports.
When each camera really exposed is known only from hardware: the trigger's X-contact feedback lines, or the
frame's EXIF time in the camera's own clock, corrected by the offset :meth:`Camera.sync_clock` measured at arm
(see :mod:`capture.sync`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Protocol, runtime_checkable

from rig.health import DeviceHealth

__all__ = ["LOW_BATTERY_PCT", "OPTIONAL_SETTINGS", "Camera", "CameraSettings", "CameraStatus", "ClockReading", "Frame",
           "FrameRef", "camera_health", "clock_reading", "same_setting"]


#: the settings a booth may leave to each body: None in the rig's settings means "whatever the camera has"
OPTIONAL_SETTINGS = ("white_balance", "picture_style", "focus_mode", "drive_mode", "image_quality", "mirror_lockup")


@dataclass(frozen=True)
class CameraSettings:
    """Exposure, colour, focus and storage settings, as the camera names them (``aperture="8"``, ``shutter="1/125"``).

    The first five every camera is checked against. The others (:data:`OPTIONAL_SETTINGS`) are checked only
    where the rig's settings give them (None: left as each body has it); read from a camera, None means the body
    has no such setting:

    * ``white_balance``: a preset as the body names it (``"Daylight"``, ``"Flash"``) or a colour temperature in
      Kelvin, ``"5500K"`` (Canon: ``whitebalance`` = ``Color Temperature`` and ``colortemperature`` = 5500);
    * ``picture_style``: ``"Neutral"``, ``"Faithful"``, ... (Canon's picture style; Nikon's picture control);
    * ``focus_mode``: ``"Manual"`` (also written ``"MF"``), ``"One Shot"``, ...;
    * ``drive_mode``: ``"Single"``, ...;
    * ``image_quality``: the JPEG's size and quality, ``"Large Fine"`` (Canon's ``imageformat`` choice without its
      RAW/JPEG words);
    * ``mirror_lockup``: mirror lock-up on or off (Canon custom function, where the model has it).
    """

    iso: int
    aperture: str
    shutter: str
    capture_target: str  # "card" or "ram"
    image_format: str  # "jpeg", "raw", "raw+jpeg"
    white_balance: str | None = None
    picture_style: str | None = None
    focus_mode: str | None = None
    drive_mode: str | None = None
    image_quality: str | None = None
    mirror_lockup: bool | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def differences(self, other: CameraSettings) -> dict[str, tuple[Any, Any]]:
        """``{field: (self value, other value)}`` for every field that differs, ``self`` being the wanted settings:
        an optional setting ``self`` leaves at None is not compared (text compared case-blind, ``"MF"`` is
        ``"Manual"``)."""
        a, b = asdict(self), asdict(other)
        return {k: (a[k], b[k]) for k in a
                if not (k in OPTIONAL_SETTINGS and a[k] is None) and not same_setting(k, a[k], b[k])}


def _setting_key(field: str, value: Any) -> Any:
    if not isinstance(value, str):
        return value
    v = " ".join(value.replace("-", " ").split()).lower()
    if field == "focus_mode" and v in ("mf", "manual focus", "manual"):
        return "manual"
    if field == "white_balance" and v.endswith("k") and v[:-1].strip().isdigit():
        return f"{int(v[:-1])}k"
    return v


def same_setting(field: str, a: Any, b: Any) -> bool:
    """Whether two values of setting ``field`` mean the same (text compared case- and space-blind; ``"MF"`` is
    ``"Manual"`` focus; ``"5500 K"`` is ``"5500K"``)."""
    return bool(_setting_key(field, a) == _setting_key(field, b))


@dataclass(frozen=True)
class CameraStatus:
    """One camera's state; ``battery_pct`` and ``free_shots`` are ``None`` where the camera does not say."""

    serial: str
    connected: bool
    battery_pct: int | None = None
    free_shots: int | None = None
    settings: CameraSettings | None = None
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["settings"] = None if self.settings is None else self.settings.to_json()
        return d


@dataclass(frozen=True)
class FrameRef:
    """A frame the camera has taken and still holds (on its card or in its buffer)."""

    serial: str
    folder: str
    name: str
    capture_time: float  # epoch seconds: event arrival at the host, or the card's file time (module docstring)


@dataclass(frozen=True)
class Frame:
    """A downloaded frame: the encoded image bytes (JPEG for DSLRs; PNG/raw for machine-vision cameras)."""

    ref: FrameRef
    data: bytes
    mime: str = "image/jpeg"


@dataclass(frozen=True)
class ClockReading:
    """A camera's clock against the host's, read back right after :meth:`Camera.sync_clock` tried to set it.

    ``offset_s`` is camera clock minus host clock (s; the camera's wall time read as host local time, the way
    EXIF ``DateTimeOriginal`` is read), known to ± ``uncertainty_s``; ``was_set``: the clock took the time
    written to it (its read-back agrees), so the offset is that of the write; else it is what the whole-second
    read-back allows (± 0.5 s). ``widget``: the setting used. Built by :func:`clock_reading`.
    """

    offset_s: float
    uncertainty_s: float
    was_set: bool
    widget: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"offset_s": round(self.offset_s, 4), "uncertainty_s": round(self.uncertainty_s, 4),
                "was_set": self.was_set, "widget": self.widget}


def clock_reading(value: float, read_start: float, read_end: float, *, widget: str = "", sent: int | None = None,
                  set_start: float | None = None, set_end: float | None = None) -> ClockReading:
    """The offset of a camera clock from one whole-second read-back, and the write before it if there was one.

    ``value``: the camera's clock read between host times ``read_start`` and ``read_end`` (epoch s; a PTP date
    is whole seconds, so the clock was in ``[value, value + 1)``). ``sent``: the whole second written between
    ``set_start`` and ``set_end`` (None: no write, or the camera refused it). A body that took the write starts
    that second then (an RTC restarts its sub-second count on a write): its offset is ``sent`` minus the
    write's midpoint, good to half the write's duration — if the read-back agrees with that offset; else (the
    body ignored the write) the offset is the read-back's, ``value + 0.5 - read midpoint`` ± 0.5 s. A body that
    ignores the write but is within a second of it cannot be told from one that took it.
    """
    mid = (read_start + read_end) / 2
    if sent is not None and set_start is not None and set_end is not None:
        fine = sent - (set_start + set_end) / 2
        unc = (set_end - set_start) / 2 + 0.01
        if math.floor(read_start + fine - unc) <= value <= math.floor(read_end + fine + unc):
            return ClockReading(fine, unc, True, widget)
    return ClockReading(value + 0.5 - mid, 0.5 + (read_end - read_start) / 2, False, widget)


@runtime_checkable
class Camera(Protocol):
    """One camera. Every method may raise :class:`rig.errors.CameraError` (or a subclass) naming the camera."""

    serial: str
    #: USB bus (or network segment) the camera's transfers share bandwidth on; downloads are bounded per bus.
    bus: str

    def open(self) -> None:
        """Connect and verify the serial number; raises :class:`~rig.errors.CameraNotFound` if absent."""

    def status(self) -> CameraStatus:
        """Connection, battery, free shots and current settings."""

    def read_settings(self) -> CameraSettings: ...

    def apply_settings(self, settings: CameraSettings) -> None:
        """Push settings to the camera (only those that differ)."""

    def arm(self) -> None:
        """Prepare for a hardware trigger: drain stale events so the next frame event is this shot's."""

    def sync_clock(self) -> ClockReading | None:
        """Set the camera's clock to the host's where the body allows it, then read it back (at arm).

        None: the camera has no clock setting it can read (its frames' EXIF times cannot be trusted).
        """

    def software_trigger(self) -> None:
        """Take a picture without a trigger line (cameras whose config has no trigger channel)."""

    def wait_frame(self, timeout_s: float) -> FrameRef:
        """Block until the camera reports a new frame (FILE_ADDED); :class:`~rig.errors.CameraTimeout` else.

        The reference's ``capture_time`` is when the event reached the host: not an exposure time.
        """

    def download(self, ref: FrameRef) -> Frame: ...

    def delete(self, ref: FrameRef) -> None:
        """Delete a frame from the card (after it is safely stored)."""

    def list_frames(self) -> list[FrameRef]:
        """Frames still on the card (a restarted daemon fetches an interrupted shot's frames again)."""

    def keepalive(self) -> None:
        """A cheap call that stops an idle camera from sleeping."""

    def health(self) -> DeviceHealth: ...

    def close(self) -> None: ...


#: below this battery level a camera is reported not ok: a 66-camera shoot must not lose one camera mid-session.
LOW_BATTERY_PCT = 10


def camera_health(status: CameraStatus, *, label: str | None = None, low_battery_pct: int = LOW_BATTERY_PCT) -> DeviceHealth:
    """One :class:`DeviceHealth` from a :class:`CameraStatus`, the same rule for every backend.

    Not ok: disconnected (``state="missing"``), an error, the battery under ``low_battery_pct`` %, or no free
    shots (``state="error"``). ``label`` is the display name (default ``"camera <serial>"``; backends that know
    their rig position pass ``"camera 37 (SN4DA1C3)"``).
    """
    device = label or f"camera {status.serial}"
    details = {k: v for k, v in status.to_json().items() if k not in ("serial", "connected", "error")}
    if not status.connected:
        return DeviceHealth(device, False, "missing", status.error or "not connected", details)
    causes = []
    if status.error:
        causes.append(status.error)
    if status.battery_pct is not None and status.battery_pct < low_battery_pct:
        causes.append(f"battery {status.battery_pct} %")
    if status.free_shots is not None and status.free_shots <= 0:
        causes.append("card full (0 free shots)")
    if causes:
        return DeviceHealth(device, False, "error", "; ".join(causes), details)
    return DeviceHealth(device, True, "ready", None, details)
