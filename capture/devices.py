"""The rig's devices as the daemon sees them: one trigger output and every camera, each behind its worker thread.

:class:`RigDevices` opens everything at once and keeps going when some of it is missing — a booth with
65 of 66 cameras still takes a (partial) shoot — but reports every problem in one call: :meth:`health`
returns one :class:`~rig.health.DeviceHealth` per device, and :meth:`raise_for_health` raises one
:class:`~rig.errors.RigHealthError` mapping each failing device to its cause (``"camera 37 (SN4DA1C3):
not found"``, ``"camera 12 (SN00C0DE): battery 5 %"``).

Every call on a camera goes through that camera's worker (``rig.cameras.worker.CameraWorker``: one thread
per camera, ``submit(fn, *args) -> Future``), because camera libraries are not thread-safe and a slow
camera must not hold up the others. The trigger output is not thread-safe either: :meth:`fire` and
:meth:`focus` serialise on one lock.
"""

from __future__ import annotations

import contextvars
import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, Protocol

from rig.cameras.base import Camera, CameraSettings, CameraStatus
from rig.config import CameraEntry, RigConfig
from rig.errors import CameraError, CameraNotFound, CameraUnsupported, RigError, RigHealthError, TriggerError
from rig.health import DeviceHealth
from rig.triggers.base import FireReport, TriggerOutput

__all__ = ["LOW_BATTERY_PCT", "RigDevices", "Worker", "camera_label", "device_failure"]

log = logging.getLogger(__name__)

#: Below this battery level (percent) a camera is reported unhealthy: it may die during the next shots.
LOW_BATTERY_PCT = 15


