"""The capture daemon: owns the rig's devices, the shoot store, the pipeline queue and the event bus.

One shot at a time: the booth has one subject and one trigger, and two overlapping shots would fight over
every camera's card and every bus. :meth:`Daemon.shoot` starts a shot on its own thread and returns its
id at once (the API answers the button press immediately and the page follows the events); a second
request while a shot runs raises :class:`DaemonBusy` naming the running shot and its state. A stored
``hair`` shoot (complete or incomplete) is queued for the pipeline; a ``calibration`` shot
(``shoot(kind="calibration")``: the target, for :mod:`recon.calibrate`) is stored the same way and never
queued — the hair pipeline would spend minutes on a picture of a target — neither when it ends, nor when a
restart resumes it, nor when a restart finds it unqueued. :meth:`Daemon.cancel_pipeline` cancels a shoot's
pending pipeline job (a booth retake, the console; :meth:`capture.queue.PipelineQueue.cancel`).

:meth:`Daemon.start` opens every device (reporting, not refusing, missing ones), finishes the shots a crash
left in the store's staging area (:meth:`capture.shot.Shot.resume`), queues stored shoots the queue does
not know yet (a crash between commit and enqueue) and starts the pipeline worker. :meth:`Daemon.stop`
waits for a running shot, stops the worker, closes every device and the event bus — no thread or file
descriptor of the daemon outlives it.

Every log record of a shot (its run, or its resume after a restart) carries the shot's id, as every record of
its pipeline job does (:mod:`capture.logcontext`).

With ``checks`` (a :class:`~capture.checks.CheckConfig`) every stored hair shot is checked right after it is
stored (:mod:`capture.checks`, on a ``checks-<id>`` thread: the shot has ended and the next one may start); the
result goes beside the shoot, into its manifest and onto the event stream (a ``checks`` event), and only then
is the shoot queued for the pipeline (the checks need the cores for their few seconds; a retake cancels the
job anyway). :meth:`Daemon.wait_checks` waits for a shot's checks.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from capture.calibration import Calibration, CalibrationMissing, rig_calibration
from capture.checks import CheckConfig, ShotChecker
from capture.devices import RigDevices
from capture.errors import CaptureError
from capture.events import EventBus
from capture.kinds import check_kind, shot_kind
from capture.logcontext import install_record_factory, shoot_context
from capture.queue import Job, PipelineQueue, QueueBusy
from capture.shot import Shot, ShotResult
from capture.state import ShotState
from capture.store import ShootStore, ShotNotFound, check_shot_id, checked_manifest
from rig.config import RigConfig
from rig.errors import RigError
from rig.triggers.base import FireReport

__all__ = ["Daemon", "DaemonBusy", "DaemonNotStarted", "NotAHairShoot", "ShootDamaged", "ShotWaitTimeout", "UnknownChannel"]

log = logging.getLogger(__name__)


class DaemonBusy(CaptureError, RuntimeError):
    """A shot (or a trigger test) is already running; the message names it and its state."""


class DaemonNotStarted(CaptureError, RuntimeError):
    """The daemon was asked to shoot before :meth:`Daemon.start` (or after :meth:`Daemon.stop`)."""


class NotAHairShoot(CaptureError, ValueError):
    """The hair pipeline was asked to run on a shoot that is not of a person (a calibration shoot)."""


class ShootDamaged(CaptureError, ValueError):
    """The pipeline was asked to run on a shoot whose manifest is unusable; the message says why, in one line."""


class Daemon:
    """The capture daemon of one rig (see the module docstring).

    ``clock`` gives epoch seconds (shot ids, history times); ``checkpoint`` is passed to every shot (crash tests);
    ``pipeline_worker=False`` queues stored shoots without running them in this process (``hairbooth replay``
    without ``--pipeline``): a later daemon on the same store runs them.
    """

    def __init__(
        self,
        config: RigConfig,
        devices: RigDevices,
        store: ShootStore,
        queue: PipelineQueue,
        events: EventBus,
        *,
        clock: Callable[[], float] = time.time,
        checkpoint: Callable[[str], None] | None = None,
        pipeline_worker: bool = True,
        checks: CheckConfig | None = None,
    ) -> None:
        install_record_factory()
        self.config = config
        self.devices = devices
        self.store = store
        self.queue = queue
        self.events = events
        self._clock = clock
        self._checkpoint = checkpoint
        self._pipeline_worker = pipeline_worker
        self._lock = threading.Lock()
        self._shot: Shot | None = None
        self._shot_thread: threading.Thread | None = None
        self._busy_with: str | None = None
        self._results: dict[str, ShotResult] = {}
        self._done = threading.Condition(self._lock)
        self._calibration: Calibration | None = None
        self.calibration_error: str | None = None
        self.resumed: list[ShotResult] = []
        self._deferred: dict[str, Path] = {}
        self._backlog: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._check_config = checks
        self._checker: ShotChecker | None = None
        self._checks: dict[str, dict[str, Any] | None] = {}  # shot id -> summary (None: it could not be checked)
        self._check_threads: dict[str, threading.Thread] = {}
        self._prepare: threading.Thread | None = None
        self._started = False
        self._stopped = False
        listeners = getattr(devices, "listeners", None)
        if listeners is not None:  # cameras going offline / re-bound by serial reach the event stream
            listeners.append(self._device_event)

    # ------------------------------------------------------------------ life cycle
    def _device_event(self, kind: str, data: dict[str, Any]) -> None:
        if not self._stopped:
            self.events.publish(kind, data)

    @property
    def started(self) -> bool:
        return self._started and not self._stopped

    def start(self) -> Daemon:
        """Repair the store's modes, open devices, resume interrupted shots, queue unqueued shoots, start the
        pipeline worker."""
        if self._stopped:
            raise DaemonNotStarted("a stopped daemon cannot be started again; build a new one")
        if self._started:
            return self
        self.store.repair_modes()
        try:
            self._calibration = rig_calibration(self.config)
            self.calibration_error = None
        except CaptureError as exc:
            self.calibration_error = str(exc)
            log.error("%s", exc)
        if self._check_config is not None and self._calibration is not None:
            ref = self._calibration.source.parent / "images"  # a calibration made inside a shoot: its photos
            self._checker = ShotChecker(self._calibration.model, config=self._check_config,
                                        reference_dir=ref if ref.is_dir() else None, store_shoots=self.store.shoots_dir,
                                        privacy=self.store.privacy, clock=self._clock)
            self._prepare = threading.Thread(target=self._prepare_checks, args=(self._checker,), name="checks-prepare",
                                             daemon=True)
            self._prepare.start()
        health = self.devices.open()
        failures = {h.device: (h.cause or h.state) for h in health if not h.ok}
        self.events.publish("rig", {"ok": not failures, "failures": failures})
        for dev, why in failures.items():
            log.warning("%s: %s", dev, why)
        self._started = True
        self._resume_staged()
        self._queue_unqueued()
        if self._pipeline_worker:
            self.queue.start()
        else:  # another process runs the jobs (hairbooth worker): its progress still reaches the event stream
            self.queue.watch()
        log.info("daemon for rig %s started: %d of %d cameras usable", self.config.rig_id, len(self.devices.usable),
                 len(self.devices.entries))
        return self

    def _resume_staged(self) -> None:
        for staging in self.store.staged():
            if self._calibration is None:
                log.error("shot %s was interrupted but cannot be resumed without a calibration; left in %s",
                          staging.shot_id, staging.root)
                continue
            with self._lock:
                self._busy_with = f"resuming {staging.shot_id}"
            with shoot_context(staging.shot_id):
                try:
                    result = Shot.resume(staging, self.devices, self.store, calibration=self._calibration,
                                         events=self.events, clock=self._clock, checkpoint=self._checkpoint)
                except (CaptureError, RigError, OSError) as exc:
                    log.exception("resuming shot %s failed; left in %s", staging.shot_id, staging.root)
                    self.events.publish("fault", {"device": "store", "cause": f"resuming shot {staging.shot_id}: {exc}"})
                    continue
                finally:
                    with self._lock:
                        self._busy_with = None
                log.warning("shot %s interrupted by a restart: %s", result.shot_id, result.state.value)
                self.resumed.append(result)
                self._results[result.shot_id] = result
                self._enqueue_result(result)

    def _queue_unqueued(self) -> None:
        known = self.queue.known_shoots()
        for sid in self.store.stored_ids():
            if sid in known:
                continue
            folder = self.store.shoots_dir / sid
            manifest, damaged = checked_manifest(folder)
            if damaged is not None:  # checked again at each start: queued once it is repaired
                log.warning("shoot %s is damaged (%s): not queued for the pipeline", sid, damaged)
                continue
            if shot_kind(manifest) != "hair":
                continue  # a calibration shoot: never queued (and so never "known"; checked again at each start)
            self._enqueue(sid, folder)

    def _enqueue_result(self, result: ShotResult) -> None:
        """Queue a shot that stored a shoot, if it is a hair shoot."""
        if not result.stored or result.shoot_dir is None:
            return
        if result.kind != "hair":
            log.info("%s shot %s stored in %s; not queued for the hair pipeline", result.kind, result.shot_id,
                     result.shoot_dir)
            return
        self._enqueue(result.shot_id, result.shoot_dir)

    def _enqueue(self, shot_id: str, shoot_dir: Path) -> Job | None:
        """Queue a stored hair shoot, unless ``pipeline.max_queued_jobs`` jobs already wait: then it is kept
        *deferred* (a ``pipeline`` event says so) and queued by :meth:`_queue_deferred` once there is room."""
        cap = int(self.config.pipeline.max_queued_jobs)
        waiting = self.queue.counts()["queued"]
        if waiting >= cap:
            with self._lock:
                new = shot_id not in self._deferred
                self._deferred[shot_id] = shoot_dir
            if new:
                log.warning("shoot %s stored; not queued yet: %d pipeline jobs already wait (pipeline.max_queued_jobs)",
                            shot_id, waiting)
                self.events.publish("pipeline", {"shot": shot_id, "job": None, "state": "deferred",
                                                 "error": f"processing is behind ({waiting} shoots wait): the photos are "
                                                          "kept and queued when there is room"})
            self._start_backlog()
            return None
        with self._lock:
            self._deferred.pop(shot_id, None)
        try:
            return self.queue.enqueue(shot_id, shoot_dir)
        except QueueBusy:
            return None

    def _start_backlog(self) -> None:
        with self._lock:
            if self._backlog is not None or self._stopped:
                return
            self._backlog = threading.Thread(target=self._queue_deferred, name="pipeline-backlog", daemon=True)
            self._backlog.start()

    def _queue_deferred(self, poll_s: float = 2.0) -> None:
        """Queue the deferred shoots, oldest first, as the queue makes room; ends when none is left (or at stop)."""
        while not self._stop_event.wait(poll_s):
            with self._lock:
                pending = sorted(self._deferred.items())
                if not pending:
                    self._backlog = None
                    return
            for sid, folder in pending:
                if self.queue.counts()["queued"] >= int(self.config.pipeline.max_queued_jobs):
                    break
                self._enqueue(sid, folder)

    def deferred(self) -> list[str]:
        """The stored hair shoots waiting for room in the pipeline queue, oldest first."""
        with self._lock:
            return sorted(self._deferred)

    def stop(self, timeout_s: float | None = None) -> None:
        """Wait for a running shot (``timeouts.shot_s`` by default), stop the queue, close devices and events."""
        if self._stopped:
            return
        self._stopped = True
        self._stop_event.set()
        t = self._shot_thread
        if t is not None:
            t.join(float(self.config.timeouts.shot_s) + 10.0 if timeout_s is None else timeout_s)
            if t.is_alive():
                log.error("shot thread still running at stop; aborting it")
                if self._shot is not None:
                    self._shot.abort_event.set()
                t.join(10.0)
        b = self._backlog
        if b is not None:
            b.join(10.0)
        with self._lock:
            checking = list(self._check_threads.values())
        for c in checking:  # a few seconds at most; the shoot is stored whatever they do
            c.join(30.0)
        if self._prepare is not None:
            self._prepare.join(30.0)
        self.queue.close()
        self.devices.close()
        self.events.close()
        log.info("daemon for rig %s stopped", self.config.rig_id)

    def __enter__(self) -> Daemon:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ shots
    @property
    def busy(self) -> str | None:
        """What the daemon is doing (``"shot <id> (collecting)"``), None when idle."""
        with self._lock:
            return self._busy_text()

    def _busy_text(self) -> str | None:
        if self._shot is not None:
            return f"shot {self._shot.shot_id} ({self._shot.state.value})"
        return self._busy_with

    def shoot(self, kind: str = "hair") -> str:
        """Start a shot of ``kind`` (``"hair"`` or ``"calibration"``); returns its id at once. :class:`DaemonBusy` while
        another shot runs, :class:`~capture.kinds.UnknownShotKind` for another kind."""
        check_kind(kind)
        if not self.started:
            raise DaemonNotStarted("the daemon is not running")
        if self._calibration is None:
            raise CalibrationMissing(self.calibration_error or "no calibration")
        with self._lock:
            busy = self._busy_text()
            if busy is not None:
                raise DaemonBusy(f"busy: {busy}; one shot at a time")
            shot_id = self.store.new_id(self._clock)
            shot = Shot(shot_id, self.devices, self.store, calibration=self._calibration, events=self.events,
                        clock=self._clock, checkpoint=self._checkpoint, kind=kind)
            self._shot = shot
            self._shot_thread = threading.Thread(target=self._run_shot, args=(shot,), name=f"shot-{shot_id}", daemon=True)
            self._shot_thread.start()
        return shot_id

    def shoot_and_wait(self, timeout_s: float | None = None, *, kind: str = "hair") -> ShotResult:
        """Start a shot and wait for its end (the replay command, tests, the benchmark)."""
        return self.wait(self.shoot(kind), timeout_s)

    def _run_shot(self, shot: Shot) -> None:
        with shoot_context(shot.shot_id):
            try:
                result = shot.run()
            except Exception as exc:  # a bug in the orchestration: the shot still ends, and says so
                log.exception("shot %s crashed", shot.shot_id)
                result = ShotResult(shot.shot_id, ShotState.FAILED, None, None, {},
                                    f"internal error: {type(exc).__name__}: {exc}", kind=shot.kind)
            if not self._start_checks(result):
                self._enqueue_result(result)
        with self._lock:
            self._results[shot.shot_id] = result
            if len(self._results) > 16:  # recent results only (wait() and status); the store holds the rest
                self._results.pop(next(iter(self._results)))
            self._shot = None
            self._done.notify_all()

    # ------------------------------------------------------------------ shot checks
    def _start_checks(self, result: ShotResult) -> bool:
        """Check a stored hair shot on its own thread (then queue it); False when it is not checked."""
        checker = self._checker
        if checker is None or not result.stored or result.shoot_dir is None or result.kind != "hair" or self._stopped:
            return False
        t = threading.Thread(target=self._run_checks, args=(checker, result), name=f"checks-{result.shot_id}", daemon=True)
        with self._lock:
            self._check_threads[result.shot_id] = t
        t.start()
        return True

    @staticmethod
    def _prepare_checks(checker: ShotChecker) -> None:
        try:
            log.info("shot checks: %d drift references made from the calibration photos", checker.prepare())
        except Exception:  # without references drift is judged against each camera's first shot instead
            log.exception("shot checks: the drift references could not be made")

    def _run_checks(self, checker: ShotChecker, result: ShotResult) -> None:
        assert result.shoot_dir is not None
        summary: dict[str, Any] | None = None
        with shoot_context(result.shot_id):
            try:
                if self._prepare is not None:
                    self._prepare.join()
                summary = checker.check(result.shot_id, result.shoot_dir).summary()
                self.events.publish("checks", {"shot": result.shot_id, "dir": str(result.shoot_dir), **summary})
            except Exception as exc:  # a check must never cost the shoot: it is stored, and is queued below
                log.exception("shot %s: the shot checks failed", result.shot_id)
                self.events.publish("checks", {"shot": result.shot_id, "dir": str(result.shoot_dir), "ok": None,
                                               "failures": [], "recalibrate": False, "retake": False,
                                               "reason": f"the shot could not be checked: {type(exc).__name__}: {exc}"})
            finally:
                try:
                    self._enqueue_result(result)
                except Exception:  # the queue closed under it (a stop that gave up waiting): the next start queues it
                    log.exception("shot %s: not queued after its checks", result.shot_id)
                with self._lock:
                    self._checks[result.shot_id] = summary
                    if len(self._checks) > 16:
                        self._checks.pop(next(iter(self._checks)))
                    self._check_threads.pop(result.shot_id, None)
                    self._done.notify_all()

    def wait_checks(self, shot_id: str, timeout_s: float | None = None) -> dict[str, Any] | None:
        """The checks summary of shot ``shot_id`` (:meth:`capture.checks.ShotChecks.summary`) once they ran; None
        when the shot is not checked (no checks configured, not a stored hair shot, the checks failed) or still
        checking after ``timeout_s``."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._lock:
            while shot_id not in self._checks and shot_id in self._check_threads:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._done.wait(left)
            return self._checks.get(shot_id)

    def wait(self, shot_id: str, timeout_s: float | None = None) -> ShotResult:
        """Block until shot ``shot_id`` has ended; :class:`TimeoutError` (a CaptureError) after ``timeout_s``."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._lock:
            while shot_id not in self._results:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise ShotWaitTimeout(f"shot {shot_id} still running after {timeout_s:g} s")
                self._done.wait(left)
            result = self._results[shot_id]
        t = self._shot_thread
        if t is not None and t.name == f"shot-{shot_id}":
            t.join(5.0)
        return result

    def abort(self) -> bool:
        """Ask the running shot to stop at its next step; False when nothing runs."""
        with self._lock:
            shot = self._shot
        if shot is None:
            return False
        shot.abort_event.set()
        return True

    # ------------------------------------------------------------------ trigger test
    def trigger_test(self, channel: int | None = None) -> dict[str, Any]:
        """Fire one channel (or all) with the configured pulse, outside a shot; returns the fire report."""
        chans = sorted(self.devices.channels)
        if channel is not None:
            if channel not in self.devices.channels:
                raise UnknownChannel(f"no camera is wired to trigger channel {channel} (channels {chans[0]}..{chans[-1]})"
                                     if chans else f"no camera is wired to trigger channel {channel}")
            chans = [channel]
        if not chans:
            raise CaptureError("no camera of this rig has a trigger channel")
        with self._lock:
            busy = self._busy_text()
            if busy is not None:
                raise DaemonBusy(f"busy: {busy}; the trigger test waits for the shot")
            self._busy_with = "trigger test"
        try:
            report: FireReport = self.devices.fire(chans)
        finally:
            with self._lock:
                self._busy_with = None
        return {
            "channels": list(report.channels),
            "spread_ms": report.spread_ms,
            "feedback_spread_ms": report.feedback_spread_ms,
            "fired": len(report.asserted_ns),
            "missing_feedback": sorted(set(report.channels) - set(report.feedback_ns)) if report.feedback_ns else [],
        }

    def apply_settings(self) -> dict[str, Any]:
        """Push the rig's settings to every camera now, outside a shot (the console's "apply to all"); what each
        camera could not take is in the answer (:meth:`capture.devices.RigDevices.apply_settings`)."""
        with self._lock:
            busy = self._busy_text()
            if busy is not None:
                raise DaemonBusy(f"busy: {busy}; the settings wait for the shot")
            self._busy_with = "applying settings"
        try:
            out = self.devices.apply_settings(timeout_s=float(self.config.timeouts.camera_open_s))
        finally:
            with self._lock:
                self._busy_with = None
        log.info("rig settings applied: %d camera(s) match, %d cannot take some, %d failed", len(out["applied"]),
                 len(out["unsupported"]), len(out["errors"]))
        return out

    # ------------------------------------------------------------------ status for the API
    def status(self) -> dict[str, Any]:
        """What the daemon is doing now; cheap (no device calls)."""
        with self._lock:
            shot = self._shot
            last = next(reversed(self._results.values()), None) if self._results else None
            busy = self._busy_text()
        return {
            "rig_id": self.config.rig_id,
            "running": self.started,
            "busy": busy,
            "shot": None if shot is None else {"id": shot.shot_id, "state": shot.state.value, "kind": shot.kind},
            "last_shot": None if last is None else last.to_json(),
            "cameras": {"configured": len(self.devices.entries), "usable": len(self.devices.usable)},
            "trigger_error": self.devices.trigger_error,
            "calibration": None if self._calibration is None else self._calibration.ref,
            "calibration_error": self.calibration_error,
            "pipeline": self._pipeline_summary(),
            "last_event_id": self.events.last_id,
        }

    def _pipeline_summary(self) -> dict[str, Any]:
        """The queue's summary plus the cap: ``deferred`` shoots (stored, waiting for room), ``max_queued_jobs`` and
        ``behind`` (the queue is at its cap or shoots wait for room: a new shoot would be deferred)."""
        out = self.queue.summary()
        cap = int(self.config.pipeline.max_queued_jobs)
        deferred = len(self.deferred())
        out.update(deferred=deferred, max_queued_jobs=cap, behind=deferred > 0 or out["counts"]["queued"] >= cap)
        return out

    def rig(self) -> dict[str, Any]:
        """Every device, in rig order (the camera statuses are refreshed unless a shot is using the cameras)."""
        return self.devices.rig_json(refresh=self.busy is None)

    def shots(self, limit: int = 100) -> list[dict[str, Any]]:
        """Newest first: id, where it is, kind, manifest status, trigger time, cameras ok / expected, states,
        and ``damaged``: None, or one line saying why the shot's manifest is unusable (its other fields are
        then what the journal and the queue still say; the other shots list as usual). A shoot waiting for room
        in the pipeline queue has ``pipeline`` state ``deferred``."""
        out: list[dict[str, Any]] = []
        jobs = {j.shoot_id: j for j in reversed(self.queue.jobs(limit=1000))}
        deferred = set(self.deferred())
        for sid, where, folder in self.store.iter_shots():
            if len(out) >= limit:
                break
            m, damaged = checked_manifest(folder)
            cams = (m or {}).get("cameras") or []
            job = jobs.get(sid)
            out.append({
                "id": sid, "where": where, "kind": self._kind(sid, where, m), "dir": str(folder), "damaged": damaged,
                "status": (m or {}).get("status"),
                "trigger_time": (m or {}).get("trigger_time"),
                "cameras_ok": sum(c.get("status") == "ok" for c in cams), "cameras": len(cams),
                "state": self._capture_state(sid, where, m),
                "pipeline": {"id": None, "state": "deferred", "error": None} if sid in deferred and job is None
                else None if job is None else {"id": job.id, "state": job.state, "error": job.error},
            })  # fmt: skip
        return out

    @staticmethod
    def _manifest_of(folder: Path) -> dict[str, Any] | None:
        """The shoot's manifest when it is there and valid (None when missing or damaged)."""
        return checked_manifest(folder)[0]

    def _kind(self, sid: str, where: str, manifest: dict[str, Any] | None) -> str:
        """The shot's kind: the live shot's, else the manifest's, else (failed / staged shots) the journal's."""
        with self._lock:
            if self._shot is not None and self._shot.shot_id == sid:
                return self._shot.kind
        if where != "stored" and not (manifest and isinstance(manifest.get("capture"), dict)):
            return shot_kind(journal=self.store.journal(sid))
        return shot_kind(manifest)

    def _capture_state(self, sid: str, where: str, manifest: dict[str, Any] | None) -> str | None:
        with self._lock:
            if self._shot is not None and self._shot.shot_id == sid:
                return self._shot.state.value
        if manifest and isinstance(manifest.get("capture"), dict):
            state = manifest["capture"].get("state")
        elif where != "stored":
            j = self.store.journal(sid)
            state = None if j is None else j.get("state")
        else:
            state = None
        return None if state is None else str(state)

    def shot(self, shot_id: str) -> dict[str, Any]:
        """One shot: kind, manifest, capture state and history, pipeline jobs, ``damaged`` (as in :meth:`shots`;
        the manifest is then None), ``deferred`` (stored, waiting for room in the pipeline queue).
        :class:`ShotNotFound` if unknown."""
        check_shot_id(shot_id)
        where, folder = self.store.locate(shot_id)
        manifest, damaged = checked_manifest(folder)
        with self._lock:
            live = self._shot if self._shot is not None and self._shot.shot_id == shot_id else None
        capture: dict[str, Any]
        if live is not None:
            capture = {"state": live.state.value, "history": live.machine.history_json()}
        elif manifest and isinstance(manifest.get("capture"), dict):
            capture = manifest["capture"]
        else:
            j = self.store.journal(shot_id) or {}
            capture = {"state": j.get("state"), "history": j.get("history", [])}
        jobs = [j.to_json() for j in self.queue.jobs(shoot_id=shot_id)]
        deferred = shot_id in self.deferred()
        files = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() and not p.name.startswith("."))
        return {"id": shot_id, "where": where, "kind": self._kind(shot_id, where, manifest), "dir": str(folder),
                "manifest": manifest, "damaged": damaged, "capture": capture, "pipeline": jobs, "deferred": deferred,
                "files": files}

    def shot_file(self, shot_id: str, relpath: str) -> Path:
        return self.store.safe_file(shot_id, relpath)

    def pipeline(self) -> dict[str, Any]:
        return {"summary": self.queue.summary(), "jobs": [j.to_json() for j in self.queue.jobs(limit=100)]}

    def rerun_pipeline(self, shot_id: str, stage: str | None = None) -> Job:
        """Queue a stored hair shoot again (whole pipeline, or from ``stage``); :class:`NotAHairShoot` for a
        calibration shoot, :class:`ShootDamaged` for one whose manifest is unusable (the pipeline would only
        fail on it)."""
        where, folder = self.store.locate(shot_id)
        if where != "stored":
            raise ShotNotFound(f"shot {shot_id} is {where}, not a stored shoot: nothing to reconstruct")
        manifest, damaged = checked_manifest(folder)
        if damaged is not None:
            raise ShootDamaged(f"shot {shot_id} is damaged ({damaged}): the pipeline cannot run on it")
        kind = shot_kind(manifest)
        if kind != "hair":
            raise NotAHairShoot(f"shot {shot_id} is a {kind} shoot: the hair pipeline does not run on it")
        if self.queue.latest_for(shot_id) is None:
            return self.queue.enqueue(shot_id, folder, stage=stage)
        return self.queue.rerun(shot_id, stage=stage)


    def cancel_pipeline(self, shot_id: str, *, reason: str = "on request") -> Job | None:
        """Cancel the pending pipeline job of shot ``shot_id`` (``reason`` completes "cancelled …"); None when it has
        none. A queued job is cancelled at once, a running one at the pipeline's next progress report.
        :class:`ShotNotFound` for an unknown shot."""
        self.store.locate(shot_id)
        return self.queue.cancel(shot_id, reason=reason)


class UnknownChannel(CaptureError, ValueError):
    """A trigger test named a channel no camera is wired to."""


class ShotWaitTimeout(CaptureError, TimeoutError):
    """A shot did not end within the time a caller waited for it."""
