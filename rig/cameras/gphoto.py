"""DSLRs through libgphoto2 (python-gphoto2 2.6): one :class:`GPhotoCamera` per body, found by serial number.

Why by serial: USB port paths (``usb:001,014``) change whenever a cable is replugged or a hub re-enumerates,
so :meth:`GPhotoCamera.open` treats its ``port`` only as a hint (the rig's persisted port map,
:mod:`rig.cameras.ports`), then tries the ports libgphoto2 detects and keeps the one whose PTP serial number
(config widget ``serialnumber``/``eosserialnumber``, else the summary's ``Serial Number:`` line) is ours.
Serials are compared case-insensitively with leading zeros stripped (Canon pads the PTP serial with zeros that
are not printed on the body). The cameras of a rig share one enumeration (:class:`GPhotoPorts`: one autodetect
for all that open together, a lock per port, the serials probes found); probes skip ports that another
:class:`GPhotoCamera` here holds open. Once open, a camera's ``port_path`` is its sysfs port (``1-2.3``) and
its ``bus`` the USB bus that path is on (``usb1``), not the config's label.

Settings (:class:`~rig.cameras.base.CameraSettings`) map to config widgets whose names vary by vendor; each
field tries its known names in order (:data:`SETTING_WIDGETS`). Values are normalised so that a rig config
reads the same on every body: aperture ``"8"`` (no ``f/``), shutter ``"1/125"`` or seconds (``"2"``, ``"0.3"``),
ISO an int (0: Auto, or no ISO setting), capture target ``"card"``/``"ram"``, image format
``"jpeg"``/``"raw"``/``"raw+jpeg"``. A field the body has no widget for reads as ``0``/``""`` (the image format
falls back to the device's capture formats when those are JPEG only); :meth:`GPhotoCamera.apply_settings`
pushes what it can and then raises one :class:`~rig.errors.CameraUnsupported` naming every field it could not
set and why. Every libgphoto2 error becomes a :class:`~rig.errors.CameraError` naming the serial and what
failed (USB I/O errors: :class:`~rig.errors.CameraDisconnected`, timeouts:
:class:`~rig.errors.CameraTimeout`, unsupported operations: :class:`~rig.errors.CameraUnsupported`).

Clock (:meth:`GPhotoCamera.sync_clock`, at arm): the body's date widget (:data:`CLOCK_WIDGETS`: ``datetime``,
a PTP ``DateTime`` string libgphoto2 converts to and from epoch seconds in host local time; Canon's
``datetimeutc`` where ``datetime`` is missing) is set to the host's time and read back. The read-back offset
is what the frames' EXIF times are corrected with; a whole-second PTP date makes it known to about ±0.5 s.

Event times: :meth:`GPhotoCamera.wait_frame` stamps a frame with the host's arrival time of the FILE_ADDED
event. That is bookkeeping only: with many cameras on shared USB buses the events arrive over seconds, so it
is never used to check that the cameras fired together (:mod:`capture.sync`).

What libgphoto2's virtual camera (python-gphoto2 2.6.4, libgphoto2 2.5.34, ``VCAMERADIR``) really does, as
the contract tests in ``tests/rig/test_gphoto.py`` pin it: its files are byte copies of the first JPEG of
``VCAMERADIR`` (no EXIF added: whatever the source holds, it keeps); their file time is the source file's
``mtime``, not the capture's; ``trigger_capture`` reports FOLDER_ADDED (first time), FILE_ADDED, then
CAPTURE_COMPLETE about 0.1 s later; the ``datetime`` widget accepts a new value and ignores it (it always
reads the host's UTC clock, whole seconds).

A :class:`GPhotoCamera` is not thread-safe: drive it from its :class:`~rig.cameras.worker.CameraWorker`.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from types import ModuleType
from typing import Any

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
from rig.cameras.ports import SYSFS_USB, bus_of_path, usb_port_path
from rig.errors import CameraDisconnected, CameraError, CameraNotFound, CameraTimeout, CameraUnsupported
from rig.health import DeviceHealth

__all__ = ["CLOCK_WIDGETS", "OPTIONAL_WIDGETS", "SETTING_WIDGETS", "GPhotoCamera", "GPhotoPorts", "discover_gphoto_cameras",
           "shared_ports"]

log = logging.getLogger(__name__)

#: config widget names tried, in order, for each setting (Canon EOS, Nikon, Sony, generic PTP)
SETTING_WIDGETS: dict[str, tuple[str, ...]] = {
    "iso": ("iso", "isospeed", "exposureindex"),
    "aperture": ("aperture", "f-number", "fnumber"),
    "shutter": ("shutterspeed", "shutterspeed2", "exposuretime"),
    "capture_target": ("capturetarget",),
    "image_format": ("imageformat", "imagequality", "imageformatsd", "imageformatcf"),
}
#: widgets of the optional settings (:data:`~rig.cameras.base.OPTIONAL_SETTINGS`), as libgphoto2's ptp2 driver
#: (``camlibs/ptp2/config.c``) names them: Canon EOS ``whitebalance`` + ``colortemperature`` (Kelvin),
#: ``picturestyle``, ``focusmode``, ``drivemode`` (generic PTP: ``capturemode``); the image quality is part of the
#: image-format choice (Canon ``imageformat`` "Large Fine JPEG", Nikon ``imagequality`` "JPEG Fine")
OPTIONAL_WIDGETS: dict[str, tuple[str, ...]] = {
    "white_balance": ("whitebalance",),
    "picture_style": ("picturestyle",),
    "focus_mode": ("focusmode",),
    "drive_mode": ("drivemode", "capturemode"),
}
COLOUR_TEMPERATURE_WIDGETS = ("colortemperature",)
#: Canon EOS custom functions (one text widget, ``"<size>,<count>,...,<id>,<n>,<value>,..."``); mirror lock-up is
#: function ``0x60f`` on the bodies that have it (``...,60f,1,1`` on, ``...,60f,1,0`` off)
CUSTOM_FUNCTIONS_WIDGET = "customfuncex"
_MIRROR_LOCKUP = re.compile(r"(?<![0-9a-fA-F])60f,1,([01])(?![0-9])")
SERIAL_WIDGETS = ("serialnumber", "eosserialnumber")
BATTERY_WIDGETS = ("batterylevel",)
#: the body's clock, tried in order: PTP DateTime (host local time, like EXIF), then Canon's UTC clock
CLOCK_WIDGETS = ("datetime", "datetimeutc")
#: words some bodies report instead of a percentage (Canon's "Low" is its last warning: flag it like 5 %)
BATTERY_WORDS = {"full": 100, "normal": 60, "half": 50, "low": 5, "empty": 0}

# libgphoto2 result codes (gphoto2-port-result.h / gphoto2-result.h): stable across versions
_DISCONNECT_CODES = {-7, -34, -35, -51, -52}  # I/O, read, write, clear halt, device not found on USB
_TIMEOUT_CODES = {-10}
_UNSUPPORTED_CODES = {-6}
_NOT_FOUND_CODES = {-5, -105}  # unknown port, model not found
_BUSY_CODES = {-53, -60, -110}  # USB claim failed, port locked, camera busy

#: the open GPhotoCameras of this process (weak: a camera dropped without close() does not hold its port forever)
_OPEN: weakref.WeakSet[GPhotoCamera] = weakref.WeakSet()
_OPEN_LOCK = threading.Lock()  # cameras open and close on their own threads, in parallel


def _claimed_ports(gp: ModuleType) -> dict[str, str]:
    """``{port: serial}`` held open by GPhotoCameras of this process using the library ``gp``."""
    with _OPEN_LOCK:
        cams = list(_OPEN)
    return {c.port: c.serial for c in cams if c._cam is not None and c._gp is gp and c.port}


def _load_gp(gp_module: ModuleType | None) -> ModuleType:
    if gp_module is not None:
        return gp_module
    import gphoto2  # deferred: importing it reads VCAMERADIR/IOLIBS, and hosts without cameras never need it

    return gphoto2


def _norm_serial(serial: str) -> str:
    s = str(serial).strip().upper().lstrip("0")
    return s or "0"


# ---------------------------------------------------------------------------------------------- value parsing
def _num(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def normalise_aperture(value: str) -> str:
    """``"f/5.6"``, ``"F5.6"``, ``"5.6"`` → ``"5.6"``; ``"f/8"`` → ``"8"``; non-numeric values unchanged."""
    text = str(value).strip()
    bare = re.sub(r"^[fF]/?\s*", "", text)
    v = _num(bare)
    return f"{v:g}" if v is not None else text


def shutter_seconds(value: str) -> float | None:
    """Exposure time in seconds of ``"1/125"``, ``"1/125s"``, ``"0.0050s"``, ``"2"``, ``'1"3'`` (1.3 s); None for bulb etc."""
    text = str(value).strip().lower().rstrip("s").strip()
    m = re.fullmatch(r"(\d+)\s*/\s*(\d+(?:\.\d+)?)", text)
    if m:
        den = float(m.group(2))
        return float(m.group(1)) / den if den else None
    m = re.fullmatch(r'(\d+)"(\d+)?', text)
    if m:
        return float(f"{m.group(1)}.{m.group(2) or 0}")
    return _num(text)


def normalise_shutter(value: str) -> str:
    """Canonical shutter string: ``"1/N"`` when the time is within 3 % of one N-th of a second, else seconds."""
    text = str(value).strip()
    if re.fullmatch(r"1/\d+", text):
        return text
    sec = shutter_seconds(text)
    if sec is None or sec <= 0:
        return text
    if sec < 1.0:
        n = round(1.0 / sec)
        if n >= 1 and abs(1.0 / n - sec) <= 0.03 * sec:
            return f"1/{n}"
    return f"{sec:g}"


def normalise_iso(value: str) -> int:
    """``"ISO 100"``/``"100"`` → 100; ``"Auto"`` and anything without digits → 0."""
    m = re.search(r"\d+", str(value))
    return int(m.group(0)) if m and "auto" not in str(value).lower() else 0


def classify_format(value: str) -> str | None:
    """``"jpeg"``, ``"raw"`` or ``"raw+jpeg"`` for a vendor's image-format choice, None when unrecognised."""
    v = str(value).lower()
    raw = any(k in v for k in ("raw", "nef", "cr2", "cr3", "arw", "orf", "dng"))
    jpeg = any(k in v for k in ("jpeg", "jpg", "fine", "normal", "basic", "standard", "extra fine"))
    if raw and (jpeg or "+" in v):
        return "raw+jpeg"
    if raw:
        return "raw"
    if jpeg:
        return "jpeg"
    return None


