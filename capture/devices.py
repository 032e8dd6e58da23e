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

Cameras by serial, always (:mod:`capture.hotplug`): every camera opens on its own worker with its own
deadline (``timeouts.camera_open_s``, counted from its own start); one that misses it keeps opening and is
online when it does, one that fails is tried again later. Where each serial was last plugged in is kept in
the port map (:class:`rig.cameras.ports.PortMap`, the next open's first port). A camera that leaves the bus
(its port gone from the scan, or a shot's call failing with :class:`~rig.errors.CameraDisconnected`) is
offline (``state="offline"`` in :meth:`health`) until the hot-plug watch re-binds it by serial on whatever
port it returns on; each re-bind is kept in :attr:`RigDevices.reconnections` (when, the new port) and a
``camera`` event (``link``: ``offline`` / ``reconnected``) goes to :attr:`RigDevices.listeners`.
"""

from __future__ import annotations

import contextvars
import datetime as _dt
import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, Protocol

from capture.hotplug import CameraWatch, Presence, describe, udev_waker
from rig.cameras.base import Camera, CameraSettings, CameraStatus
from rig.cameras.ports import PortMap
from rig.config import CameraEntry, RigConfig
from rig.errors import CameraError, CameraNotFound, CameraUnsupported, RigError, RigHealthError, TriggerError
from rig.health import DeviceHealth
from rig.triggers.base import FireReport, TriggerOutput

__all__ = ["LOW_BATTERY_PCT", "RigDevices", "Worker", "camera_label", "device_failure"]

log = logging.getLogger(__name__)

#: Below this battery level (percent) a camera is reported unhealthy: it may die during the next shots.
LOW_BATTERY_PCT = 15
#: An offline camera is tried again at least this often (s), whatever the port scan says.
RETRY_OFFLINE_S = 10.0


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
    ``presence()`` lists the ports the backend sees now (hot-plug, :mod:`capture.hotplug`; None: the watch
    only retries offline cameras); ``port_map`` keeps serial → port across restarts (None: in memory).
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
        presence: Presence | None = None,
        port_map: PortMap | None = None,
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
        self.presence = presence
        self.port_map = port_map if port_map is not None else PortMap()
        #: serial -> every re-bind after the camera had been online: {"at", "port", "port_path", "bus", "previous_port"}
        self.reconnections: dict[str, list[dict[str, Any]]] = {}
        #: serial -> its latest re-bind that no shot's manifest has named yet (:meth:`take_reconnection`)
        self._unreported: dict[str, dict[str, Any]] = {}
        #: ``fn(kind, data)`` for each link change (kind ``"camera"``, data with ``link``); the daemon publishes them
        self.listeners: list[Callable[[str, dict[str, Any]], None]] = []
        self._generation: dict[str, int] = {}
        self._opening: dict[str, Future[Any]] = {}
        self._online_at: dict[str, float] = {}
        self._last_try: dict[str, float] = {}
        self._waiters: dict[str, list[Callable[[], None]]] = {}
        self._last_port: dict[str, str | None] = {}
        self._known: set[str] | None = None  # the ports of the last scan (None: none yet)
        self.watch: CameraWatch | None = None

    # ------------------------------------------------------------------ naming
    def entry(self, serial: str) -> CameraEntry:
        return self._entry[serial]

    def label(self, serial: str) -> str:
        return camera_label(self._entry[serial].position, serial)

    @property
    def trigger_label(self) -> str:
        return f"trigger {getattr(self.trigger, 'name', type(self.trigger).__name__)}"

    def node_clients(self) -> dict[str, Any]:
        """Capture node name -> its client (``rig.cameras.remote.NodeClient``), for the rig's remote cameras."""
        out: dict[str, Any] = {}
        for cam in self.cameras.values():
            client = getattr(cam, "client", None)
            if client is not None and getattr(cam, "node", None):
                out.setdefault(str(cam.node), client)  # type: ignore[attr-defined]
        return out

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
        pending: dict[str, tuple[Future[Any], float]] = {}
        for e in self.entries:
            cam = self.cameras.get(e.serial)
            if cam is None:
                self.open_errors[e.serial] = self._unavailable.get(e.serial, "not found (no camera with this serial was built)")
                self._open_state[e.serial] = "missing"
                continue
            if e.serial not in self.workers:
                self.workers[e.serial] = self._worker_factory(cam)
            self.open_errors.setdefault(e.serial, "opening")
            self._open_state.setdefault(e.serial, "opening")
            fut = self._start_open(e.serial)
            if fut is not None:
                pending[e.serial] = (fut, time.monotonic())
        for serial, (fut, started) in pending.items():  # each camera's deadline counts from its own start
            try:
                fut.result(max(0.0, started + timeout - time.monotonic()))
            except FutureTimeout:
                with self._lock:
                    if not fut.done():
                        self.open_errors[serial] = f"did not open within {timeout:g} s (still trying)"
                        self._open_state[serial] = "timeout"
                        self.last_errors[serial] = str(self.open_errors[serial])
                log.error("%s: %s", self.label(serial), self.open_errors[serial])
            except Exception:  # recorded by _open_done (device_failure)
                pass
        self._status_at = time.time()
        if self.presence is not None and self._known is None:
            try:  # the ports there at open are not "new" to the first hot-plug check
                self._known = self.presence()
            except Exception as exc:  # the watch scans again; nobody is marked for a failed scan
                log.warning("USB port scan failed: %s", exc)
        poll = float(getattr(self.config.camera_backend, "hotplug_poll_s", 0.0) or 0.0)
        if poll > 0 and self.watch is None:
            self.watch = CameraWatch(self, self.presence, poll_s=poll, wake=udev_waker()).start()
        return self.health(refresh=False)

    # ------------------------------------------------------------------ binding by serial, hot-plug
    def _start_open(self, serial: str) -> Future[Any] | None:
        """Open ``serial`` on its worker (the port map's port first); its result is recorded by :meth:`_open_done`."""
        cam = self.cameras[serial]
        rec = self.port_map.get(serial)
        with self._lock:
            if serial in self._opening or self._closed:
                return None
            self._last_try[serial] = time.monotonic()
            try:
                fut = self.call(serial, self._open_recorded, cam, serial, None if rec is None else rec.port)
            except RuntimeError as exc:  # the worker is closing
                log.warning("%s: cannot open: %s", self.label(serial), exc)
                return None
            self._opening[serial] = fut
        return fut

    def _open_recorded(self, cam: Camera, serial: str, hint: str | None) -> CameraStatus:
        """On the camera's worker: open it, and record the outcome before the future resolves."""
        try:
            status = self._open_one(cam, serial, hint)
        except Exception as exc:
            self._open_done(serial, None, exc)
            raise
        self._open_done(serial, status, None)
        return status

    def _open_done(self, serial: str, status: CameraStatus | None, exc: Exception | None) -> None:
        """An open finished (on the camera's worker thread): online, or why not."""
        cam = self.cameras[serial]
        waiters: list[Callable[[], None]] = []
        event: dict[str, Any] | None = None
        with self._lock:
            self._opening.pop(serial, None)
            if exc is not None or status is None:  # any driver failure fails that camera (device_failure)
                why = device_failure(exc or RuntimeError("no status"))
                changed = self.open_errors.get(serial) != why
                self.open_errors[serial] = why
                self.last_errors[serial] = why
                if self._open_state.get(serial) != "offline":
                    self._open_state[serial] = "missing" if isinstance(exc, CameraNotFound) else "error"
                if changed:
                    log.error("%s: %s", self.label(serial), why)
                return
            was_online = serial in self._generation
            self._generation[serial] = self._generation.get(serial, 0) + 1
            self._online_at[serial] = time.monotonic()
            self._statuses[serial] = status
            self.open_errors[serial] = None
            self._open_state.pop(serial, None)
            port = getattr(cam, "port", None)
            path = getattr(cam, "port_path", None)
            if port:
                self.port_map.record(serial, str(port), path, getattr(cam, "bus", None))
            if was_online:
                rec = {"at": _dt.datetime.fromtimestamp(time.time(), _dt.UTC).isoformat(), "port": port,
                       "port_path": path, "bus": getattr(cam, "bus", None), "previous_port": self._last_port.get(serial)}
                self.reconnections.setdefault(serial, []).append(rec)
                self._unreported[serial] = rec
                event = {"serial": serial, "position": self._entry[serial].position, "link": "reconnected", **rec}
                log.warning("%s: re-bound by serial on %s (was %s)", self.label(serial), describe(port),
                            describe(rec["previous_port"]))
            self._last_port[serial] = port
            waiters = self._waiters.pop(serial, [])
        if event is not None:
            self._notify("camera", event)
        for fn in waiters:
            fn()

    def generation(self, serial: str) -> int:
        """How many times ``serial`` has been bound (opened); a call made under one generation that fails does
        not unbind a camera re-bound since (:meth:`mark_offline`)."""
        with self._lock:
            return self._generation.get(serial, 0)

    def last_reconnection(self, serial: str) -> dict[str, Any] | None:
        with self._lock:
            recs = self.reconnections.get(serial)
            return dict(recs[-1]) if recs else None

    def take_reconnection(self, serial: str) -> dict[str, Any] | None:
        """:meth:`last_reconnection`, now named by a shot: a later shot does not name it again."""
        with self._lock:
            self._unreported.pop(serial, None)
            recs = self.reconnections.get(serial)
            return dict(recs[-1]) if recs else None

    def take_unreported_reconnections(self) -> dict[str, dict[str, Any]]:
        """``serial -> latest re-bind`` of the cameras re-bound since a shot last named them (a camera unplugged
        and plugged back between shots: the next shot's manifest says so); they count as named from now on."""
        with self._lock:
            out = {s: dict(r) for s, r in self._unreported.items()}
            self._unreported.clear()
            return out

    def mark_offline(self, serial: str, why: str, *, generation: int | None = None,
                     on_back: Callable[[], None] | None = None) -> None:
        """``serial`` left the bus: unusable until the watch re-binds it; ``on_back()`` is called then (at once
        if it was re-bound since ``generation``)."""
        back_now = False
        event = None
        with self._lock:
            online = serial in self.workers and self.open_errors.get(serial) is None
            if online and generation is not None and self._generation.get(serial, 0) != generation:
                back_now = True
            else:
                if online:
                    self.open_errors[serial] = f"offline: {why} (waiting for it to come back)"
                    self._open_state[serial] = "offline"
                    self.last_errors[serial] = why
                    self._statuses.pop(serial, None)
                    event = {"serial": serial, "position": self._entry[serial].position, "link": "offline", "cause": why,
                             "port": self._last_port.get(serial)}
                if on_back is not None:
                    self._waiters.setdefault(serial, []).append(on_back)
        if event is not None:
            log.warning("%s: %s", self.label(serial), why)
            forget = getattr(self.cameras[serial], "forget", None)
            if forget is not None:
                try:
                    self.call(serial, forget)
                except RuntimeError:
                    pass
            self._notify("camera", event)
        if back_now and on_back is not None:
            on_back()
        if self.watch is not None:
            self.watch.poke()

    def check_presence(self, present: set[str] | None, *, scanned_at: float | None = None) -> None:
        """One hot-plug check (:mod:`capture.hotplug`): cameras whose port is not in ``present`` go offline;
        offline cameras are opened again when a free port appeared, or every :data:`RETRY_OFFLINE_S`."""
        now = time.monotonic()
        scanned = now if scanned_at is None else scanned_at
        gone: list[tuple[str, str]] = []
        with self._lock:
            if self._closed or not self._opened:
                return
            online = [e.serial for e in self.entries if e.serial in self.workers and self.open_errors.get(e.serial) is None]
            held = {str(getattr(self.cameras[s], "port", "")) for s in online}
            if present is not None:
                for s in online:
                    port = getattr(self.cameras[s], "port", None)
                    if port and port not in present and self._online_at.get(s, 0.0) < scanned:
                        gone.append((s, str(port)))
            new_ports = set() if present is None else present - (self._known or set()) - held
            if present is not None:
                self._known = set(present)
            # retried: when a port nobody holds appeared, when its own port is still there (a lost session, not a
            # pulled cable: at most every RETRY_OFFLINE_S / 5), and every RETRY_OFFLINE_S whatever the scan says
            retry = []
            for e in self.entries:
                s = e.serial
                if s not in self.workers or self.open_errors.get(s) is None or s in self._opening:
                    continue
                since = now - self._last_try.get(s, 0.0)
                stayed = present is not None and self._last_port.get(s) in present - held
                if new_ports or since >= RETRY_OFFLINE_S or (stayed and since >= RETRY_OFFLINE_S / 5):
                    retry.append(s)
        for s, port in gone:
            node = port[5:].split("/", 1)[0] if port.startswith("node:") else None
            self.mark_offline(s, f"its capture node {node} stopped answering" if node else f"unplugged from {port}")
        for s in retry:
            self._start_open(s)

    def _notify(self, kind: str, data: dict[str, Any]) -> None:
        for fn in list(self.listeners):
            try:
                fn(kind, data)
            except Exception:  # a listener's bug must not stop the hot-plug
                log.exception("device listener failed")

    @staticmethod
    def _open_one(cam: Camera, serial: str, hint: str | None = None) -> CameraStatus:
        if hint and getattr(cam, "port", "") is None:
            cam.port = hint  # type: ignore[attr-defined]  # the port map's last port: tried first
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
        if self.watch is not None:
            self.watch.stop()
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
    def channels(self) -> dict[int, tuple[str, ...]]:
        """Trigger channel -> serials of the cameras wired to it (several share one output through a splitter)."""
        out: dict[int, list[str]] = {}
        for e in self.entries:
            if e.trigger_channel is not None:
                out.setdefault(e.trigger_channel, []).append(e.serial)
        return {ch: tuple(v) for ch, v in out.items()}

    # ------------------------------------------------------------------ status and health
    def statuses(self, *, refresh: bool = True, timeout_s: float = 5.0) -> dict[str, CameraStatus | None]:
        """Every configured camera's last known status (refreshed through the workers unless ``refresh=False``)."""
        if refresh:
            gens = {s: self.generation(s) for s in self.usable}
            futs = {s: self.call(s, self.cameras[s].status) for s in gens}
            deadline = time.monotonic() + timeout_s
            lost: dict[str, str] = {}
            for s, f in futs.items():
                try:
                    self._statuses[s] = f.result(max(0.0, deadline - time.monotonic()))
                    if not self._statuses[s].connected:  # its session is gone: re-bind it (capture.hotplug)
                        lost[s] = self._statuses[s].error or "not connected"
                except FutureTimeout:
                    self.last_errors[s] = f"status did not answer within {timeout_s:g} s"
                    self._statuses.pop(s, None)
                except Exception as exc:  # any driver failure marks that camera (device_failure)
                    self.last_errors[s] = device_failure(exc)
                    self._statuses[s] = CameraStatus(s, False, error=self.last_errors[s])
            for s, why in lost.items():
                self.mark_offline(s, f"lost its connection ({why})", generation=gens[s])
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
        cam = self.cameras.get(e.serial)
        details: dict[str, Any] = {"serial": e.serial, "position": e.position, "bus": getattr(cam, "bus", e.bus),
                                   "trigger_channel": e.trigger_channel, "port": getattr(cam, "port", None),
                                   "reconnections": len(self.reconnections.get(e.serial, []))}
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
            cam = self.cameras.get(e.serial)
            cams.append({
                "serial": e.serial, "position": e.position, "bus": getattr(cam, "bus", e.bus),
                "trigger_channel": e.trigger_channel, "port": getattr(cam, "port", None),
                "port_path": getattr(cam, "port_path", None), "reconnections": self.reconnections.get(e.serial, []),
                "connection": h.state, "ok": h.ok, "cause": h.cause,
                "connected": bool(s and s.connected),
                "battery_pct": None if s is None else s.battery_pct,
                "free_shots": None if s is None else s.free_shots,
                "settings": None if s is None or s.settings is None else s.settings.to_json(),
                "settings_differences": diffs.get(e.serial, {}),
                "last_error": self.last_errors.get(e.serial),
            })  # fmt: skip
            if getattr(cam, "node", None):
                cams[-1]["node"] = str(cam.node)  # type: ignore[union-attr]
        out = {
            "rig_id": self.config.rig_id,
            "settings": self.config.camera_backend.settings.to_json(),
            "trigger": self._trigger_health().to_json(),
            "cameras": cams,
            "status_at": self._status_at,
        }
        nodes = self.nodes_json()
        if nodes:
            out["nodes"] = nodes
        return out

    def nodes_json(self) -> list[dict[str, Any]]:
        """Each capture node: name, URL, ``state`` (``up``; ``down`` while its last call failed, with
        ``last_error``), its cameras (how many online), the clock offset last measured, frames and MB fetched,
        the mean and the last frame's transfer rate (MB/s)."""
        out = []
        for name, client in self.node_clients().items():
            st = dict(client.stats())
            serials = [s for s, c in self.cameras.items() if getattr(c, "node", None) == name]
            st.update(state="down" if st.get("last_error") else "up", cameras=len(serials),
                      online=sum(1 for s in serials if s in self.workers and self.open_errors.get(s) is None))
            out.append(st)
        return out
