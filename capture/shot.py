"""One shot: fire every camera at once, ingest every frame, verify, and store the shoot atomically.

Steps (each a state of :mod:`capture.state`, each journalled in ``staging/<id>/journal.json``):

1. ``arming`` — cameras that did not open, are disconnected or have a full card are named as failed;
   settings are read and pushed where they differ from the rig's (what still differs is recorded);
   every camera's clock is set to the host's and read back (the offset corrects its EXIF times; a camera
   without a readable clock is a warning); every camera is armed (stale events drained, so the next frame
   event is this shot's).
2. ``firing`` — focus (half-press) on every channel, wait ``trigger.focus_lead_ms``, fire every channel in
   ONE ``TriggerOutput.fire`` call, software-trigger the cameras without a channel, focus off. The trigger
   time (epoch seconds, with the monotonic clock read with it) is journalled *before* the fire, so a
   restarted daemon can tell this shot's frames on the cards from older ones; the fire report's X-contact
   feedback edges are journalled per camera.
3. ``collecting`` — every camera waits for its frame (deadline ``timeouts.frame_s``) on its own worker
   thread; downloads run in parallel, at most ``cameras.max_downloads_per_bus`` at a time on one USB bus
   (more only share the bus's bandwidth and make every transfer late), each within ``timeouts.download_s``;
   each frame is written as it arrives (temporary file, fsync, rename) — a frame that reached the host is
   never lost, whatever happens next. A camera that drops off USB meanwhile (a call fails with
   :class:`~rig.errors.CameraDisconnected`) is not failed at once: the shot waits up to
   ``timeouts.reconnect_s`` for the hot-plug watch to re-bind it by serial (:mod:`capture.hotplug`), then
   fetches this shot's frame from its card (matched by name and time, as after a crash); the manifest's
   ``capture.reconnected`` names it, with when and the port it came back on. A camera re-bound between shots
   (unplugged and plugged back while the booth was idle) is named there by the next shot, ``between_shots``.
4. ``verifying`` — byte count and SHA-256 of every image on disk, a complete, decodable JPEG, its size equal
   to the calibration's (a RAW file beside it: its byte count; its SHA-256 is the one the writer took of the
   bytes it wrote — read back and hashed again only for files an earlier process wrote, on resume); then each
   camera's sync level (:mod:`capture.sync`): the X-contact-measured exposures within
   ``timeouts.max_capture_spread_ms`` of each other, the EXIF-timed ones inside the shot window
   ± ``timeouts.clock_tolerance_s``; the host's arrival times are never compared. A frame that fails is moved
   to ``rejected/`` (kept, not a shoot image) and its camera named as failed; every stored camera's manifest
   entry carries its ``sync`` and ``exposure_time``.
5. ``storing`` — the calibration's COLMAP model (only this shoot's image names) into ``calibration/``,
   ``manifest.json`` last (with the ``capture`` section: history, fire report, verification, timings),
   validated by :func:`recon.shoot.load_shoot` (structure and sizes: no file is hashed twice), then renamed
   into ``shoots/`` in one step.
6. ``stored`` (every camera), ``incomplete`` (some; the missing are named), or ``failed`` (none; the shot is
   moved to ``failed/`` with its journal and a manifest saying why). Frames are deleted from the cards only
   after the shoot is safely stored (``cameras.delete_after_download``).

:meth:`Shot.resume` takes a journal left by a crash through ``resuming``: frames already on disk are
checked and kept, the others are fetched again from the cards (``list_frames``: the file the frame event
named, if its card time agrees; else the first file in the shot window, both in the camera's clock — the
offset read at arm, ± its uncertainty and :data:`CARD_MATCH_SLACK_S`), then verification and storing run as
usual.

A shot has a *kind* (:mod:`capture.kinds`: ``hair`` or ``calibration``), in its journal and its manifest.
Around the shot: the rig calibration it is checked against (:mod:`capture.calibration`), downloads bounded per
bus (:mod:`capture.buses`), the frame checks (:mod:`capture.verify`, with :mod:`capture.jpeg`).

Every job the shot hands to a camera's worker thread or a frame-writer thread runs in a copy of the context
(:mod:`contextvars`) of the thread that runs the shot, so a context variable set around the shot — the shoot id
the daemon puts on log records — is in the records those threads emit too.
"""

from __future__ import annotations

import contextvars
import datetime as _dt
import logging
import queue as _queue
import socket
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from capture.buses import BusScheduler
from capture.calibration import Calibration
from capture.devices import LOW_BATTERY_PCT, RigDevices, _problem, device_failure
from capture.errors import CaptureError
from capture.events import EventBus
from capture.jpeg import developed_jpeg, is_raw_name
from capture.kinds import check_kind, shot_kind
from capture.state import STORED_STATES, TERMINAL_STATES, ShotState, ShotStateMachine, Transition, utc_iso
from capture.store import ShootStore, Staging, manifest_missing, manifest_status
from capture.sync import CameraSync, clock_warning, exif_sync, feedback_epoch, feedback_rejections
from capture.verify import frame_problem, raw_problem
from recon.errors import ReconError, ShootError
from recon.shoot import ShootWriter, file_digest, image_name, load_shoot
from rig.cameras.base import CameraSettings, ClockReading, Frame, FrameRef
from rig.cameras.exif import exif_time
from rig.errors import CameraDisconnected, CameraError, RigError, TriggerError
from rig.triggers.base import FireReport

__all__ = ["Shot", "ShotAborted", "ShotResult", "readopt_stored"]

log = logging.getLogger(__name__)
T = TypeVar("T")

S = ShotState
#: How far (s) before the journalled trigger time a frame on a card may be stamped and still be this shot's
#: (host and camera clocks, event latency).
CARD_MATCH_SLACK_S = 2.0


class CameraSoftwareTriggerFailed(CameraError):
    """A camera without a trigger channel refused its software trigger (so it has no frame to wait for)."""



def readopt_stored(writer: ShootWriter, shoot_dir: Path, serial: str, cam: dict[str, Any]) -> bool:
    """After a restart, take a camera the journal says was stored back into a new shoot ``writer``: its image,
    and its RAW file beside it when it has one, each only if the file on disk still has the journalled size
    and SHA-256. False (nothing taken) where either is missing or differs: the camera's frame is fetched
    again from its card."""
    path = shoot_dir / cam["file"]
    if not (path.is_file() and file_digest(path) == (cam["bytes"], cam["sha256"])):
        return False
    raw: dict[str, Any] = cam.get("raw") or {}
    raw_path = shoot_dir / raw["file"] if raw else None
    if raw_path is not None and not (raw_path.is_file() and file_digest(raw_path) == (raw["bytes"], raw["sha256"])):
        return False
    writer.add_image(position=cam["position"], serial=serial, data=path.read_bytes(), timestamp=cam["timestamp"])
    if raw_path is not None:
        writer.add_raw(position=cam["position"], data=raw_path.read_bytes(), suffix=raw_path.suffix,
                       developed=bool(raw.get("developed")))
    return True