_FORMAT_WORDS = {"raw", "jpeg", "jpg", "+", "cr2", "cr3", "nef", "arw", "orf", "dng", "crw"}


def jpeg_quality(value: str) -> str:
    """The JPEG size and quality of an image-format choice, its RAW/JPEG words removed: ``"RAW + Large Fine JPEG"``
    → ``"Large Fine"``, ``"JPEG Fine"`` → ``"Fine"``, ``"RAW"`` → ``""`` (no JPEG)."""
    words = str(value).replace("+", " + ").split()
    return " ".join(w for w in words if w.lower() not in _FORMAT_WORDS)


def _has_quality(choice: str, quality: str | None) -> bool:
    return quality is None or jpeg_quality(choice).lower().split() == str(quality).lower().split()


def kelvin(value: str | None) -> int | None:
    """5500 for ``"5500K"``/``"5500 K"``; None for a preset name."""
    if value is None:
        return None
    m = re.fullmatch(r"\s*(\d{4,5})\s*[kK]\s*", str(value))
    return int(m.group(1)) if m else None


def classify_target(value: str) -> str | None:
    """``"card"`` or ``"ram"`` for a capture-target choice (``"Memory card"``, ``"Internal RAM"``, ``"sdram"``)."""
    v = str(value).lower()
    if "card" in v:
        return "card"
    if "ram" in v:
        return "ram"
    return None