class Worker(Protocol):
    """What the daemon needs of a camera worker (``rig.cameras.worker.CameraWorker``)."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]: ...

    def close(self, timeout_s: float = ...) -> None: ...


def camera_label(position: int, serial: str) -> str:
    """How a technician names a camera: ``camera 37 (SN4DA1C3)``."""
    return f"camera {position} ({serial})"


def _problem(exc: BaseException) -> str:
    """The one-line cause of a device error, without repeating the device name."""
    if isinstance(exc, CameraError):
        return exc.problem
    if isinstance(exc, FutureTimeout | TimeoutError) and not str(exc):
        return "timed out"
    return " ".join(str(exc).split()) or type(exc).__name__


def device_failure(exc: BaseException) -> str:
    """A device call's failure, in one line. A driver raising something other than a device or I/O error
    has a bug: it is logged with its traceback and fails that one device, not the shot, the open or the
    status poll (nor the daemon with them)."""
    if isinstance(exc, RigError | OSError):
        return _problem(exc)
    log.error("unexpected error from a device driver", exc_info=exc)
    return f"driver error: {type(exc).__name__}: {_problem(exc)}"


def _default_worker_factory(keepalive_s: float) -> Callable[[Camera], Worker]:
    from rig.cameras.worker import CameraWorker

    def make(camera: Camera) -> Worker:
        return CameraWorker(camera, keepalive_s=keepalive_s, name=f"camera-{camera.serial}")

    return make


class RigDevices:
    """The trigger and cameras of ``config`` (a :class:`rig.config.RigConfig`).

    ``cameras`` maps serial → :class:`~rig.cameras.base.Camera` for the cameras the wiring could build (a
    configured camera absent here is reported missing). ``worker_factory(camera)`` makes a worker (default:
    ``CameraWorker`` with the config's keep-alive); ``closers`` are called at :meth:`close` (simulators the
    wiring started); ``unavailable`` maps serials the wiring could not build a camera for to why.
    """

    def __init__(
        self,
        config: RigConfig,
        trigger: TriggerOutput,
        cameras: Mapping[str, Camera],
        *,
        worker_factory: Callable[[Camera], Worker] | None = None,
        closers: Sequence[Callable[[], None]] = (),
        unavailable: Mapping[str, str] | None = None,
    ) -> None:
        self.config = config
        self.trigger = trigger
        self.cameras = dict(cameras)
        self.entries = tuple(sorted(config.cameras, key=lambda e: e.position))
        self._entry = {e.serial: e for e in self.entries}
        self._worker_factory = worker_factory or _default_worker_factory(float(config.camera_backend.keepalive_s))
        self._closers = list(closers)
        self.workers: dict[str, Worker] = {}
        #: serial -> why the camera is unusable (None: opened and verified)
        self.open_errors: dict[str, str | None] = {}
        self.trigger_error: str | None = None
        self.last_errors: dict[str, str] = {}
        self._unavailable = dict(unavailable or {})
        self._open_state: dict[str, str] = {}
        self._statuses: dict[str, CameraStatus] = {}
        self._status_at: float | None = None
        self._trigger_lock = threading.Lock()
        self._lock = threading.Lock()
        self._opened = False
        self._closed = False

    # ------------------------------------------------------------------ naming
    def entry(self, serial: str) -> CameraEntry:
        return self._entry[serial]

    def label(self, serial: str) -> str:
        return camera_label(self._entry[serial].position, serial)

    @property
    def trigger_label(self) -> str:
        return f"trigger {getattr(self.trigger, 'name', type(self.trigger).__name__)}"

    @property
    def usable(self) -> list[str]:
        """Serials of the cameras that opened and verified, in rig order."""
        return [e.serial for e in self.entries if e.serial in self.workers and self.open_errors.get(e.serial) is None]

    # ------------------------------------------------------------------ life cycle
    def call(self, serial: str, fn: Callable[..., Any], *args: Any,
             context: contextvars.Context | None = None) -> Future[Any]:
        """Run ``fn(*args)`` on the camera's worker thread, in ``context`` (a fresh one: one context cannot be
        entered by two threads at once) or else a copy of the caller's, so its log records carry the shoot id
        (:mod:`capture.logcontext`)."""
        ctx = contextvars.copy_context() if context is None else context  # an empty Context is falsy: no `or`
        return self.workers[serial].submit(ctx.run, fn, *args)

    def open(self) -> list[DeviceHealth]:
        """Open the trigger and every camera (in parallel, ``timeouts.camera_open_s`` each); returns :meth:`health`.

        Never raises for a missing device: the failures are in the returned health (and :meth:`raise_for_health`).
        """
        with self._lock:
            if self._closed:
                raise RigError("rig devices are closed")
            self._opened = True
        try:
            self.trigger.open()
            self.trigger_error = None
        except Exception as exc:  # any driver failure is the trigger's (device_failure)
            self.trigger_error = device_failure(exc)
            log.error("%s: %s", self.trigger_label, self.trigger_error)
        timeout = float(self.config.timeouts.camera_open_s)
        pending: dict[str, Future[Any]] = {}
        for e in self.entries:
            cam = self.cameras.get(e.serial)
            if cam is None:
                self.open_errors[e.serial] = self._unavailable.get(e.serial, "not found (no camera with this serial was built)")
                self._open_state[e.serial] = "missing"
                continue
            if e.serial not in self.workers:
                self.workers[e.serial] = self._worker_factory(cam)
            pending[e.serial] = self.call(e.serial, self._open_one, cam, e.serial)
        deadline = time.monotonic() + timeout
        for serial, fut in pending.items():
            try:
                status = fut.result(max(0.0, deadline - time.monotonic()))
                self._statuses[serial] = status
                self.open_errors[serial] = None
            except FutureTimeout:
                self.open_errors[serial] = f"did not open within {timeout:g} s"
                self._open_state[serial] = "timeout"
            except Exception as exc:  # any driver failure fails that camera (device_failure)
                self.open_errors[serial] = device_failure(exc)
                self._open_state[serial] = "missing" if isinstance(exc, CameraNotFound) else "error"
            if self.open_errors[serial]:
                self.last_errors[serial] = str(self.open_errors[serial])
                log.error("%s: %s", self.label(serial), self.open_errors[serial])
        self._status_at = time.time()
        return self.health(refresh=False)

    @staticmethod
    def _open_one(cam: Camera, serial: str) -> CameraStatus:
        cam.open()
        status = cam.status()
        if status.serial != serial:
            raise CameraNotFound(serial, f"the camera found reports serial {status.serial} (swapped or wrong camera)")
        return status

    def close(self) -> None:
        """Close cameras (on their threads), workers, the trigger and the wiring's simulators; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        # close every worker at once (each closes its camera on its own thread), then join within one deadline
        for w in self.workers.values():
            begin = getattr(w, "begin_close", None)
            if begin is not None:
                begin()
        deadline = time.monotonic() + 10.0
        for serial, w in self.workers.items():
            try:
                w.close(max(0.1, deadline - time.monotonic()))
            except RigError as exc:  # a hung camera: its daemon thread exits when the stuck call returns
                log.warning("%s: %s", self.label(serial), exc)
        self.workers.clear()
        try:
            self.trigger.close()
        except Exception as exc:
            log.warning("closing %s failed: %s", self.trigger_label, exc)
        for c in self._closers:
            try:
                c()
            except Exception as exc:
                log.warning("closing a simulator failed: %s", exc)

    # ------------------------------------------------------------------ trigger
    def focus(self, channels: Sequence[int], on: bool) -> None:
        with self._trigger_lock:
            self.trigger.focus(channels, on)

    def fire(self, channels: Sequence[int], *, pulse_ms: float | None = None,
             delays_ms: Mapping[int, float] | None = None) -> FireReport:
        """Fire ``channels`` in one call (config pulse width unless given); a trigger error is recorded and re-raised."""
        tcfg = self.config.trigger
        with self._trigger_lock:
            try:
                report = self.trigger.fire(
                    list(channels),
                    pulse_ms=float(tcfg.pulse_ms if pulse_ms is None else pulse_ms),
                    delays_ms=dict(tcfg.channel_delays_ms) if delays_ms is None else delays_ms,
                )
            except TriggerError as exc:
                self.trigger_error = _problem(exc)
                raise
        self.trigger_error = None
        return report

    @property
    def channels(self) -> dict[int, str]:
        """Trigger channel -> serial for the cameras wired to a channel."""
        return {e.trigger_channel: e.serial for e in self.entries if e.trigger_channel is not None}

    # ------------------------------------------------------------------ status and health
    def statuses(self, *, refresh: bool = True, timeout_s: float = 5.0) -> dict[str, CameraStatus | None]:
        """Every configured camera's last known status (refreshed through the workers unless ``refresh=False``)."""
        if refresh:
            futs = {s: self.call(s, self.cameras[s].status) for s in self.usable}
            deadline = time.monotonic() + timeout_s
            for s, f in futs.items():
                try:
                    self._statuses[s] = f.result(max(0.0, deadline - time.monotonic()))
                except FutureTimeout:
                    self.last_errors[s] = f"status did not answer within {timeout_s:g} s"
                    self._statuses.pop(s, None)
                except Exception as exc:  # any driver failure marks that camera (device_failure)
                    self.last_errors[s] = device_failure(exc)
                    self._statuses[s] = CameraStatus(s, False, error=self.last_errors[s])
            self._status_at = time.time()
        return {e.serial: self._statuses.get(e.serial) for e in self.entries}

    def settings_differences(self, statuses: Mapping[str, CameraStatus | None] | None = None) -> dict[str, dict[str, list[Any]]]:
        """``{serial: {field: [rig value, camera value]}}`` for every camera whose settings differ from the rig's."""
        want: CameraSettings = self.config.camera_backend.settings
        st = self.statuses(refresh=False) if statuses is None else statuses
        out: dict[str, dict[str, list[Any]]] = {}
        for serial, s in st.items():
            if s is not None and s.settings is not None:
                d = want.differences(s.settings)
                if d:
                    out[serial] = {k: list(v) for k, v in d.items()}
        return out

    def apply_settings(self, *, timeout_s: float = 10.0) -> dict[str, Any]:
        """Push the rig's settings to every usable camera at once (each on its worker), then read them back:
        ``{"applied": [serials now matching], "unsupported": {serial: {field: why}} (what a body lacks or
        refuses), "errors": {serial: one line}, "settings_differences": what still differs}``."""
        want: CameraSettings = self.config.camera_backend.settings
        futures = {s: self.call(s, self.cameras[s].apply_settings, want) for s in self.usable}
        unsupported: dict[str, dict[str, str]] = {}
        errors: dict[str, str] = {}
        deadline = time.monotonic() + float(timeout_s)
        for s, fut in futures.items():
            try:
                fut.result(max(0.0, deadline - time.monotonic()))
            except CameraUnsupported as exc:
                unsupported[s] = dict(exc.unsupported) or {"settings": _problem(exc)}
            except Exception as exc:  # any driver failure (or the deadline) is that camera's one line
                errors[s] = device_failure(exc) if not isinstance(exc, FutureTimeout) else f"no answer within {timeout_s:g} s"
        statuses = self.statuses(refresh=True, timeout_s=timeout_s)
        diffs = self.settings_differences(statuses)
        applied = [s for s in futures if s not in diffs and s not in errors and s not in unsupported]
        return {"applied": applied, "unsupported": unsupported, "errors": errors, "settings_differences": diffs}

    def health(self, *, refresh: bool = True, timeout_s: float = 5.0) -> list[DeviceHealth]:
        """One record for the trigger and one per configured camera, in rig order."""
        records = [self._trigger_health()]
        statuses = self.statuses(refresh=refresh and self._opened, timeout_s=timeout_s)
        diffs = self.settings_differences(statuses)
        for e in self.entries:
            records.append(self._camera_health(e, statuses.get(e.serial), diffs.get(e.serial)))
        return records

    def raise_for_health(self, records: Iterable[DeviceHealth] | None = None) -> None:
        """One :class:`RigHealthError` naming every failing device and its cause (nothing if all are ok)."""
        recs = list(self.health() if records is None else records)
        failures = {r.device: (r.cause or r.state) for r in recs if not r.ok}
        if failures:
            raise RigHealthError(failures)

    def _trigger_health(self) -> DeviceHealth:
        name = self.trigger_label
        if self.trigger_error:
            return DeviceHealth(name, False, "error", self.trigger_error)
        try:
            h = self.trigger.health()
        except Exception as exc:
            return DeviceHealth(name, False, "error", _problem(exc))
        return DeviceHealth(name, h.ok, h.state, h.cause, dict(h.details))

    def _camera_health(self, e: CameraEntry, status: CameraStatus | None, diff: dict[str, list[Any]] | None) -> DeviceHealth:
        name = camera_label(e.position, e.serial)
        details: dict[str, Any] = {"serial": e.serial, "position": e.position, "bus": e.bus,
                                   "trigger_channel": e.trigger_channel}
        err = self.open_errors.get(e.serial)
        if not self._opened:
            return DeviceHealth(name, False, "closed", "not opened", details)
        if err is not None:
            return DeviceHealth(name, False, self._open_state.get(e.serial, "error"), err, details)
        if status is None:
            return DeviceHealth(name, False, "busy", self.last_errors.get(e.serial, "no status"), details)
        details.update(battery_pct=status.battery_pct, free_shots=status.free_shots,
                       settings=None if status.settings is None else status.settings.to_json())
        if diff:
            details["settings_differences"] = diff
        if not status.connected:
            return DeviceHealth(name, False, "disconnected", status.error or "not connected", details)
        if status.battery_pct is not None and status.battery_pct < LOW_BATTERY_PCT:
            return DeviceHealth(name, False, "battery", f"battery {status.battery_pct} %", details)
        if status.free_shots is not None and status.free_shots <= 0:
            return DeviceHealth(name, False, "card-full", "card full (0 free shots)", details)
        if status.error:
            return DeviceHealth(name, False, "error", status.error, details)
        return DeviceHealth(name, True, "ready", None, details)

    def rig_json(self, *, refresh: bool = True, timeout_s: float = 5.0) -> dict[str, Any]:
        """The rig as ``GET /api/rig`` returns it: trigger health and every camera in rig order."""
        statuses = self.statuses(refresh=refresh and self._opened, timeout_s=timeout_s)
        diffs = self.settings_differences(statuses)
        cams = []
        for e in self.entries:
            s = statuses.get(e.serial)
            h = self._camera_health(e, s, diffs.get(e.serial))
            cams.append({
                "serial": e.serial, "position": e.position, "bus": e.bus, "trigger_channel": e.trigger_channel,
                "connection": h.state, "ok": h.ok, "cause": h.cause,
                "connected": bool(s and s.connected),
                "battery_pct": None if s is None else s.battery_pct,
                "free_shots": None if s is None else s.free_shots,
                "settings": None if s is None or s.settings is None else s.settings.to_json(),
                "settings_differences": diffs.get(e.serial, {}),
                "last_error": self.last_errors.get(e.serial),
            })  # fmt: skip
        return {
            "rig_id": self.config.rig_id,
            "settings": self.config.camera_backend.settings.to_json(),
            "trigger": self._trigger_health().to_json(),
            "cameras": cams,
            "status_at": self._status_at,
        }
