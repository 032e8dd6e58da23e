"""Hot-plug: a camera that leaves the USB bus is shown offline and re-bound by serial when it comes back.

:class:`CameraWatch` is one thread per rig (:meth:`capture.devices.RigDevices.open` starts it). Every
``cameras.hotplug_poll_s`` seconds — or at once on a udev ``usb`` event, where pyudev and a udev daemon are
there — it asks the camera backend which ports are present (``presence()``: a libgphoto2 autodetect, no PTP
session; the replay rig's simulated ports) and hands the answer to
:meth:`~capture.devices.RigDevices.check_presence`: an online camera whose port is gone is marked offline, and
offline cameras are opened again (by serial, on whatever port they came back on) when a port no online camera
holds appears, or every :data:`~capture.devices.RETRY_OFFLINE_S` whatever the scan says. Without a presence
source (a backend that cannot list its ports) it only retries the offline cameras. Polling is the design's
base case — CI containers and hosts without udev have no events — and udev only makes it answer sooner.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Protocol

__all__ = ["CameraWatch", "Presence", "udev_waker"]

log = logging.getLogger(__name__)

#: the ports the backend sees now (None: it cannot say)
Presence = Callable[[], "set[str] | None"]


class _Checks(Protocol):
    def check_presence(self, present: set[str] | None) -> None: ...


def udev_waker() -> Callable[[float], bool] | None:
    """``wait(timeout_s) -> bool`` that returns early (True) on a udev USB add/remove event; None without
    pyudev or a udev daemon (then the watch only polls)."""
    try:
        import pyudev  # type: ignore[import-not-found]  # optional: containers have no udev to listen to anyway
    except ImportError:
        return None
    try:
        monitor = pyudev.Monitor.from_netlink(pyudev.Context())
        monitor.filter_by(subsystem="usb", device_type="usb_device")
        monitor.start()
    except Exception as exc:  # no netlink socket or no udev daemon: polling it is
        log.info("no udev events (%s): cameras are polled", exc)
        return None

    def wait(timeout_s: float) -> bool:
        dev = monitor.poll(timeout=timeout_s)
        return dev is not None

    return wait


class CameraWatch:
    """The hot-plug thread of one rig: ``devices.check_presence(presence())`` every ``poll_s`` seconds.

    ``wake(timeout_s)`` (optional, :func:`udev_waker`) replaces the sleep between polls; :meth:`poke` asks for
    a check now (a shot that saw a camera drop).
    """

    def __init__(self, devices: _Checks, presence: Presence | None, *, poll_s: float,
                 wake: Callable[[float], bool] | None = None) -> None:
        if not poll_s > 0:
            raise ValueError(f"hot-plug poll must be > 0 s, got {poll_s!r}")
        self.devices = devices
        self.presence = presence
        self.poll_s = float(poll_s)
        self._wake = wake
        self._stop = threading.Event()
        self._poke = threading.Event()
        self._thread: threading.Thread | None = None
        self.checks = 0
        self.last_error: str | None = None

    def start(self) -> CameraWatch:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="camera-hotplug", daemon=True)
            self._thread.start()
        return self

    def poke(self) -> None:
        self._poke.set()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._poke.set()
        t = self._thread
        if t is not None:
            t.join(timeout_s)
            if t.is_alive():
                log.warning("the camera hot-plug thread did not stop within %g s (a port scan hangs)", timeout_s)

    def check_once(self) -> None:
        """One presence scan and check (what the thread does each period)."""
        present: set[str] | None = None
        if self.presence is not None:
            try:
                present = self.presence()
                self.last_error = None
            except Exception as exc:  # a failed scan is not a camera loss: nobody is marked offline for it
                if self.last_error is None:
                    log.warning("USB port scan for hot-plug failed: %s", exc)
                self.last_error = str(exc)
                present = None
        self.devices.check_presence(present)
        self.checks += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.check_once()
            except Exception:  # the watch must outlive any one bad check
                log.exception("camera hot-plug check failed")
            if self._wake is not None and not self._poke.is_set():
                try:
                    self._wake(self.poll_s)
                except Exception as exc:
                    log.warning("udev wait failed (%s): polling from now on", exc)
                    self._wake = None
            else:
                self._poke.wait(self.poll_s)
            self._poke.clear()


def describe(value: Any) -> str:
    """A port for messages (``"an unknown port"`` for None)."""
    return str(value) if value else "an unknown port"