def parse_battery(value: str) -> int | None:
    """``"50%"`` → 50; Canon's words (:data:`BATTERY_WORDS`) → their level; None when unreadable."""
    text = str(value).strip().lower()
    m = re.search(r"(\d+)\s*%?", text)
    if m:
        return max(0, min(100, int(m.group(1))))
    return BATTERY_WORDS.get(text)


_MIME = {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".cr2": "image/x-canon-cr2", ".cr3": "image/x-canon-cr3",
         ".nef": "image/x-nikon-nef", ".arw": "image/x-sony-arw", ".dng": "image/x-adobe-dng", ".png": "image/png"}


def _mime(name: str) -> str:
    dot = name.rfind(".")
    return _MIME.get(name[dot:].lower(), "application/octet-stream") if dot >= 0 else "application/octet-stream"


# ---------------------------------------------------------------------------------------------- widgets
class _Tree:
    """The config widget tree of one ``get_config`` call, looked up by name."""

    def __init__(self, gp: ModuleType, root: Any) -> None:
        self.gp = gp
        self.root = root

    def find(self, names: Iterable[str]) -> Any | None:
        for name in names:
            try:
                w = self.root.get_child_by_name(name)
            except self.gp.GPhoto2Error:
                continue
            if w is not None:
                return w
        return None

    @staticmethod
    def choices(widget: Any) -> list[str]:
        try:
            return [widget.get_choice(i) for i in range(widget.count_choices())]
        except Exception:  # not a radio/menu widget: no choice list
            return []


def _match_choice(field: str, wanted: Any, choices: list[str], current: str, *, quality: str | None = None) -> str | None:
    """The widget choice that means ``wanted`` for ``field`` (None if the camera offers none); an image format's
    choice also has the JPEG ``quality`` when that is given."""
    if field == "iso":
        exact = [c for c in choices if normalise_iso(c) == int(wanted) and ("auto" in c.lower()) == (int(wanted) == 0)]
        return exact[0] if exact else None
    if field == "aperture":
        w = normalise_aperture(str(wanted))
        wv = _num(w)
        for c in choices:
            cv = _num(normalise_aperture(c))
            if normalise_aperture(c) == w or (wv is not None and cv is not None and abs(cv - wv) <= 1e-6 * max(1.0, wv)):
                return c
        return None
    if field == "shutter":
        ws = shutter_seconds(str(wanted))
        if ws is None:
            return next((c for c in choices if c.strip().lower() == str(wanted).strip().lower()), None)
        best, best_err = None, 0.0
        for c in choices:
            cs = shutter_seconds(c)
            if cs is not None and abs(cs - ws) <= 0.03 * ws and (best is None or abs(cs - ws) < best_err):
                best, best_err = c, abs(cs - ws)
        return best
    if field == "capture_target":
        return next((c for c in choices if classify_target(c) == wanted), None)
    if field == "image_format":
        matching = [c for c in choices if classify_format(c) == wanted and _has_quality(c, quality)]
        if not matching:
            return None
        if current in matching:
            return current
        # best JPEG quality first: "Large Fine JPEG", "JPEG Fine", "NEF+Fine" before "Small Normal" or "Basic"
        def rank(c: str) -> tuple[int, int]:
            lc = c.lower()
            return (0 if "fine" in lc or "extra" in lc else 1, 0 if "large" in lc or lc.startswith("l ") else 1)

        return sorted(matching, key=rank)[0]
    if field in OPTIONAL_WIDGETS:  # picture style, focus, drive, white-balance preset: the body's own words
        return next((c for c in choices if same_setting(field, c, wanted)), None)
    raise KeyError(field)


