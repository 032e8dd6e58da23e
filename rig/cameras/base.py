"""The camera protocol every backend (libgphoto2 DSLRs, Aravis machine-vision cameras, replay mocks) implements.

A camera is identified by its serial number, never by its port (ports change on replug). Calls on one camera
must come from one thread: :class:`rig.cameras.worker.CameraWorker` owns that thread. Times: capture times are
UNIX epoch seconds (float) as the host saw the frame arrive or as the camera stamped it; timeouts are seconds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Protocol, runtime_checkable

from rig.health import DeviceHealth

__all__ = ["LOW_BATTERY_PCT", "Camera", "CameraSettings", "CameraStatus", "Frame", "FrameRef", "camera_health"]


@dataclass(frozen=True)
class CameraSettings:
    """Exposure and storage settings, as the camera names them (``aperture="8"``, ``shutter="1/125"``)."""

    iso: int
    aperture: str
    shutter: str
    capture_target: str  # "card" or "ram"
    image_format: str  # "jpeg", "raw", "raw+jpeg"

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def differences(self, other: CameraSettings) -> dict[str, tuple[Any, Any]]:
        """``{field: (self value, other value)}`` for every field that differs."""
        a, b = asdict(self), asdict(other)
        return {k: (a[k], b[k]) for k in a if a[k] != b[k]}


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
    capture_time: float  # epoch seconds


@dataclass(frozen=True)
class Frame:
    """A downloaded frame: the encoded image bytes (JPEG for DSLRs; PNG/raw for machine-vision cameras)."""

    ref: FrameRef
    data: bytes
    mime: str = "image/jpeg"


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

    def software_trigger(self) -> None:
        """Take a picture without a trigger line (cameras whose config has no trigger channel)."""

    def wait_frame(self, timeout_s: float) -> FrameRef:
        """Block until the camera reports a new frame (FILE_ADDED); :class:`~rig.errors.CameraTimeout` else."""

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
