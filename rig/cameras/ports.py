"""Where each camera is plugged in: libgphoto2 port names, sysfs USB port paths, and the persisted port map.

A libgphoto2 port name (``usb:001,014``) is a USB bus number and a *device* number; the device number changes
on every replug, so it identifies nothing. The physical place is the sysfs port path (``1-2.3``: bus 1,
root-hub port 2, hub port 3), found by matching ``busnum``/``devnum`` under ``/sys/bus/usb/devices``; the bus
whose bandwidth a camera's downloads share is the path's root (``usb1``), derived from it, never a config label.

:class:`PortMap` is the serial → port record kept across restarts (a JSON file, written atomically): the next
open of a camera tries its last port first instead of probing every port, and a technician can read where each
body was last seen. Identity is always the serial: a port map entry is a hint, checked at every open.
"""

from __future__ import annotations

import json
import logging
import os
import re
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

__all__ = ["SYSFS_USB", "PortMap", "PortRecord", "bus_of_path", "parse_usb_port", "usb_port_path"]

log = logging.getLogger(__name__)

SYSFS_USB = Path("/sys/bus/usb/devices")
_USB_PORT = re.compile(r"usb:(\d{1,3}),(\d{1,3})")
_PORT_PATH = re.compile(r"(\d+)-\d+(?:\.\d+)*")


def parse_usb_port(port: str) -> tuple[int, int] | None:
    """``"usb:001,014"`` → ``(1, 14)`` (bus, device number); None for another kind of port (``disk:``, ``usb:``)."""
    m = _USB_PORT.fullmatch(str(port).strip())
    return (int(m.group(1)), int(m.group(2))) if m else None


def usb_port_path(port: str, *, sysfs: Path = SYSFS_USB) -> str | None:
    """The sysfs port path (``"1-2.3"``) of the device a libgphoto2 USB port names; None if it is not there.

    ``sysfs``: the ``/sys/bus/usb/devices`` folder (tests pass a fake tree of ``<path>/busnum``, ``devnum``).
    """
    bd = parse_usb_port(port)
    if bd is None or not sysfs.is_dir():
        return None
    for dev in sysfs.iterdir():
        if not _PORT_PATH.fullmatch(dev.name):
            continue  # interfaces (1-2.3:1.0) and root hubs (usb1) are not devices on a port
        try:
            bus = int((dev / "busnum").read_text().strip())
            num = int((dev / "devnum").read_text().strip())
        except (OSError, ValueError):
            continue
        if (bus, num) == bd:
            return dev.name
    return None


def bus_of_path(port_path: str | None) -> str | None:
    """The USB bus (host controller root) of a sysfs port path: ``"1-2.3"`` → ``"usb1"``; None if not a port path."""
    if not port_path:
        return None
    m = _PORT_PATH.fullmatch(port_path)
    return f"usb{int(m.group(1))}" if m else None


@dataclass(frozen=True)
class PortRecord:
    """Where a camera was last seen: libgphoto2 ``port``, sysfs ``port_path`` and its ``bus`` (None: unknown),
    ``seen_at`` (epoch s)."""

    port: str
    port_path: str | None = None
    bus: str | None = None
    seen_at: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class PortMap:
    """The serial → :class:`PortRecord` map, persisted in ``path`` (None: kept in memory only). Thread-safe.

    A file that cannot be read is logged and treated as empty (it is only a hint); every :meth:`record` that
    changes an entry rewrites the file (temporary file, rename).
    """

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        self._lock = threading.Lock()
        self._map: dict[str, PortRecord] = {}
        if self.path is not None and self.path.is_file():
            try:
                data = json.loads(self.path.read_text(encoding="utf-8"))
                for serial, rec in dict(data.get("cameras", {})).items():
                    self._map[str(serial)] = PortRecord(str(rec["port"]), rec.get("port_path"), rec.get("bus"),
                                                        float(rec.get("seen_at") or 0.0))
            except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
                log.warning("camera port map %s unreadable (%s): every camera is looked for on every port", self.path, exc)
                self._map.clear()

    def get(self, serial: str) -> PortRecord | None:
        with self._lock:
            return self._map.get(serial)

    def items(self) -> dict[str, PortRecord]:
        with self._lock:
            return dict(self._map)

    def serial_at(self, port: str) -> str | None:
        """The serial last recorded on ``port`` (a hint: another body may be there now)."""
        with self._lock:
            return next((s for s, r in self._map.items() if r.port == port), None)

    def record(self, serial: str, port: str, port_path: str | None = None, bus: str | None = None, *,
               at: float | None = None) -> PortRecord:
        """``serial`` is on ``port`` now; another serial recorded on that port is dropped (one body per port)."""
        rec = PortRecord(port, port_path, bus, time.time() if at is None else at)
        with self._lock:
            old = self._map.get(serial)
            changed = old is None or (old.port, old.port_path, old.bus) != (rec.port, rec.port_path, rec.bus)
            for s in [s for s, r in self._map.items() if r.port == port and s != serial]:
                del self._map[s]
                changed = True
            self._map[serial] = rec
            if changed:
                self._save()
        return rec

    def _save(self) -> None:
        if self.path is None:
            return
        data = {"cameras": {s: r.to_json() for s, r in sorted(self._map.items())}}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
            tmp.replace(self.path)
        except OSError as exc:  # a hint that cannot be saved costs a full probe at the next start, nothing more
            log.warning("cannot save the camera port map %s: %s", self.path, exc)