class ShotAborted(CaptureError):
    """Raised inside a shot when an abort was requested (control flow, ends in ``aborted``)."""


# ---------------------------------------------------------------------------------------------- result
@dataclass(frozen=True)
class ShotResult:
    """How a shot ended: ``state`` (stored / incomplete / failed / aborted), where its folder is, who is missing,
    and its ``kind`` (:data:`SHOT_KINDS`)."""

    shot_id: str
    state: ShotState
    shoot_dir: Path | None
    status: str | None
    missing: dict[str, str] = field(default_factory=dict)
    note: str = ""
    timings_s: dict[str, float] = field(default_factory=dict)
    kind: str = "hair"

    @property
    def stored(self) -> bool:
        return self.state in STORED_STATES

    def to_json(self) -> dict[str, Any]:
        return {"id": self.shot_id, "state": self.state.value, "dir": None if self.shoot_dir is None else str(self.shoot_dir),
                "status": self.status, "missing": self.missing, "note": self.note, "timings_s": self.timings_s,
                "kind": self.kind}


def _ref_json(ref: FrameRef) -> dict[str, Any]:
    return {"serial": ref.serial, "folder": ref.folder, "name": ref.name, "capture_time": ref.capture_time}


def _ref_from(d: Mapping[str, Any]) -> FrameRef:
    return FrameRef(str(d["serial"]), str(d["folder"]), str(d["name"]), float(d["capture_time"]))