# ---------------------------------------------------------------------------------------------- the camera
class GPhotoCamera:
    """One DSLR through libgphoto2 (implements :class:`~rig.cameras.base.Camera`).

    Args:
        serial: the body's serial number, as the rig config names it.
        port: last known port (``"usb:001,014"``), tried first; None scans every port.
        bus: the USB bus (controller) whose bandwidth this camera's downloads share.
        gp_module: the ``gphoto2`` module (tests pass a fake; default imports python-gphoto2).
        position: rig position, only for display names in health records.
        ports: the enumeration shared by the cameras of one rig (default: one per ``gphoto2`` module).
        open_timeout_s: :meth:`open` gives up searching after this long (None: it probes every port).

    ``bus`` is the config's label until the camera is open; then the USB bus its port path is on (``usb1``),
    where the host's sysfs shows it.
    """

    def __init__(
        self, serial: str, *, port: str | None = None, bus: str = "usb0", gp_module: ModuleType | None = None,
        position: int | None = None, ports: GPhotoPorts | None = None, open_timeout_s: float | None = None,
    ) -> None:
        self.serial = str(serial)
        self.port = port
        #: the sysfs port path of ``port`` once open (``"1-2.3"``; None where sysfs does not show it)
        self.port_path: str | None = None
        self.bus = bus
        self.ports = ports
        self.open_timeout_s = open_timeout_s
        self.position = position
        self.model: str | None = None
        self._gp_module = gp_module
        self._gp: ModuleType | None = None
        self._cam: Any | None = None
        self._capture_formats: tuple[str, ...] = ()
        self._pending: deque[FrameRef] = deque()
        self._seen: set[tuple[str, str]] = set()
        self.unsupported_settings: dict[str, str] = {}

    # ------------------------------------------------------------------ plumbing
    @property
    def gp(self) -> ModuleType:
        if self._gp is None:
            self._gp = _load_gp(self._gp_module)
        return self._gp

    @property
    def label(self) -> str:
        return f"camera {self.position} ({self.serial})" if self.position is not None else f"camera {self.serial}"

    def _fail(self, what: str, exc: Exception) -> CameraError:
        code = getattr(exc, "code", None)
        text = f"{what} failed: {exc}"
        if code in _DISCONNECT_CODES:
            self._drop()
            return CameraDisconnected(self.serial, f"{text} (camera disconnected from {self.port})")
        if code in _TIMEOUT_CODES:
            return CameraTimeout(self.serial, text)
        if code in _UNSUPPORTED_CODES:
            return CameraUnsupported(self.serial, text, unsupported={what: "not supported by this camera"})
        if code in _NOT_FOUND_CODES:
            return CameraNotFound(self.serial, text)
        if code in _BUSY_CODES:
            return CameraError(self.serial, f"{text} (camera busy or claimed by another program)")
        return CameraError(self.serial, text)

    def _call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except self.gp.GPhoto2Error as exc:
            raise self._fail(what, exc) from exc

    def _camera(self) -> Any:
        if self._cam is None:
            raise CameraDisconnected(self.serial, "not open (call open() first)")
        return self._cam

    def _drop(self) -> None:
        """Forget a camera that stopped answering; exit() on a dead session can crash libgphoto2, so skip it."""
        self._cam = None
        with _OPEN_LOCK:
            _OPEN.discard(self)

    def forget(self) -> None:
        """The camera was unplugged: drop its session without talking to it (a later :meth:`open` re-binds it)."""
        self._drop()

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        """Find the camera by serial (port hint first, then every detected port), start a PTP session.

        One enumeration serves every camera opening at the same time (:class:`GPhotoPorts`); ports are probed
        under a lock each, not one lock for all, so 66 cameras open in parallel and a slow one holds up only
        its own port. With ``open_timeout_s`` set the search stops at that deadline (:class:`CameraTimeout`;
        the rig retries it later).
        """
        if self._cam is not None:
            return
        gp = self.gp
        want = _norm_serial(self.serial)
        seen: dict[str, str] = {}
        summary = ""
        ports_db = self.ports or shared_ports(gp)
        deadline = None if self.open_timeout_s is None else time.monotonic() + float(self.open_timeout_s)
        try:
            detected = ports_db.detect()
        except gp.GPhoto2Error as exc:
            raise CameraError(self.serial, f"USB port scan failed: {exc}") from exc
        ports = ports_db.candidates(want, self.port, detected)
        if self.port and self.port not in {p for _, p in detected}:
            try:  # the hint is not in the (shared, possibly seconds old) scan: it may have just been plugged in
                detected = ports_db.detect(fresh=True)
            except gp.GPhoto2Error as exc:
                raise CameraError(self.serial, f"USB port scan failed: {exc}") from exc
            ports = ports_db.candidates(want, self.port, detected)
        for port in ports:
            if deadline is not None and time.monotonic() > deadline:
                raise CameraTimeout(self.serial, f"not found within {self.open_timeout_s:g} s "
                                                 f"({len(seen)} of {len(ports)} port(s) probed)")
            claimed = _claimed_ports(gp)
            if port in claimed:
                if _norm_serial(claimed[port]) == want:
                    raise CameraError(self.serial, f"already open on {port} by another GPhotoCamera of this process")
                seen[port] = claimed[port]
                continue
            with ports_db.port_lock(port):
                held = _claimed_ports(gp)
                if port in held:  # another camera bound it while we waited for the port
                    seen[port] = held[port]
                    continue
                try:
                    cam, serial, text = _probe(gp, port)
                except gp.GPhoto2Error as exc:
                    seen[port] = f"unreadable ({exc})"
                    continue
                ports_db.identified(port, serial)
                if _norm_serial(serial) != want:
                    seen[port] = serial
                    _exit_quietly(cam)
                    continue
                if self.port and port != self.port:
                    log.info("camera %s moved from %s to %s", self.serial, self.port, port)
                self.port = port
                self._cam = cam
                summary = text
                with _OPEN_LOCK:
                    _OPEN.add(self)
                break
        if self._cam is None:
            found = ", ".join(f"{p}: {s}" for p, s in seen.items()) or "no camera detected"
            raise CameraNotFound(self.serial, f"no camera with this serial on {len(ports)} port(s) ({found})")
        self.port_path = usb_port_path(self.port or "", sysfs=ports_db.sysfs)
        self.bus = bus_of_path(self.port_path) or self.bus
        self.model = getattr(self._call("read abilities", self._cam.get_abilities), "model", None)
        self._capture_formats = _capture_formats(summary)
        self._pending.clear()
        self._seen.clear()
        log.info("camera %s open on %s (%s)", self.serial, self.port, self.model)

    def close(self) -> None:
        """End the PTP session (idempotent)."""
        cam = self._cam
        if cam is None:
            return
        self._drop()
        _exit_quietly(cam)

    # ------------------------------------------------------------------ status and settings
    def _tree(self) -> _Tree:
        return _Tree(self.gp, self._call("read config", self._camera().get_config))

    def _settings_from(self, tree: _Tree) -> CameraSettings:
        values: dict[str, Any] = {}
        self.unsupported_settings = {}
        for field, names in SETTING_WIDGETS.items():
            w = tree.find(names)
            raw = "" if w is None else str(w.get_value())
            if w is None:
                self.unsupported_settings[field] = f"no widget ({', '.join(names)})"
            if field == "iso":
                values[field] = normalise_iso(raw)
            elif field == "aperture":
                values[field] = normalise_aperture(raw) if raw else ""
            elif field == "shutter":
                values[field] = normalise_shutter(raw) if raw else ""
            elif field == "capture_target":
                values[field] = classify_target(raw) or raw
            else:
                fmt = classify_format(raw) if raw else None
                if w is None and self._capture_formats and all(f == "JPEG" for f in self._capture_formats):
                    fmt = "jpeg"  # no format widget, but the body can only capture JPEG
                    del self.unsupported_settings[field]
                values[field] = fmt or raw
        values.update(self._optional_from(tree))
        return CameraSettings(**values)

    def _optional_from(self, tree: _Tree) -> dict[str, Any]:
        """The optional settings the body has (None where it has no such widget)."""
        out: dict[str, Any] = {}
        for field, names in OPTIONAL_WIDGETS.items():
            w = tree.find(names)
            out[field] = None if w is None else str(w.get_value())
        wb = out["white_balance"]
        if wb is not None and "temperature" in wb.lower():
            t = tree.find(COLOUR_TEMPERATURE_WIDGETS)
            k = None if t is None else _num(str(t.get_value()))
            out["white_balance"] = f"{int(k)}K" if k else wb
        fmt = tree.find(SETTING_WIDGETS["image_format"])
        out["image_quality"] = (jpeg_quality(str(fmt.get_value())) or None) if fmt is not None else None
        cf = tree.find((CUSTOM_FUNCTIONS_WIDGET,))
        m = None if cf is None else _MIRROR_LOCKUP.search(str(cf.get_value()))
        out["mirror_lockup"] = None if m is None else m.group(1) == "1"
        return out

    def read_settings(self) -> CameraSettings:
        return self._settings_from(self._tree())

    def apply_settings(self, settings: CameraSettings) -> None:
        """Push the fields that differ; then raise :class:`CameraUnsupported` for any that could not be set."""
        tree = self._tree()
        current = self._settings_from(tree)
        wanted = settings.to_json()
        changed: list[str] = []
        problems: dict[str, str] = {}
        differ = settings.differences(current)
        if "image_quality" in differ:  # the quality is a part of the image-format choice
            differ.setdefault("image_format", (settings.image_format, current.image_format))
        for field, (want, have) in differ.items():
            if field == "image_quality":
                continue
            if field in OPTIONAL_SETTINGS:
                self._apply_optional(tree, field, want, have, changed, problems)
                continue
            w = tree.find(SETTING_WIDGETS[field])
            if w is None:
                problems[field] = f"camera has no {field} setting (tried widgets {', '.join(SETTING_WIDGETS[field])})"
                continue
            choices = tree.choices(w)
            quality = settings.image_quality if field == "image_format" else None
            choice = _match_choice(field, want, choices, str(w.get_value()), quality=quality)
            if choice is None:
                what = f"{want!r}" + (f" with quality {quality!r}" if quality else "")
                problems[field] = f"{what} is not offered (choices: {', '.join(choices) or 'none'})"
                continue
            if w.get_readonly():
                problems[field] = f"widget {w.get_name()} is read-only (now {have!r})"
                continue
            self._call(f"set {field}", w.set_value, choice)
            changed.append(f"{field}={choice}")
        if changed:
            self._call("push settings " + ", ".join(changed), self._camera().set_config, tree.root)
            log.info("camera %s: applied %s", self.serial, ", ".join(changed))
        if problems:
            detail = "; ".join(f"{k}={wanted[k]!r}: {v}" for k, v in problems.items())
            done = f" (applied {', '.join(changed)})" if changed else ""
            raise CameraUnsupported(self.serial, f"cannot apply {detail}{done}", unsupported=problems)

    def _apply_optional(self, tree: _Tree, field: str, want: Any, have: Any, changed: list[str],
                        problems: dict[str, str]) -> None:
        """Set one optional setting in ``tree`` (not yet pushed), or say in ``problems`` why the body cannot."""
        def put(w: Any, value: Any, what: str) -> bool:
            if w.get_readonly():
                problems[field] = f"widget {w.get_name()} is read-only (now {have!r})"
                return False
            self._call(f"set {what}", w.set_value, value)
            changed.append(f"{w.get_name()}={value}")
            return True

        if field == "mirror_lockup":
            w = tree.find((CUSTOM_FUNCTIONS_WIDGET,))
            text = "" if w is None else str(w.get_value())
            if w is None or not _MIRROR_LOCKUP.search(text):
                problems[field] = "this model has no mirror lock-up custom function (customfuncex 0x60f)"
                return
            put(w, _MIRROR_LOCKUP.sub(f"60f,1,{1 if want else 0}", text, count=1), "mirror lock-up")
            return
        names = OPTIONAL_WIDGETS[field]
        w = tree.find(names)
        if w is None:
            problems[field] = f"camera has no {field} setting (tried widgets {', '.join(names)})"
            return
        choices = tree.choices(w)
        k = kelvin(want) if field == "white_balance" else None
        if k is not None:
            preset = next((c for c in choices if "temperature" in c.lower()), None)
            t = tree.find(COLOUR_TEMPERATURE_WIDGETS)
            if preset is None or t is None:
                problems[field] = (f"{want!r}: the camera has no colour-temperature white balance "
                                   f"(choices: {', '.join(choices) or 'none'})")
                return
            t_choices = tree.choices(t)
            value: Any = next((c for c in t_choices if _num(c) == k), None) if t_choices else str(k)
            if value is None:
                problems[field] = f"{want!r} is not offered (colour temperatures: {', '.join(t_choices)})"
                return
            if str(w.get_value()) != preset and not put(w, preset, "white balance"):
                return
            put(t, value, "colour temperature")
            return
        choice = _match_choice(field, want, choices, str(w.get_value()))
        if choice is None:
            problems[field] = f"{want!r} is not offered (choices: {', '.join(choices) or 'none'})"
            return
        put(w, choice, field.replace("_", " "))

    def _battery(self, tree: _Tree) -> int | None:
        w = tree.find(BATTERY_WIDGETS)
        return None if w is None else parse_battery(str(w.get_value()))

    def _free_shots(self) -> int | None:
        gp = self.gp
        try:
            infos = self._camera().get_storageinfo()
        except gp.GPhoto2Error as exc:
            if getattr(exc, "code", None) in _UNSUPPORTED_CODES:
                return None
            raise self._fail("read storage info", exc) from exc
        counts = [int(s.freeimages) for s in infos if int(s.fields) & int(gp.GP_STORAGEINFO_FREESPACEIMAGES)]
        return sum(counts) if counts else None

    def status(self) -> CameraStatus:
        """Never raises for a lost camera: that is ``connected=False`` with the reason in ``error``."""
        if self._cam is None:
            return CameraStatus(self.serial, False, error="not open")
        try:
            tree = self._tree()
            settings = self._settings_from(tree)
            return CameraStatus(self.serial, True, self._battery(tree), self._free_shots(), settings)
        except CameraDisconnected as exc:
            return CameraStatus(self.serial, False, error=exc.problem)
        except CameraError as exc:
            return CameraStatus(self.serial, self._cam is not None, error=exc.problem)

    def health(self) -> DeviceHealth:
        return camera_health(self.status(), label=self.label)

    # ------------------------------------------------------------------ capture
    def arm(self) -> None:
        """Drain queued events (up to 2 s / 500 events) so the next FILE_ADDED is this shot's."""
        gp = self.gp
        cam = self._camera()
        self._pending.clear()
        self._seen.clear()
        deadline = time.monotonic() + 2.0
        for _ in range(500):
            kind, data = self._call("drain events", cam.wait_for_event, 10)
            if kind == gp.GP_EVENT_TIMEOUT or time.monotonic() > deadline:
                return
            if kind == gp.GP_EVENT_FILE_ADDED:
                log.warning("camera %s: stale frame %s/%s left on the card before arming", self.serial, data.folder, data.name)

    def sync_clock(self) -> ClockReading | None:
        """Set the date widget (:data:`CLOCK_WIDGETS`) to the host's time, read it back; None without one.

        A body that refuses the new time (read-only widget, unsupported) is still read back: the offset is
        what corrects its EXIF times (:func:`~rig.cameras.base.clock_reading`: the write's offset when the
        read-back agrees with it, else the whole-second read-back's, ± 0.5 s).
        """
        cam = self._camera()
        gp = self.gp
        for name in CLOCK_WIDGETS:
            try:
                widget = cam.get_single_config(name)
            except gp.GPhoto2Error as exc:
                if getattr(exc, "code", None) in _DISCONNECT_CODES:
                    raise self._fail("read the clock", exc) from exc
                continue
            sent: int | None = None
            set_start = set_end = 0.0
            if not widget.get_readonly():
                try:
                    set_start = time.time()
                    widget.set_value(int(set_start))
                    cam.set_single_config(name, widget)
                    set_end = time.time()
                    sent = int(set_start)
                except gp.GPhoto2Error as exc:
                    if getattr(exc, "code", None) in _DISCONNECT_CODES:
                        raise self._fail("set the clock", exc) from exc
                    log.warning("camera %s: cannot set its clock (%s): %s", self.serial, name, exc)
            t0 = time.time()
            value = self._call("read the clock", cam.get_single_config, name).get_value()
            t1 = time.time()
            try:
                cam_s = float(value)
            except (TypeError, ValueError):
                log.warning("camera %s: clock widget %s reads %r, not a time", self.serial, name, value)
                return None
            return clock_reading(cam_s, t0, t1, widget=name, sent=sent, set_start=set_start, set_end=set_end)
        return None

    def software_trigger(self) -> None:
        """Release the shutter over USB: ``trigger_capture`` (frame reported by event) or ``capture``."""
        gp = self.gp
        cam = self._camera()
        ops = int(getattr(self._call("read abilities", cam.get_abilities), "operations", 0))
        if ops & int(gp.GP_OPERATION_TRIGGER_CAPTURE):
            self._call("trigger capture", cam.trigger_capture)
        elif ops & int(gp.GP_OPERATION_CAPTURE_IMAGE):
            path = self._call("capture", cam.capture, gp.GP_CAPTURE_IMAGE)
            self._pending.append(FrameRef(self.serial, path.folder, path.name, time.time()))
        else:
            raise CameraUnsupported(
                self.serial, "camera cannot capture over USB", unsupported={"capture": "no capture operation"}
            )

    def wait_frame(self, timeout_s: float) -> FrameRef:
        """The next new file: a FILE_ADDED event (or a ``capture`` result); capture time = host arrival time."""
        gp = self.gp
        cam = self._camera()
        deadline = time.monotonic() + float(timeout_s)
        while True:
            while self._pending:
                ref = self._pending.popleft()
                if (ref.folder, ref.name) not in self._seen:
                    self._seen.add((ref.folder, ref.name))
                    return ref
            remaining_ms = int((deadline - time.monotonic()) * 1000)
            if remaining_ms <= 0:
                raise CameraTimeout(self.serial, f"no new frame within {timeout_s:g} s")
            kind, data = self._call("wait for event", cam.wait_for_event, min(remaining_ms, 1000))
            if kind == gp.GP_EVENT_FILE_ADDED:
                self._pending.append(FrameRef(self.serial, data.folder, data.name, time.time()))

    def download(self, ref: FrameRef) -> Frame:
        gp = self.gp
        f = self._call(f"download {ref.folder}/{ref.name}", self._camera().file_get, ref.folder, ref.name, gp.GP_FILE_TYPE_NORMAL)
        data = bytes(memoryview(self._call(f"read {ref.name}", f.get_data_and_size)))
        return Frame(ref, data, _mime(ref.name))

    def delete(self, ref: FrameRef) -> None:
        self._call(f"delete {ref.folder}/{ref.name}", self._camera().file_delete, ref.folder, ref.name)

    def list_frames(self) -> list[FrameRef]:
        """Every file on the camera's storages (recursive walk); capture time from the camera's file time."""
        gp = self.gp
        cam = self._camera()
        out: list[FrameRef] = []
        todo = ["/"]
        while todo:
            folder = todo.pop()
            files = self._call(f"list files in {folder}", cam.folder_list_files, folder)
            for i in range(files.count()):
                name = files.get_name(i)
                info = self._call(f"read info of {folder}/{name}", cam.file_get_info, folder, name)
                mtime = float(info.file.mtime) if int(info.file.fields) & int(gp.GP_FILE_INFO_MTIME) else 0.0
                out.append(FrameRef(self.serial, folder, name, mtime))
            subs = self._call(f"list folders in {folder}", cam.folder_list_folders, folder)
            base = folder.rstrip("/")
            todo.extend(f"{base}/{subs.get_name(i)}" for i in range(subs.count()))
        return sorted(out, key=lambda r: (r.capture_time, r.folder, r.name))

    def keepalive(self) -> None:
        """Read one small widget (battery level, else the serial number): cheap, and it resets the sleep timer."""
        tree_names = BATTERY_WIDGETS + SERIAL_WIDGETS
        cam = self._camera()
        last: Exception | None = None
        for name in tree_names:
            try:
                cam.get_single_config(name)
                return
            except self.gp.GPhoto2Error as exc:
                if getattr(exc, "code", None) in _DISCONNECT_CODES:
                    raise self._fail("keep-alive", exc) from exc
                last = exc
        raise self._fail("keep-alive", last) if last else CameraError(self.serial, "keep-alive failed")


# ---------------------------------------------------------------------------------------------- discovery
def _autodetect(gp: ModuleType) -> list[tuple[str, str]]:
    found = gp.Camera.autodetect()
    return [(found.get_name(i), found.get_value(i)) for i in range(found.count())]


def _probe(gp: ModuleType, port: str) -> tuple[Any, str, str]:
    """Start a session on ``port``; ``(camera, serial, summary text)``. Raises GPhoto2Error."""
    ports = gp.PortInfoList()
    ports.load()
    idx = ports.lookup_path(port)
    if idx < 0:
        raise gp.GPhoto2Error(idx)
    cam = gp.Camera()
    cam.set_port_info(ports[idx])
    cam.init()
    try:
        summary = str(cam.get_summary())
        serial = _serial_of(gp, cam, summary)
    except gp.GPhoto2Error:
        _exit_quietly(cam)
        raise
    return cam, serial, summary


def _serial_of(gp: ModuleType, cam: Any, summary: str) -> str:
    tree = _Tree(gp, cam.get_config())
    w = tree.find(SERIAL_WIDGETS)
    if w is not None and str(w.get_value()).strip():
        return str(w.get_value()).strip()
    m = re.search(r"Serial Number:\s*(\S+)", summary)
    return m.group(1) if m else ""


def _capture_formats(summary: str) -> tuple[str, ...]:
    m = re.search(r"Capture Formats:\s*(.+)", summary)
    return tuple(f.strip() for f in m.group(1).split(",") if f.strip()) if m else ()