# ---------------------------------------------------------------------------------------------- the shot
class Shot:
    """One shot of ``devices`` into ``store``; :meth:`run` (a new shot) or :meth:`resume` (after a crash).

    ``checkpoint(name)`` (optional) is called at each durable step (``"begun"``, ``"armed"``, ``"before-fire"``,
    ``"after-fire"``, ``"frame-<n>"``, ``"collected"``, ``"verified"``, ``"manifest-written"``,
    ``"committed"``) — the crash tests kill the process there. ``clock`` gives epoch seconds. ``kind``: what the shot
    is of (:data:`SHOT_KINDS`; module docstring).
    """

    def __init__(
        self,
        shot_id: str,
        devices: RigDevices,
        store: ShootStore,
        *,
        calibration: Calibration,
        events: EventBus | None = None,
        clock: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
        checkpoint: Callable[[str], None] | None = None,
        abort: threading.Event | None = None,
        kind: str = "hair",
    ) -> None:
        self.shot_id = shot_id
        self.kind = check_kind(kind)
        self.devices = devices
        self.store = store
        self.config = devices.config
        self.calibration = calibration
        self.events = events
        self._clock = clock
        self._sleep = sleep
        self._checkpoint = checkpoint
        self.abort_event = abort or threading.Event()
        self.machine = ShotStateMachine(shot_id, clock=clock, on_change=self._on_state)
        self.staging: Staging | None = None
        self.writer: ShootWriter | None = None
        self._timings: dict[str, float] = {}
        self._t0 = time.monotonic()
        self._last_transfer: float | None = None
        self._received = 0
        self._soft: dict[str, Future[None]] = {}
        #: each camera's image format as it read at arm; a raw+jpeg camera's RAW ref and downloaded RAW frame
        self._formats: dict[str, str] = {}
        self._raw_refs: dict[str, FrameRef] = {}
        self._raw_frames: dict[str, Frame] = {}
        #: RAW files on disk are hashed again at verification only when an earlier process wrote them (resume);
        #: this process's writer hashed the very bytes it wrote, once
        self._rehash_raw = False
        #: the context (contextvars) of the thread that runs the shot, taken again by run() / resume()
        self._context = contextvars.copy_context()

    # ------------------------------------------------------------------ plumbing
    def _call(self, serial: str, fn: Callable[..., T], *args: Any) -> Future[T]:
        """``fn(*args)`` on camera ``serial``'s worker thread, in a copy of the shot's context (module docstring;
        a fresh copy per job: one context cannot be entered by two threads at once)."""
        return self.devices.call(serial, fn, *args, context=self._context.copy())

    @property
    def state(self) -> ShotState:
        return self.machine.state

    @property
    def _staged(self) -> Staging:
        """The staging folder of the shot in progress (from the first journal write until commit or fail)."""
        assert self.staging is not None
        return self.staging

    @property
    def journal(self) -> dict[str, Any]:
        return self._staged.journal

    def _cp(self, name: str) -> None:
        if self._checkpoint is not None:
            self._checkpoint(name)

    def _publish(self, kind: str, data: dict[str, Any]) -> None:
        if self.events is not None:
            self.events.publish(kind, {"shot": self.shot_id, **data})

    def _on_state(self, machine: ShotStateMachine, tr: Transition) -> None:
        log.info("shot %s: %s%s", self.shot_id, tr.state.value, f" ({tr.note})" if tr.note else "")
        if self.staging is not None and self.staging.root.is_dir():
            self.journal["state"] = tr.state.value
            self.journal["history"] = machine.history_json()
            self.staging.save()
        self._publish("state", {"state": tr.state.value, "note": tr.note, "at": tr.at})

    def _check_abort(self) -> None:
        if self.abort_event.is_set():
            raise ShotAborted(f"shot {self.shot_id} aborted on request")

    def _entries(self) -> list[Any]:
        return list(self.devices.entries)

    def _fail_camera(self, serial: str, why: str, *, before_fire: bool = False) -> None:
        cam = self.journal["cameras"][serial]
        if cam["status"] in ("stored", "rejected", "failed"):
            return
        cam.update(status="failed", error=why, before_fire=before_fire)
        self.devices.last_errors[serial] = why
        log.warning("shot %s: %s failed: %s", self.shot_id, self.devices.label(serial), why)
        self._publish("camera", {"serial": serial, "position": cam["position"], "error": why})

    def _parallel(self, serials: Iterable[str], fn: Callable[[Any], Callable[[], Any]], timeout_s: float,
                  what: str, *, fatal: bool = True) -> dict[str, Any]:
        """Run ``fn(camera)()`` on each camera's worker; returns serial -> result. A failure fails the camera
        (``fatal``) or becomes a warning in the journal (the camera still shoots)."""
        futs: dict[str, Future[Any]] = {}
        problems: dict[str, str] = {}
        for s in serials:
            cam = self.devices.cameras[s]
            try:
                futs[s] = self._call(s, fn(cam))
            except RuntimeError as exc:
                problems[s] = f"{what}: {exc}"
        out: dict[str, Any] = {}
        deadline = time.monotonic() + timeout_s
        for s, f in futs.items():
            try:
                out[s] = f.result(max(0.0, deadline - time.monotonic()))
            except FutureTimeout:
                problems[s] = f"{what}: no answer within {timeout_s:g} s"
            except Exception as exc:  # any driver failure fails that camera (device_failure)
                problems[s] = f"{what}: {device_failure(exc)}"
        for s, why in problems.items():
            if fatal:
                self._fail_camera(s, why, before_fire=True)
            else:
                self._warn(s, why)
        return out

    def _warn(self, serial: str, why: str) -> None:
        """A warning for one camera in the journal (the camera still shoots); several are joined."""
        have = self.journal["warnings"].get(serial)
        self.journal["warnings"][serial] = why if not have else f"{have}; {why}"
        log.warning("shot %s: %s: %s", self.shot_id, self.devices.label(serial), why)

    def _bus(self, e: Any) -> str:
        """The USB bus a camera is on now (its adapter derives it from the port path; else the config's label)."""
        return str(getattr(self.devices.cameras.get(e.serial), "bus", None) or e.bus)

    def _node_of(self, serial: str) -> dict[str, str]:
        """``{"node": name}`` for a camera on a capture node (``hairbooth node``), else nothing."""
        node = getattr(self.devices.cameras.get(serial), "node", None)
        return {} if node is None else {"node": str(node)}

    def _check_nodes(self) -> None:
        """Each capture node's state at arm, in the journal's ``nodes``: up with its clock offset from this host
        (measured from a round trip's midpoint) or down with why, and its cameras; a down node's cameras are
        failed naming it (the shot goes on with the others)."""
        clients = self.devices.node_clients()
        if not clients:
            return
        cams = self.journal["cameras"]
        report: dict[str, Any] = {}
        with ThreadPoolExecutor(max_workers=len(clients), thread_name_prefix=f"shot-{self.shot_id}-nodes") as pool:
            clocks = {name: pool.submit(self._context.copy().run, client.measure_clock) for name, client in clients.items()}
        for name, client in clients.items():
            serials = [s for s, c in cams.items() if c.get("node") == name]
            entry: dict[str, Any] = {"url": client.url, "cameras": serials,
                                     "positions": [cams[s]["position"] for s in serials]}
            try:
                clock = clocks[name].result()
            except (RigError, OSError) as exc:
                why = _problem(exc)
                entry.update(state="down", error=why)
                log.warning("shot %s: capture node %s is down at arm: %s", self.shot_id, name, why)
                self._publish("fault", {"device": f"capture node {name}", "cause": why})
                for s in serials:
                    self._fail_camera(s, f"its capture node {name} is down: {why}", before_fire=True)
            else:
                entry.update(state="up", clock={k: round(float(v), 6) for k, v in clock.items() if k != "mono"})
                if abs(float(clock["offset_s"])) > float(self.config.timeouts.clock_tolerance_s):
                    log.warning("shot %s: capture node %s's clock is %+.3f s off this host's", self.shot_id, name,
                                clock["offset_s"])
            report[name] = entry
        self.journal["nodes"] = report

    def _live(self) -> list[str]:
        return [s for s, c in self.journal["cameras"].items() if c["status"] == "pending"]

    # ------------------------------------------------------------------ a new shot
    def run(self) -> ShotResult:
        """Run the whole shot; every outcome (including device faults) ends in a terminal state and a result."""
        self._context = contextvars.copy_context()
        cfg = self.config
        journal = {
            "kind": self.kind,
            "rig_id": cfg.rig_id,
            "created_at": utc_iso(self._clock()),
            "host": socket.gethostname(),
            "state": self.machine.state.value,
            "history": self.machine.history_json(),
            "calibration_ref": self.calibration.ref,
            "trigger": None,
            "cameras": {
                e.serial: {"position": e.position, "bus": self._bus(e), "channel": e.trigger_channel, "status": "pending",
                           **self._node_of(e.serial)}
                for e in self._entries()
            },
            "settings_differences": {},
            "warnings": {},
            "resumed": [],
        }
        self.staging = self.store.begin(self.shot_id, journal)
        self._cp("begun")
        try:
            self.machine.advance(S.ARMING)
            self._arm()
            self._cp("armed")
            self._check_abort()
            if not self._live():
                return self._finish_unstored(S.FAILED, "no camera is usable: " + self._missing_text())
            self.machine.advance(S.FIRING)
            self._fire()
            self._cp("after-fire")
            self.machine.advance(S.COLLECTING)
            self._collect_live()
            self._cp("collected")
            return self._verify_and_store()
        except ShotAborted as exc:
            return self._finish_unstored(S.ABORTED, str(exc))
        except (RigError, CaptureError, ReconError, OSError) as exc:
            log.exception("shot %s failed", self.shot_id)
            return self._finish_unstored(S.FAILED, f"{type(exc).__name__}: {_problem(exc)}")

    def _arm(self) -> None:
        t = time.monotonic()
        timeout = float(self.config.timeouts.camera_open_s)
        cams = self.journal["cameras"]
        for s, rec in self.devices.take_unreported_reconnections().items():  # re-bound since the last shot
            if s in cams:
                cams[s]["reconnected"] = {**rec, "between_shots": True}
        self._check_nodes()
        for e in self._entries():
            if e.serial not in self.devices.usable:
                self._fail_camera(e.serial, self.devices.open_errors.get(e.serial) or "not opened", before_fire=True)
        statuses = self._parallel(self._live(), lambda cam: cam.status, timeout, "status")
        for s, st in statuses.items():
            if not st.connected:
                self._fail_camera(s, st.error or "not connected", before_fire=True)
            elif st.free_shots is not None and st.free_shots <= 0:
                self._fail_camera(s, "card full (0 free shots)", before_fire=True)
            elif st.battery_pct is not None and st.battery_pct < LOW_BATTERY_PCT:
                self._warn(s, f"battery {st.battery_pct} %")
        want: CameraSettings = self.config.camera_backend.settings
        current = {s: st.settings for s, st in statuses.items() if st.settings is not None and s in self._live()}
        differ = [s for s, have in current.items() if want.differences(have)]
        if differ:
            self._parallel(differ, lambda cam: (lambda: cam.apply_settings(want)), timeout, "apply settings", fatal=False)
            again = self._parallel(differ, lambda cam: cam.read_settings, timeout, "read settings", fatal=False)
            current.update(again)
        diffs = {s: {k: list(v) for k, v in want.differences(have).items()} for s, have in current.items()
                 if s in self._live() and want.differences(have)}
        self.journal["settings_differences"] = diffs
        self._formats = {s: have.image_format for s, have in current.items()}
        for s, d in diffs.items():
            log.warning("shot %s: %s settings still differ from the rig's: %s", self.shot_id, self.devices.label(s), d)
        self._timings["settings_s"] = time.monotonic() - t
        t = time.monotonic()
        clocks: dict[str, ClockReading | None] = self._parallel(self._live(), lambda cam: cam.sync_clock, timeout,
                                                                "set the clock", fatal=False)
        for s in self._live():
            reading = clocks.get(s)
            self.journal["cameras"][s]["clock"] = None if reading is None else reading.to_json()
            if s in clocks and reading is None:
                self._warn(s, "its clock cannot be read: its frames' EXIF times cannot be checked")
            why = clock_warning(self.journal["cameras"][s]["clock"])
            if why:
                self._warn(s, why)
        self._timings["clock_s"] = time.monotonic() - t
        t = time.monotonic()
        self._parallel(self._live(), lambda cam: cam.arm, timeout, "arm")
        self._timings["arm_s"] = time.monotonic() - t
        self._staged.save()

    def _fire(self) -> None:
        cfg = self.config
        live = self._live()
        cams = self.journal["cameras"]
        channels = sorted({cams[s]["channel"] for s in live if cams[s]["channel"] is not None})
        soft = [s for s in live if cams[s]["channel"] is None]
        trig: dict[str, Any] = {"epoch": None, "time": None, "channels": channels, "software": soft, "error": None}
        self.journal["trigger"] = trig
        t = time.monotonic()
        report: FireReport | None = None
        try:
            if channels:
                self.devices.focus(channels, True)
                self._sleep(float(cfg.trigger.focus_lead_ms) / 1000.0)
            mono_ns = time.monotonic_ns()
            epoch = self._clock()
            trig.update(epoch=epoch, time=utc_iso(epoch), monotonic_ns=(mono_ns + time.monotonic_ns()) // 2)
            self._staged.save()  # the trigger time is durable before anything fires
            self._cp("before-fire")
            if channels:
                report = self.devices.fire(channels)
        except TriggerError as exc:
            trig["error"] = _problem(exc)
            log.error("shot %s: trigger failed: %s", self.shot_id, trig["error"])
            if self.events is not None:
                self.events.publish("fault", {"shot": self.shot_id, "device": self.devices.trigger_label, "cause": trig["error"]})
        if trig["epoch"] is None:  # focus failed: nothing fired, the software cameras still shoot
            epoch = self._clock()
            trig.update(epoch=epoch, time=utc_iso(epoch))
        for s in soft:
            try:
                self._soft[s] = self._call(s, self.devices.cameras[s].software_trigger)
            except RuntimeError as exc:
                self._fail_camera(s, f"software trigger: {exc}")
        if channels:
            try:
                self.devices.focus(channels, False)
            except TriggerError as exc:
                log.warning("shot %s: focus release failed: %s", self.shot_id, exc)
        if report is not None:
            trig["report"] = {
                "backend": getattr(self.devices.trigger, "name", type(self.devices.trigger).__name__),
                "spread_ms": report.spread_ms,
                "feedback_spread_ms": report.feedback_spread_ms,
                "asserted_ns": {str(k): v for k, v in report.asserted_ns.items()},
                "feedback_ns": {str(k): v for k, v in report.feedback_ns.items()},
                "feedback_missing": list(report.feedback_missing),
            }
            for s in live:
                ch = cams[s]["channel"]
                if ch in report.feedback_ns:
                    cams[s]["feedback_ns"] = int(report.feedback_ns[ch])
                elif ch in report.feedback_missing:
                    self._warn(s, "no X-contact feedback edge after the release: its exposure is not measured")
        self._timings["fire_s"] = time.monotonic() - t
        self._staged.save()

    def _collect_live(self) -> None:
        frame_s = float(self.config.timeouts.frame_s)

        def job(serial: str) -> Callable[[], FrameRef]:
            cam = self.devices.cameras[serial]
            soft = self._soft.get(serial)

            def wait() -> FrameRef:
                if soft is not None:  # ran before on this same worker thread: its error is the real cause
                    try:
                        soft.result(0)
                    except RigError as exc:
                        raise CameraSoftwareTriggerFailed(serial, f"software trigger failed: {_problem(exc)}") from exc
                ref = cam.wait_frame(frame_s)
                if self._formats.get(serial) == "raw+jpeg":  # the body writes two files: RAW and JPEG, each announced
                    other = cam.wait_frame(frame_s)
                    ref, raw = (other, ref) if is_raw_name(ref.name) else (ref, other)
                    self._raw_refs[serial] = raw
                return ref

            return wait

        self._collect({s: job(s) for s in self._live()}, wait_deadline_s=frame_s + 2.0, what=f"no frame within {frame_s:g} s")

    # ------------------------------------------------------------------ collecting (shared with resume)
    def _collect(self, jobs: Mapping[str, Callable[[], FrameRef | None]], *, wait_deadline_s: float, what: str) -> None:
        """Get a frame reference per camera (``jobs``), download it (bounded per bus) and write it as it arrives."""
        cfg = self.config
        t_start = time.monotonic()
        shot_deadline = t_start + float(cfg.timeouts.shot_s)
        download_s = float(cfg.timeouts.download_s)
        inbox: _queue.Queue[tuple[str, str, Future[Any]]] = _queue.Queue()
        cams = self.journal["cameras"]

        def launch(serial: str, ref: FrameRef) -> Future[Frame]:
            cam = self.devices.cameras[serial]
            raw_ref = self._raw_refs.get(serial)
            if raw_ref is None:
                return self._call(serial, cam.download, ref)

            def both() -> Frame:  # the JPEG, then the RAW of the same exposure (one bus slot: one body's files)
                frame = cam.download(ref)
                self._raw_frames[serial] = cam.download(raw_ref)
                return frame

            return self._call(serial, both)

        def post(kind: str, serial: str) -> Callable[[Future[Any]], None]:  # a done callback into the loop below
            return lambda f: inbox.put((kind, serial, f))

        sched = BusScheduler(int(cfg.camera_backend.max_downloads_per_bus), launch, lambda s, f: inbox.put(("data", s, f)))
        # frames are written (temp file, fsync, rename) on a few threads: fsyncs overlap instead of queueing
        self._ensure_writer()
        writers = ThreadPoolExecutor(max_workers=4, thread_name_prefix=f"shot-{self.shot_id}-write")
        phase: dict[str, str] = {}  # serial -> "wait" | "download" | "write" | "reconnect"
        wait_started: dict[str, float] = {}
        reconnect_s = float(cfg.timeouts.reconnect_s)
        lost_at: dict[str, float] = {}
        gens = {s: self.devices.generation(s) for s in jobs}
        refetch: set[str] = set()
        trig = self.journal.get("trigger") or {}

        def lost(serial: str, exc: BaseException) -> bool:
            """A camera that dropped off USB waits for its re-bind (True) instead of failing."""
            if reconnect_s <= 0 or not isinstance(exc, CameraDisconnected) or trig.get("epoch") is None:
                return False
            drops = cams[serial].setdefault("offline", [])
            if len(drops) >= 3:
                return False
            why = _problem(exc)
            drops.append({"at": utc_iso(self._clock()), "cause": why})
            phase[serial] = "reconnect"
            lost_at[serial] = time.monotonic()
            self._warn(serial, f"dropped off USB ({why}); waited for it to come back")
            self.devices.mark_offline(serial, why, generation=gens.get(serial),
                                      on_back=lambda: inbox.put(("back", serial, Future())))
            return True

        for s, job in jobs.items():
            try:
                waiting = self._call(s, job)
            except RuntimeError as exc:
                self._fail_camera(s, f"{what}: {exc}")
                continue
            phase[s] = "wait"
            wait_started[s] = time.monotonic()
            waiting.add_done_callback(post("ref", s))
        expected = len(cams)
        while phase:
            try:
                kind, s, fut = inbox.get(timeout=0.05)
            except _queue.Empty:
                kind = ""
            if kind and s in phase:
                if kind == "ref" and phase[s] == "wait":
                    try:
                        ref = fut.result()
                    except Exception as exc:  # any driver failure fails that camera (device_failure)
                        if not lost(s, exc):
                            self._fail_camera(s, device_failure(exc))
                            del phase[s]
                    else:
                        if ref is None:
                            self._fail_camera(s, "re-bound after dropping off USB, but this shot's frame is not on "
                                                 "its card" if s in refetch else what)
                            del phase[s]
                        else:
                            cams[s]["ref"] = _ref_json(ref)
                            phase[s] = "download"
                            sched.request(cams[s]["bus"], s, ref)
                elif kind == "data" and phase[s] == "download":
                    try:
                        frame: Frame = fut.result()
                    except Exception as exc:  # any driver failure fails that camera (device_failure)
                        if not lost(s, exc):
                            self._fail_camera(s, f"download failed: {device_failure(exc)}")
                            del phase[s]
                    else:
                        self._last_transfer = time.monotonic()
                        phase[s] = "write"
                        wf = writers.submit(self._context.copy().run, self._write_frame, s, frame)
                        wf.add_done_callback(post("written", s))
                elif kind == "back" and phase[s] == "reconnect":
                    rec = self.devices.take_reconnection(s)
                    if rec is not None:
                        cams[s]["reconnected"] = {**rec, "offline_at": cams[s]["offline"][-1]["at"]}
                        cams[s]["bus"] = rec.get("bus") or cams[s]["bus"]
                    gens[s] = self.devices.generation(s)
                    try:
                        waiting = self._call(s, self._card_job(s, float(trig["epoch"]), float(cfg.timeouts.frame_s)))
                    except RuntimeError as exc:
                        self._fail_camera(s, f"re-bound after dropping off USB, but: {exc}")
                        del phase[s]
                    else:
                        phase[s] = "wait"
                        wait_started[s] = time.monotonic()
                        refetch.add(s)
                        waiting.add_done_callback(post("ref", s))
                elif kind == "written" and phase[s] == "write":
                    del phase[s]
                    try:
                        rec, frame = fut.result()
                    except (OSError, ReconError, CaptureError) as exc:
                        self._fail_camera(s, f"cannot store the frame: {exc}")
                    else:
                        self._frame_stored(s, rec, frame, expected)
            now = time.monotonic()
            for s in list(phase):
                if phase[s] == "write":  # a disk write has no deadline of its own (shot_s still applies)
                    if now <= shot_deadline:
                        continue
                late = None
                if now > shot_deadline:
                    doing = {"wait": "waiting", "download": "downloading"}.get(phase[s])
                    if phase[s] == "reconnect":
                        doing = f"waiting for it to come back to USB ({cams[s]['offline'][-1]['cause']})"
                    late = f"shot deadline ({float(cfg.timeouts.shot_s):g} s) passed while {doing}"
                elif phase[s] == "wait" and now - wait_started[s] > (download_s if s in refetch else wait_deadline_s):
                    late = "re-bound after dropping off USB, but its card did not answer" if s in refetch else what
                elif phase[s] == "reconnect" and now - lost_at[s] > reconnect_s:
                    late = f"{cams[s]['offline'][-1]['cause']}; not back on USB within {reconnect_s:g} s"
                elif phase[s] == "download" and s in sched.started and now - sched.started[s] > download_s:
                    late = f"download did not finish within {download_s:g} s"
                if late:
                    self._fail_camera(s, late)
                    if phase[s] == "download":
                        sched.give_up(cams[s]["bus"], s)
                    del phase[s]
            if self.abort_event.is_set():
                writers.shutdown(wait=True)
                self._staged.save()
                raise ShotAborted(f"shot {self.shot_id} aborted on request while collecting")
        writers.shutdown(wait=True)
        self._timings["collect_s"] = self._timings.get("collect_s", 0.0) + time.monotonic() - t_start
        self._staged.save()

    def _ensure_writer(self) -> ShootWriter:
        if self.writer is None:
            trig = self.journal.get("trigger") or {}
            self.writer = ShootWriter(
                self._staged.shoot_dir,
                shoot_id=self.shot_id,
                rig_id=self.config.rig_id,
                calibration_ref=self.calibration.ref,
                trigger_time=trig.get("time") or self.journal["created_at"],
                exist_ok=True,
            )
        return self.writer

    def _write_frame(self, serial: str, frame: Frame) -> tuple[Any, Frame]:
        """On a writer thread: the frame's file (temp, fsync, rename) through the shoot writer."""
        cam = self.journal["cameras"][serial]
        if frame.ref.serial != serial:
            raise CaptureError(f"camera {serial} delivered a frame of camera {frame.ref.serial}")
        writer = self._ensure_writer()
        raw = self._raw_frames.pop(serial, None)
        data, developed = frame.data, False
        if is_raw_name(frame.ref.name):  # a RAW-only camera: its working image is developed from the RAW
            raw, data, developed = frame, developed_jpeg(frame.data), True
        rec = writer.add_image(position=cam["position"], serial=serial, data=data,
                               timestamp=_dt.datetime.fromtimestamp(frame.ref.capture_time, _dt.UTC))
        self._make_private(writer.root / rec.file)
        if raw is not None:
            rec = writer.add_raw(position=cam["position"], data=raw.data, suffix=Path(raw.ref.name).suffix,
                                 developed=developed)
            self._make_private(writer.root / str((rec.raw or {})["file"]))
        return rec, frame

    def _make_private(self, path: Path) -> None:
        """Give a file the shoot writer made, and the folders it made for it, the store's private mode."""
        privacy = self.store.privacy
        for p in (path.parent.parent, path.parent, path):
            privacy.fix(p)

    def _frame_stored(self, serial: str, rec: Any, frame: Frame, expected: int) -> None:
        cam = self.journal["cameras"][serial]
        stamp = exif_time(frame.data)
        exif = None if stamp is None else {"epoch": stamp.epoch, "resolution_s": stamp.resolution_s, "text": stamp.text}
        cam.update(status="stored", ref=_ref_json(frame.ref), file=rec.file, bytes=rec.size, sha256=rec.sha256,
                   capture_time=frame.ref.capture_time, timestamp=rec.timestamp, mime=frame.mime, error=None, exif=exif,
                   raw=rec.raw)
        self._staged.save(durable=False)
        self._received += 1
        self._publish("frame", {"serial": serial, "position": cam["position"], "received": self._received,
                                "expected": expected})
        self._cp(f"frame-{self._received}")

    # ------------------------------------------------------------------ verify and store
    def _reject(self, serial: str, why: str) -> None:
        cam = self.journal["cameras"][serial]
        src = self._staged.shoot_dir / cam["file"]
        name = Path(cam["file"]).name
        kept = None
        if src.is_file():
            self.store.privacy.mkdir(self._staged.rejected_dir, parents=True, exist_ok=True)
            src.replace(self._staged.rejected_dir / name)
            kept = f"rejected/{name}"
        cam.update(status="rejected", error=why + (f" (frame kept as {kept})" if kept else ""), rejected=kept)
        if self.writer is not None:
            self.writer._cameras.pop(cam["position"], None)
        log.warning("shot %s: %s rejected: %s", self.shot_id, self.devices.label(serial), why)
        self._publish("camera", {"serial": serial, "position": cam["position"], "error": cam["error"]})

    def _verify(self) -> dict[str, Any]:
        t = time.monotonic()
        cams = self.journal["cameras"]
        root = self._staged.shoot_dir
        for s, cam in cams.items():
            if cam["status"] != "stored":
                continue
            path = root / cam["file"]
            try:
                data = path.read_bytes()
            except OSError as exc:
                self._fail_camera_after(s, f"stored file unreadable: {exc}")
                continue
            bad = frame_problem(path, data, nbytes=cam["bytes"], sha256=cam["sha256"], calibration=self.calibration)
            if not bad and cam.get("raw"):
                bad = raw_problem(root / cam["raw"]["file"], nbytes=cam["raw"]["bytes"],
                                  sha256=cam["raw"]["sha256"] if self._rehash_raw else None)
            if bad:
                self._reject(s, bad)
        spread = self._verify_sync()
        t_cfg = self.config.timeouts
        levels = [c["sync"]["sync"] for c in cams.values() if c["status"] == "stored"]
        result = {
            "expected": len(cams),
            "ok": sum(c["status"] == "stored" for c in cams.values()),
            "sync": {level: levels.count(level) for level in ("feedback", "exif", "unverified")},
            "capture_spread_ms": spread,
            "max_capture_spread_ms": float(t_cfg.max_capture_spread_ms),
            "clock_tolerance_s": float(t_cfg.clock_tolerance_s),
            "failed": {s: c.get("error") for s, c in cams.items() if c["status"] != "stored"},
        }
        self.journal["verification"] = result
        self._staged.save()
        self._timings["verify_s"] = time.monotonic() - t
        self._publish("verify", {"ok": result["ok"], "expected": result["expected"], "failed": result["failed"],
                                 "spread_ms": spread})
        return result

    def _verify_sync(self) -> float | None:
        """Each stored camera's sync level (:mod:`capture.sync`) into the journal, rejecting the frames that fail
        it; returns the spread (ms) of the X-contact-measured exposures kept (None without any)."""
        cams = self.journal["cameras"]
        trig = self.journal.get("trigger") or {}
        t_cfg = self.config.timeouts
        measured: dict[str, float] = {}
        if trig.get("monotonic_ns") is not None and trig.get("epoch") is not None:
            for s, c in cams.items():
                if c["status"] == "stored" and c.get("feedback_ns") is not None:
                    measured[s] = feedback_epoch(c["feedback_ns"], monotonic_ns=trig["monotonic_ns"], epoch=trig["epoch"])
        late, spread = feedback_rejections(measured, float(t_cfg.max_capture_spread_ms))
        for s, why in late.items():
            self._reject(s, why)
        for s, c in cams.items():
            if c["status"] != "stored":
                continue
            if s in measured:
                c["sync"] = CameraSync("feedback", measured[s], f"X-contact feedback on trigger channel {c['channel']}").to_json()
                continue
            sync, problem = exif_sync(c.get("exif"), c.get("clock"), trigger_epoch=float(trig.get("epoch") or 0.0),
                                      frame_s=float(t_cfg.frame_s), tolerance_s=float(t_cfg.clock_tolerance_s))
            if problem:
                self._reject(s, problem)
            else:
                c["sync"] = sync.to_json()
        return spread

    def _fail_camera_after(self, serial: str, why: str) -> None:
        cam = self.journal["cameras"][serial]
        cam.update(status="failed", error=why)
        if self.writer is not None:
            self.writer._cameras.pop(cam["position"], None)

    def _missing(self) -> dict[str, str]:
        return {s: str(c.get("error") or c["status"]) for s, c in self.journal["cameras"].items() if c["status"] != "stored"}

    def _missing_text(self) -> str:
        m = self._missing()
        parts = [f"{self.devices.label(s) if s in self.devices._entry else s}: {why}" for s, why in m.items()]
        return "; ".join(parts[:8]) + (f"; and {len(parts) - 8} more" if len(parts) > 8 else "")

    def _capture_section(self, final: Transition) -> dict[str, Any]:
        j = self.journal
        total = time.monotonic() - self._t0
        self._timings["total_s"] = total
        return {
            "kind": self.kind,
            "state": final.state.value,
            "note": final.note,
            "history": [*self.machine.history_json(), final.to_json()],
            "trigger": j.get("trigger"),
            "verification": j.get("verification"),
            "missing": self._missing(),
            "settings_differences": j.get("settings_differences", {}),
            "warnings": j.get("warnings", {}),
            "rejected": {s: c["rejected"] for s, c in j["cameras"].items() if c.get("rejected")},
            "sync": {s: {**c["sync"], "clock": c.get("clock")} for s, c in j["cameras"].items()
                     if c["status"] == "stored" and c.get("sync")},
            "resumed": j.get("resumed", []),
            "reconnected": {s: {"position": c["position"], **c["reconnected"]} for s, c in j["cameras"].items()
                            if c.get("reconnected")},
            "host": j.get("host"),
            **({"nodes": j["nodes"]} if j.get("nodes") else {}),
            "timings_s": {k: round(v, 4) for k, v in self._timings.items()},
        }

    def _write_manifest(self, final: Transition) -> None:
        writer = self._ensure_writer()
        names = []
        for s, c in self.journal["cameras"].items():
            names.append(image_name(c["position"], s))
            if c["status"] == "stored" and c.get("sync") and c["position"] in writer._cameras:
                t = c["sync"]["exposure_time"]
                writer.set_sync(position=c["position"], sync=c["sync"]["sync"],
                                exposure_time=None if t is None else _dt.datetime.fromtimestamp(t, _dt.UTC))
            if c["status"] != "stored":
                writer.add_failed(position=c["position"], serial=s, error=str(c.get("error") or c["status"]),
                                  timestamp=(self.journal.get("trigger") or {}).get("time") or self.journal["created_at"])
            if c.get("node") and c["position"] in writer._cameras:
                writer.set_node(position=c["position"], node=str(c["node"]))
        writer.write_calibration(self.calibration.subset(names))
        self.calibration.write_record(writer.root / "calibration", privacy=self.store.privacy)
        n_ok = sum(c["status"] == "stored" for c in self.journal["cameras"].values())
        status = "complete" if n_ok == len(self.journal["cameras"]) else ("failed" if n_ok == 0 else "partial")
        writer.finish(status=status, capture=self._capture_section(final))
        self.store.privacy.repair(writer.root)  # the writer's calibration model and manifest

    def _verify_and_store(self) -> ShotResult:
        self.machine.advance(S.VERIFYING)
        ver = self._verify()
        self._cp("verified")
        self._check_abort()
        self.machine.advance(S.STORING)
        t = time.monotonic()
        if ver["ok"] == 0:
            return self._finish_unstored(S.FAILED, "no camera delivered a usable frame: " + self._missing_text())
        missing = self._missing()
        final_state = S.STORED if not missing else S.INCOMPLETE
        note = "" if not missing else f"{len(missing)} of {ver['expected']} cameras missing: " + self._missing_text()
        final = Transition(final_state, utc_iso(self._clock()), " ".join(note.split()))
        self._write_manifest(final)
        self._cp("manifest-written")
        try:  # the structure and sizes; the digests were checked at verifying (images) and taken as written (RAW)
            load_shoot(self._staged.shoot_dir, verify_checksums=False)
        except ShootError as exc:
            log.error("shot %s: stored folder does not validate: %s", self.shot_id, exc)
            return self._finish_unstored(S.FAILED, f"the written shoot does not validate: {exc}")
        dest = self.store.commit(self._staged)
        self._timings["store_s"] = time.monotonic() - t
        if self._last_transfer is not None:
            self._timings["last_transfer_to_stored_s"] = time.monotonic() - self._last_transfer
        self._cp("committed")
        cams = self.journal["cameras"]
        self.staging = None  # committed: the journal is gone, the manifest holds the history
        self.machine.advance(final_state, final.note, at=final.at)
        result = ShotResult(self.shot_id, final_state, dest, "complete" if final_state == S.STORED else "partial",
                            missing, final.note, dict(self._timings), kind=self.kind)
        self._publish("stored", {"stored": True, "state": final_state.value, "dir": str(dest), "status": result.status,
                                 "missing": missing})
        try:
            self._delete_from_cards(cams)
        except Exception as exc:  # the shoot is stored; a card clean-up problem must not turn it into a failure
            log.warning("shot %s: deleting frames from the cards failed: %s", self.shot_id, exc)
        return result

    def _finish_unstored(self, state: ShotState, reason: str) -> ShotResult:
        """End in ``failed`` / ``aborted``: a manifest that says why, then the whole staging folder to ``failed/``."""
        assert self.staging is not None
        if self.machine.terminal:
            state = self.machine.state
        final = Transition(state, utc_iso(self._clock()), " ".join(reason.split()))
        for c in self.journal["cameras"].values():
            if c["status"] == "pending":
                c.update(status="failed", error=f"shot {state.value}: {reason}"[:300])
        try:
            self._write_manifest(final)
        except (OSError, ReconError, CaptureError) as exc:  # the journal still says everything
            log.error("shot %s: cannot write the manifest of a %s shot: %s", self.shot_id, state.value, exc)
        if not self.machine.terminal:
            self.machine.advance(state, final.note, at=final.at)
        dest = self.store.fail(self.staging)
        self.staging = None
        log.warning("shot %s %s: %s", self.shot_id, state.value, reason)
        shoot = dest / "shoot"
        status = manifest_status(shoot)
        self._publish("stored", {"stored": False, "state": state.value, "note": final.note, "dir": str(shoot),
                                 "status": status or "failed", "missing": manifest_missing(shoot)})
        return ShotResult(self.shot_id, state, shoot, status, manifest_missing(shoot), final.note, dict(self._timings),
                          kind=self.kind)

    def _delete_from_cards(self, cams: Mapping[str, Mapping[str, Any]]) -> None:
        """Delete this shot's frames from the cards — only those now safely on disk (images/ or rejected/)."""
        if not bool(self.config.camera_backend.delete_after_download):
            return
        for s, c in cams.items():
            if c.get("ref") and c["status"] in ("stored", "rejected") and s in self.devices.workers:
                try:
                    self._call(s, self.devices.cameras[s].delete, _ref_from(c["ref"]))
                except RuntimeError as exc:
                    log.warning("shot %s: cannot delete the frame of %s from its card: %s", self.shot_id, s, exc)

    # ------------------------------------------------------------------ after a crash
    @classmethod
    def resume(
        cls,
        staging: Staging,
        devices: RigDevices,
        store: ShootStore,
        *,
        calibration: Calibration,
        events: EventBus | None = None,
        clock: Callable[[], float] = time.time,
        checkpoint: Callable[[str], None] | None = None,
    ) -> ShotResult:
        """Finish a shot a crash interrupted (see the module docstring); always ends in a terminal state, of the
        kind its journal names."""
        shot = cls(staging.shot_id, devices, store, calibration=calibration, events=events, clock=clock,
                   checkpoint=checkpoint, kind=shot_kind(journal=staging.journal))
        shot._rehash_raw = True
        return shot._resume(staging)

    def _resume(self, staging: Staging) -> ShotResult:
        self._context = contextvars.copy_context()
        self.staging = staging
        j = staging.journal
        removed = staging.remove_temp_files()
        if j.get("journal_error") or not j.get("history"):
            j.clear()
            j.update(shoot_id=self.shot_id, kind=self.kind, rig_id=self.config.rig_id, created_at=utc_iso(self._clock()),
                     host=socket.gethostname(), calibration_ref=self.calibration.ref, trigger=None,
                     cameras={e.serial: {"position": e.position, "bus": e.bus, "channel": e.trigger_channel,
                                         "status": "pending"} for e in self._entries()},
                     settings_differences={}, warnings={}, resumed=[], state="idle", history=self.machine.history_json())
            return self._finish_unstored(S.FAILED, "interrupted while the shot was being created (no journal); nothing was taken")
        self.machine = ShotStateMachine.from_history(self.shot_id, j["history"], clock=self._clock, on_change=self._on_state)
        last = self.machine.state
        j.setdefault("resumed", []).append({"at": utc_iso(self._clock()), "from": last.value, "temp_files_removed": removed})
        committed = self.store.shoots_dir / self.shot_id
        if committed.is_dir():  # killed after the commit rename, before the staging folder was dropped
            self.store.finish_committed(staging)
            self.staging = None
            status = manifest_status(committed)
            final = S.STORED if status == "complete" else S.INCOMPLETE
            if not self.machine.terminal:
                self.machine.advance(S.RESUMING, f"daemon restarted during {last.value}; the shoot was already committed")
                self.machine.advance(final, "committed before the restart")
            return ShotResult(self.shot_id, final, committed, status, manifest_missing(committed), "resumed after commit",
                              kind=self.kind)
        if last in TERMINAL_STATES:  # killed while moving a failed shot away
            return self._finish_unstored(last, next((t.note for t in reversed(self.machine.history) if t.note), last.value))
        trig = j.get("trigger") or {}
        if last is S.IDLE:
            return self._finish_unstored(S.FAILED, "interrupted before arming; nothing was taken")
        self.machine.advance(S.RESUMING, f"daemon restarted during {last.value}"
                             + (f"; removed {removed} partial file(s)" if removed else ""))
        if last in (S.IDLE, S.ARMING) or trig.get("epoch") is None:
            return self._finish_unstored(S.FAILED, f"interrupted during {last.value} before the trigger fired; nothing was taken")
        cams = j["cameras"]
        writer = self._ensure_writer()
        for s, c in cams.items():
            if c["status"] == "stored":
                if readopt_stored(writer, staging.shoot_dir, s, c):
                    self._received += 1
                else:
                    c.update(status="pending", error=None)
            elif c["status"] == "failed" and not c.get("before_fire"):
                c.update(status="pending", error=None)  # it may have delivered to its card after all
        self._staged.save()
        pending = self._live()
        for s in pending:
            if s not in self.devices.usable:
                self._fail_camera(s, "not available after the restart: " + (self.devices.open_errors.get(s) or "not opened"))
        if self._live():
            self.machine.advance(S.COLLECTING, f"fetching {len(self._live())} frame(s) again from the cards")
            epoch = float(trig["epoch"])
            frame_s = float(self.config.timeouts.frame_s)
            jobs = {s: self._card_job(s, epoch, frame_s) for s in self._live()}
            t = self.config.timeouts
            self._collect(jobs, wait_deadline_s=float(t.download_s) + float(t.camera_open_s),
                          what="no frame of this shot on the card")
        return self._verify_and_store()

    def _card_job(self, serial: str, epoch: float, frame_s: float) -> Callable[[], FrameRef | None]:
        cam = self.devices.cameras[serial]
        hint = self.journal["cameras"][serial].get("ref")
        clock = self.journal["cameras"][serial].get("clock")

        def pick() -> FrameRef | None:
            frames = cam.list_frames()
            # the card's file times are in the camera's clock: the offset read at arm, known to ± its uncertainty
            offset = float(clock["offset_s"]) if clock else 0.0
            slack = CARD_MATCH_SLACK_S + (float(clock.get("uncertainty_s") or 0.0) if clock else 0.0)
            lo, hi = epoch + offset - slack, epoch + offset + frame_s + slack
            found = None
            if hint:
                for f in frames:
                    if f.folder == hint["folder"] and f.name == hint["name"]:
                        # the named file, unless its time says it is another shot's (a renumbered card); a body
                        # whose clock was not read, or a card without file times, is matched by name alone
                        if not clock or not f.capture_time or lo <= f.capture_time <= hi:
                            found = f
                            break
            if found is None:
                cands = [f for f in frames if lo <= f.capture_time <= hi]
                found = min(cands, key=lambda f: (f.capture_time, is_raw_name(f.name))) if cands else None
            if found is None:
                return None
            # a raw+jpeg exposure is two files of one name: the JPEG is the frame, the RAW goes beside it
            stem = found.name.rsplit(".", 1)[0]
            pair = [f for f in frames if f.folder == found.folder and f.name.rsplit(".", 1)[0] == stem]
            jpeg = next((f for f in pair if not is_raw_name(f.name)), None)
            raw = next((f for f in pair if is_raw_name(f.name)), None)
            if jpeg is not None and raw is not None:
                self._raw_refs[serial] = raw
                return jpeg
            return found

        return pick