def _exit_quietly(cam: Any) -> None:
    try:
        cam.exit()
    except Exception as exc:  # the session is being abandoned either way
        log.debug("camera exit failed: %s", exc)


class GPhotoPorts:
    """The USB ports of one ``gphoto2`` library as the cameras of a rig share them (thread-safe).

    * :meth:`detect`: one libgphoto2 autodetect serves every camera that opens within ``max_age_s`` of it
      (66 cameras opening together cost one enumeration, not 66);
    * :meth:`port_lock`: one lock per port, so probes of different ports run in parallel;
    * :meth:`identified` / :meth:`candidates`: which serial a probe found on which port, so the next camera
      tries its own port first and the others' last (hints only: every port is still tried, as bodies move).

    ``sysfs``: the ``/sys/bus/usb/devices`` tree the port paths are read from.
    """

    def __init__(self, gp: ModuleType, *, max_age_s: float = 2.0, sysfs: Path = SYSFS_USB) -> None:
        self.gp = gp
        self.max_age_s = float(max_age_s)
        self.sysfs = sysfs
        self._lock = threading.Lock()
        self._detect_lock = threading.Lock()
        self._detected: list[tuple[str, str]] = []
        self._detected_at = -math.inf
        self._port_locks: dict[str, threading.Lock] = {}
        self._serial_at: dict[str, str] = {}
        self.detect_count = 0

    def detect(self, *, fresh: bool = False) -> list[tuple[str, str]]:
        """``[(model, port)]`` of the USB scan, reused when younger than ``max_age_s`` (``fresh``: scan now)."""
        with self._detect_lock:
            if fresh or time.monotonic() - self._detected_at > self.max_age_s:
                found = _autodetect(self.gp)
                self.detect_count += 1
                with self._lock:
                    ports = {p for _, p in found}
                    for gone in [p for p in self._serial_at if p not in ports]:
                        del self._serial_at[gone]  # that body left: its device number will not come back
                    self._detected, self._detected_at = found, time.monotonic()
            return list(self._detected)

    def present_ports(self) -> set[str]:
        """The ports a fresh scan finds (the hot-plug poll; no PTP session is opened)."""
        return {p for _, p in self.detect(fresh=True)}

    def port_lock(self, port: str) -> threading.Lock:
        with self._lock:
            return self._port_locks.setdefault(port, threading.Lock())

    def identified(self, port: str, serial: str) -> None:
        with self._lock:
            self._serial_at[port] = _norm_serial(serial)

    def candidates(self, want: str, hint: str | None, detected: list[tuple[str, str]]) -> list[str]:
        """The order to probe for serial ``want`` (normalised): the hint, ports last seen with ``want``, ports
        nobody identified, then the ports where a probe found another serial."""
        with self._lock:
            known = dict(self._serial_at)
        ports = [p for _, p in detected]
        first = [hint] if hint else []
        mine = [p for p in ports if known.get(p) == want]
        unknown = [p for p in ports if p not in known]
        others = [p for p in ports if p in known and known[p] != want]
        out: list[str] = []
        for p in first + mine + unknown + others:
            if p not in out:
                out.append(p)
        return out


_SHARED: dict[int, GPhotoPorts] = {}
_SHARED_LOCK = threading.Lock()


def shared_ports(gp: ModuleType) -> GPhotoPorts:
    """The process-wide :class:`GPhotoPorts` of library ``gp`` (what a camera built without one uses)."""
    with _SHARED_LOCK:
        ports = _SHARED.get(id(gp))
        if ports is None or ports.gp is not gp:
            ports = _SHARED[id(gp)] = GPhotoPorts(gp)
        return ports


def discover_gphoto_cameras(gp_module: ModuleType | None = None) -> dict[str, str]:
    """``{serial: port}`` of every camera libgphoto2 detects (opens a short session on each free port).

    Ports held open by a :class:`GPhotoCamera` of this process are reported from memory, not probed.
    Cameras whose serial cannot be read are logged and left out; a failed port scan raises CameraError
    (serial ``"*"``: no one camera).
    """
    gp = _load_gp(gp_module)
    ports_db = shared_ports(gp)
    out: dict[str, str] = {}
    try:
        detected = ports_db.detect(fresh=True)
    except gp.GPhoto2Error as exc:
        raise CameraError("*", f"USB port scan failed: {exc}") from exc
    for model, port in detected:
        claimed = _claimed_ports(gp)
        if port in claimed:
            out[claimed[port]] = port
            continue
        with ports_db.port_lock(port):
            try:
                cam, serial, _ = _probe(gp, port)
            except gp.GPhoto2Error as exc:
                log.warning("cannot read the serial of %s on %s: %s", model, port, exc)
                continue
            ports_db.identified(port, serial)
            _exit_quietly(cam)
        if serial in out:
            log.warning("serial %s reported on both %s and %s", serial, out[serial], port)
        out[serial] = port
    return out
