"""The persistent pipeline queue: stored shoots wait here for the in-process reconstruction pipeline.

Jobs live in an sqlite3 database (stdlib; one file, crash-safe transactions) so a queue survives a crash
or a power cut. One worker thread runs the injected :class:`~capture.pipeline.Pipeline`, one job at a time —
reconstruction takes all the cores, so two jobs at once would only make both slower::

    pipeline(shoot_dir, progress) -> dict                           # the report, stored as JSON
    pipeline(shoot_dir, progress, force=("stage",)) -> dict         # a stage re-run on request

``progress(stage, fraction, message)`` (:class:`hairfit.progress.Progress`) may be called from the pipeline at
any rate; the queue keeps the latest report per job (:class:`JobProgress`) and forwards it as a ``pipeline``
event. Every log record of a job carries its shoot id (:mod:`capture.logcontext`).

Job states: ``queued → running → done | failed | cancelled`` (``error`` holds the one-line reason). A job found
``running`` when the queue opens was interrupted by a crash: it goes back to ``queued`` (``attempts`` counts
the starts) and runs again. Times are epoch seconds (``enqueued_at``, ``started_at``, ``finished_at``,
``cancel_at``).

Cancelling (:meth:`PipelineQueue.cancel`; a booth retake, the console): a ``queued`` job becomes ``cancelled`` at
once and never runs. A ``running`` job cannot be stopped from outside its thread, so the request is stored
(``cancel_at``, ``cancel_reason``: persistent, so a request made through another process's queue on the same
database counts too) and the job's ``progress`` callback raises :class:`~capture.errors.JobCancelled` at the
pipeline's next progress report; whatever the pipeline raises after a cancel request (it may wrap the
exception) ends the job ``cancelled``. A pipeline that finishes without another progress report ends ``done``:
its outputs exist, and saying otherwise would be false. A job that was ``running`` with a cancel request when
the daemon crashed ends ``cancelled`` at the restart instead of running again.

Several processes may share one database (``hairbooth daemon --no-pipeline`` storing and queueing shots,
``hairbooth worker`` processes running them): a job is claimed in one write transaction (``BEGIN IMMEDIATE``),
so no two workers run it, and each claim names its worker (``worker``). A worker holds an exclusive ``flock``
on its own file in ``<db>.workers/`` while it runs; the kernel drops the lock when the process ends, however it
ends. So a ``running`` job is taken for interrupted — and re-queued, as above — only when its worker's lock is
free: when a queue opens, and every few seconds while a worker waits for work. Another process opening the
database never re-queues a job that a live worker is running. :meth:`PipelineQueue.watch` turns what other
processes do to the jobs into this process's ``pipeline`` events (a capture-only daemon's booth page follows
the job a separate worker runs).

A database whose ``jobs`` table is not of this schema is refused (:class:`QueueSchemaError`) rather than
guessed at.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import secrets
import sqlite3
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from capture.errors import CaptureError, JobCancelled
from capture.events import EventBus
from capture.files import FILE_MODE, PRIVATE, Privacy
from capture.logcontext import install_record_factory, shoot_context
from capture.pipeline import Pipeline

__all__ = ["JOB_STATES", "PENDING_STATES", "Job", "JobNotFound", "JobProgress", "PipelineQueue", "QueueBusy",
           "QueueSchemaError"]

log = logging.getLogger(__name__)

JOB_STATES = ("queued", "running", "done", "failed", "cancelled")
#: states of a job that still has work ahead (at most one per shoot)
PENDING_STATES = ("queued", "running")

_TABLE = """
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    shoot_id TEXT NOT NULL,
    shoot_dir TEXT NOT NULL,
    stage TEXT,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed', 'cancelled')),
    enqueued_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    attempts INTEGER NOT NULL DEFAULT 0,
    error TEXT,
    report TEXT,
    progress TEXT,
    cancel_at REAL,
    cancel_reason TEXT,
    worker TEXT
)
"""
_INDEXES = ("CREATE INDEX IF NOT EXISTS jobs_state ON jobs (state, id)",
            "CREATE INDEX IF NOT EXISTS jobs_shoot ON jobs (shoot_id, id)")
#: how often a waiting worker looks for jobs whose worker died (s)
_SWEEP_S = 5.0
_COLS = ("id, shoot_id, shoot_dir, stage, state, enqueued_at, started_at, finished_at, attempts, error, report, progress, "
         "cancel_at, cancel_reason")


class JobNotFound(CaptureError, LookupError):
    """No pipeline job (or no job for a shoot) with that id."""


class QueueBusy(CaptureError, RuntimeError):
    """A shoot already has a queued or running job."""


class QueueSchemaError(CaptureError, RuntimeError):
    """The queue database's ``jobs`` table is not of the schema this code uses."""


@dataclass(frozen=True)
class JobProgress:
    """A job's latest progress report: ``fraction`` (in [0, 1]) of pipeline stage ``stage``, and its message."""

    stage: str
    fraction: float
    message: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"stage": self.stage, "fraction": self.fraction, "message": self.message}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> JobProgress:
        return cls(str(d["stage"]), float(d["fraction"]), str(d.get("message", "")))


@dataclass(frozen=True)
class Job:
    """One pipeline job as stored. ``seconds`` is the run time of a finished job; ``cancel_at`` (epoch s) and
    ``cancel_reason`` are set once a cancel was requested (a running job keeps running until its next progress
    report)."""

    id: int
    shoot_id: str
    shoot_dir: str
    stage: str | None
    state: str
    enqueued_at: float
    started_at: float | None
    finished_at: float | None
    attempts: int
    error: str | None
    report: dict[str, Any] | None
    progress: JobProgress | None
    cancel_at: float | None = None
    cancel_reason: str | None = None

    @property
    def pending(self) -> bool:
        """Queued or running: work still ahead (what :meth:`PipelineQueue.cancel` acts on)."""
        return self.state in PENDING_STATES

    @property
    def cancelling(self) -> bool:
        """Running, with a cancel request it has not reached yet."""
        return self.state == "running" and self.cancel_at is not None

    @property
    def seconds(self) -> float | None:
        if self.started_at is None or self.finished_at is None:
            return None
        return self.finished_at - self.started_at

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id, "shoot_id": self.shoot_id, "shoot_dir": self.shoot_dir, "stage": self.stage,
            "state": self.state, "enqueued_at": self.enqueued_at, "started_at": self.started_at,
            "finished_at": self.finished_at, "seconds": self.seconds, "attempts": self.attempts,
            "error": self.error, "report": self.report,
            "progress": None if self.progress is None else self.progress.to_json(),
            "cancel_at": self.cancel_at, "cancel_reason": self.cancel_reason, "cancelling": self.cancelling,
        }  # fmt: skip


class PipelineQueue:
    """Jobs in ``db_path``; :meth:`start` launches the worker thread, :meth:`stop` joins it.

    ``pipeline`` is what each job runs (:class:`~capture.pipeline.Pipeline`); ``events`` (optional) receives
    ``pipeline`` events; ``clock`` gives epoch seconds; ``privacy`` (the store's, :mod:`capture.files`) gives the
    database files and each job's outputs their private mode and group.
    """

    def __init__(
        self,
        db_path: str | Path,
        pipeline: Pipeline,
        *,
        events: EventBus | None = None,
        clock: Callable[[], float] = time.time,
        privacy: Privacy = PRIVATE,
    ) -> None:
        install_record_factory()
        self.db_path = Path(db_path)
        self._privacy = privacy
        privacy.mkdir(self.db_path.parent, parents=True, exist_ok=True)
        self._create_db_file()
        self._pipeline = pipeline
        self._events = events
        self._clock = clock
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._db = sqlite3.connect(str(self.db_path), check_same_thread=False, isolation_level=None, timeout=10.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        try:
            self._open_schema()
            self._make_private()
        except BaseException:
            self._db.close()
            raise
        self._thread: threading.Thread | None = None
        self._worker_id: str | None = None
        self._worker_fd: int | None = None
        self._watcher: threading.Thread | None = None
        self._watch_stop = threading.Event()
        self._stopping = False
        self._current: int | None = None
        self._closed = False
        self._requeue_interrupted()

    # ------------------------------------------------------------------ storage
    def _create_db_file(self) -> None:
        """Create an empty database file of the private mode (sqlite would take the umask's, and its ``-wal`` and
        ``-shm`` files copy the database's mode)."""
        try:
            fd = os.open(self.db_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, FILE_MODE)
        except FileExistsError:
            return
        try:
            self._privacy.fix_fd(fd)
        finally:
            os.close(fd)

    def _make_private(self) -> None:
        """The database and its ``-wal``/``-shm`` files: 0640 and the store's group (:mod:`capture.files`)."""
        for p in (self.db_path, self.db_path.with_name(self.db_path.name + "-wal"),
                  self.db_path.with_name(self.db_path.name + "-shm")):
            if p.exists():
                self._privacy.fix(p)

    def _open_schema(self) -> None:
        """Create the table and its indexes in a new database; refuse a ``jobs`` table of another schema."""
        with self._lock:
            self._db.execute(_TABLE)
            cols = {r[1] for r in self._db.execute("PRAGMA table_info(jobs)")}
            sql = self._db.execute("SELECT sql FROM sqlite_master WHERE type='table' AND name='jobs'").fetchone()[0]
            missing = [c for c in _COLS.split(", ") if c not in cols]
            if missing or "'cancelled'" not in sql:
                lacks = f"column(s) {', '.join(missing)}" if missing else "the 'cancelled' job state"
                raise QueueSchemaError(f"pipeline queue {self.db_path}: its jobs table lacks {lacks}; not a queue "
                                       "database of this version (move it aside to start an empty queue)")
            if "worker" not in cols:  # a queue of the version before separate workers: the column is added
                self._db.execute("ALTER TABLE jobs ADD COLUMN worker TEXT")
            for ddl in _INDEXES:
                self._db.execute(ddl)

    def _requeue_interrupted(self) -> None:
        """Jobs left ``running`` by a worker that is gone: re-queued (or ``cancelled``, when that was asked)."""
        with self._lock, self._write():
            rows = self._db.execute("SELECT id, worker FROM jobs WHERE state='running'").fetchall()
            dead = [int(i) for i, worker in rows if not self._worker_alive(worker)]
            if not dead:
                return
            now = self._clock()
            ids = ",".join(str(i) for i in dead)  # integers from the database itself
            cur = self._db.execute(
                "UPDATE jobs SET state='cancelled', finished_at=?, error='cancelled ' || COALESCE(cancel_reason, 'on request') "
                f"|| ' (the daemon restarted before it stopped)' WHERE id IN ({ids}) AND cancel_at IS NOT NULL", (now,)
            )
            if cur.rowcount:
                log.warning("%d pipeline job(s) cancelled while running when the daemon stopped: left cancelled", cur.rowcount)
            cur = self._db.execute(
                "UPDATE jobs SET state='queued', started_at=NULL, worker=NULL, error='interrupted (daemon restarted); re-queued' "
                f"WHERE id IN ({ids}) AND state='running'"
            )
            if cur.rowcount:
                log.warning("re-queued %d pipeline job(s) interrupted by a restart", cur.rowcount)

    # ------------------------------------------------------------------ workers of this database
    @property
    def workers_dir(self) -> Path:
        """Where each live worker holds its lock file (``<db>.workers/``)."""
        return self.db_path.with_name(self.db_path.name + ".workers")

    def _worker_alive(self, worker: str | None) -> bool:
        """Whether the worker of that id still holds its lock (None, an old row without one: no)."""
        if not worker or "/" in worker or worker.startswith("."):
            return False
        if worker == self._worker_id:
            return True
        try:
            fd = os.open(self.workers_dir / f"{worker}.lock", os.O_RDONLY | os.O_CLOEXEC)
        except FileNotFoundError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)
        with contextlib.suppress(OSError):  # a dead worker's file: tidy it away
            (self.workers_dir / f"{worker}.lock").unlink()
        return False

    def live_workers(self) -> int:
        """How many processes run this database's jobs now (this one included)."""
        try:
            names = [p.stem for p in self.workers_dir.glob("*.lock")]
        except OSError:
            return 0
        return sum(self._worker_alive(n) for n in names)

    def _hold_worker_lock(self) -> None:
        self._privacy.mkdir(self.workers_dir, exist_ok=True)
        worker = f"{os.getpid()}-{secrets.token_hex(4)}"
        fd = self._privacy.open_new(self.workers_dir / f"{worker}.lock")
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a new file of our own: never blocks
        self._worker_id, self._worker_fd = worker, fd

    def _drop_worker_lock(self) -> None:
        if self._worker_fd is None:
            return
        with contextlib.suppress(OSError):
            (self.workers_dir / f"{self._worker_id}.lock").unlink()
        os.close(self._worker_fd)
        self._worker_id, self._worker_fd = None, None

    @contextlib.contextmanager
    def _write(self) -> Iterator[None]:
        """One write transaction taken at its start (``BEGIN IMMEDIATE``): what it reads no other process changes
        before it commits."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    @staticmethod
    def _row(r: tuple[Any, ...]) -> Job:
        return Job(
            id=r[0], shoot_id=r[1], shoot_dir=r[2], stage=r[3], state=r[4], enqueued_at=r[5], started_at=r[6],
            finished_at=r[7], attempts=r[8], error=r[9], report=None if r[10] is None else json.loads(r[10]),
            progress=None if r[11] is None else JobProgress.from_json(json.loads(r[11])), cancel_at=r[12],
            cancel_reason=r[13],
        )  # fmt: skip

    def enqueue(self, shoot_id: str, shoot_dir: str | Path, *, stage: str | None = None) -> Job:
        """Queue a shoot (a stage re-run with ``stage``); :class:`QueueBusy` if it already has a pending job."""
        with self._lock:
            self._check_open()
            with self._write():
                busy = self._db.execute(
                    "SELECT id, state FROM jobs WHERE shoot_id=? AND state IN ('queued','running') ORDER BY id LIMIT 1",
                    (shoot_id,)).fetchone()
                if busy:
                    raise QueueBusy(f"shoot {shoot_id} already has pipeline job {busy[0]} ({busy[1]})")
                cur = self._db.execute(
                    "INSERT INTO jobs (shoot_id, shoot_dir, stage, state, enqueued_at) VALUES (?, ?, ?, 'queued', ?)",
                    (shoot_id, str(shoot_dir), stage, self._clock()),
                )
            job = self.job(int(cur.lastrowid or 0))
            self._wake.notify_all()
        log.info("queued pipeline job %d for shoot %s%s", job.id, shoot_id, f" (stage {stage})" if stage else "")
        self._publish(job)
        return job

    def cancel(self, shoot_id: str, *, reason: str = "on request") -> Job | None:
        """Cancel the shoot's queued or running job (module docstring); None when it has none.

        ``reason`` completes "cancelled …" in the job's ``error`` (e.g. ``"by a retake (booth page)"``). A queued
        job is returned ``cancelled``; a running one ``running`` with ``cancel_at`` set — it ends ``cancelled`` at
        the pipeline's next progress report (a ``pipeline`` event says so). Asking twice keeps the first request.
        """
        reason = " ".join(str(reason).split()) or "on request"
        with self._lock:
            self._check_open()
            with self._write():
                r = self._db.execute(
                    "SELECT id, state FROM jobs WHERE shoot_id=? AND state IN ('queued','running') ORDER BY id DESC LIMIT 1",
                    (shoot_id,),
                ).fetchone()
                if r is None:
                    return None
                job_id, state = int(r[0]), str(r[1])
                now = self._clock()
                if state == "queued":
                    self._db.execute(
                        "UPDATE jobs SET state='cancelled', finished_at=?, cancel_at=?, cancel_reason=?, error=? WHERE id=?",
                        (now, now, reason, f"cancelled {reason}", job_id),
                    )
                else:
                    self._db.execute(
                        "UPDATE jobs SET cancel_at=COALESCE(cancel_at, ?), cancel_reason=COALESCE(cancel_reason, ?) WHERE id=?",
                        (now, reason, job_id),
                    )
            job = self.job(job_id)
        if job.state == "cancelled":
            log.info("pipeline job %d (shoot %s) cancelled before it ran: %s", job.id, shoot_id, reason)
        else:
            log.info("pipeline job %d (shoot %s) running: cancel requested (%s); it stops at its next progress report",
                     job.id, shoot_id, reason)
        self._publish(job)
        return job

    def rerun(self, shoot_id: str, *, stage: str | None = None) -> Job:
        """Run a shoot's pipeline again (the whole of it, or from ``stage``); it must have had a job before."""
        last = self.latest_for(shoot_id)
        if last is None:
            raise JobNotFound(f"shoot {shoot_id} has never been queued for the pipeline")
        return self.enqueue(shoot_id, last.shoot_dir, stage=stage)

    def job(self, job_id: int) -> Job:
        with self._lock:
            self._check_open()
            r = self._db.execute(f"SELECT {_COLS} FROM jobs WHERE id=?", (job_id,)).fetchone()
        if r is None:
            raise JobNotFound(f"no pipeline job {job_id}")
        return self._row(r)

    def jobs(self, *, shoot_id: str | None = None, limit: int = 200) -> list[Job]:
        """Newest first."""
        with self._lock:
            self._check_open()
            if shoot_id is None:
                rows = self._db.execute(f"SELECT {_COLS} FROM jobs ORDER BY id DESC LIMIT ?", (limit,)).fetchall()
            else:
                rows = self._db.execute(
                    f"SELECT {_COLS} FROM jobs WHERE shoot_id=? ORDER BY id DESC LIMIT ?", (shoot_id, limit)
                ).fetchall()
        return [self._row(r) for r in rows]

    def latest_for(self, shoot_id: str) -> Job | None:
        js = self.jobs(shoot_id=shoot_id, limit=1)
        return js[0] if js else None

    def known_shoots(self) -> set[str]:
        with self._lock:
            self._check_open()
            return {r[0] for r in self._db.execute("SELECT DISTINCT shoot_id FROM jobs")}

    def counts(self) -> dict[str, int]:
        with self._lock:
            self._check_open()
            got = dict(self._db.execute("SELECT state, COUNT(*) FROM jobs GROUP BY state").fetchall())
        return {s: int(got.get(s, 0)) for s in JOB_STATES}

    def summary(self) -> dict[str, Any]:
        """Job counts, the job this process runs, and whether any worker (this process's or another's) runs jobs."""
        workers = self.live_workers()
        return {"counts": self.counts(), "running": self._current, "worker": self.running or workers > 0,
                "workers": workers}

    # ------------------------------------------------------------------ worker
    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        with self._lock:
            self._check_open()
            if self.running:
                return
            self._stopping = False
            if self._worker_fd is None:
                self._hold_worker_lock()
            self._thread = threading.Thread(target=self._loop, name="pipeline-queue", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 30.0) -> bool:
        """Stop the worker after its current job; True when the thread has ended within ``timeout_s``."""
        with self._lock:
            self._stopping = True
            self._wake.notify_all()
            t = self._thread
        if t is not None:
            t.join(timeout_s)
            if t.is_alive():
                log.warning("pipeline worker still running job %s after %.0f s; it will be re-queued at restart",
                            self._current, timeout_s)
                return False
        self._thread = None
        with self._lock:
            self._drop_worker_lock()
        return True

    def watch(self, interval_s: float = 0.5) -> None:
        """Publish ``pipeline`` events for what other processes do to the jobs (a worker's progress and its job's end:
        :meth:`start` publishes this process's own), polling the database every ``interval_s`` until :meth:`close`.
        For a process that runs no worker itself: the capture-only daemon, whose booth page follows the job."""
        with self._lock:
            self._check_open()
            if self._events is None or self._watcher is not None:
                return
            self._watch_stop.clear()
            self._watcher = threading.Thread(target=self._watch_loop, args=(interval_s,), name="pipeline-watch",
                                             daemon=True)
            self._watcher.start()

    def _watch_loop(self, interval_s: float) -> None:
        seen: dict[int, tuple[Any, ...]] = {}
        while not self._watch_stop.wait(interval_s):
            with self._lock:
                if self._closed:
                    return
                ids = ",".join(str(i) for i in seen)  # integers from the database itself
                rows = self._db.execute(f"SELECT {_COLS} FROM jobs WHERE state IN ('queued','running')"
                                        + (f" OR id IN ({ids})" if ids else "")).fetchall()
            for job in map(self._row, rows):
                key = (job.state, job.progress, job.cancel_at)
                before = seen.get(job.id)
                if job.pending:
                    seen[job.id] = key
                else:
                    seen.pop(job.id, None)
                if before == key or (before is None and job.state == "queued"):  # a new queued job: its enqueuer said so
                    continue
                progressed = before is not None and before[0] == job.state == "running" and before[2] == job.cancel_at
                if progressed and job.progress is not None and self._events is not None:  # only its progress changed
                    self._events.publish("pipeline", {"job": job.id, "shot": job.shoot_id, "state": "running",
                                                      **job.progress.to_json()})
                else:
                    self._publish(job)

    def close(self, timeout_s: float = 30.0) -> None:
        """Stop the worker (and the watcher) and close the database."""
        self._watch_stop.set()
        if self._watcher is not None:
            self._watcher.join(timeout_s)
            self._watcher = None
        ended = self.stop(timeout_s)
        with self._lock:
            if not self._closed and ended:
                self._db.close()
                self._closed = True

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until no job is queued or running (tests and the replay command)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            c = self.counts()
            if c["queued"] == 0 and c["running"] == 0:
                return True
            time.sleep(0.02)
        return False

    def _check_open(self) -> None:
        if self._closed:
            raise CaptureError(f"pipeline queue {self.db_path} is closed")

    def _claim(self) -> Job | None:
        """The oldest queued job, now ``running`` under this worker (one transaction: no other worker gets it)."""
        swept = time.monotonic()
        with self._lock:
            while not self._stopping:
                with self._write():
                    r = self._db.execute(
                        "UPDATE jobs SET state='running', started_at=?, finished_at=NULL, attempts=attempts+1, error=NULL, "
                        "progress=NULL, worker=? WHERE id=(SELECT id FROM jobs WHERE state='queued' ORDER BY id LIMIT 1) "
                        "RETURNING id", (self._clock(), self._worker_id)).fetchone()
                if r is not None:
                    self._current = int(r[0])
                    return self.job(int(r[0]))
                if time.monotonic() - swept >= _SWEEP_S:  # a worker of another process that died mid-job
                    self._requeue_interrupted()
                    swept = time.monotonic()
                self._wake.wait(1.0)
            return None

    def _loop(self) -> None:
        while True:
            job = self._claim()
            if job is None:
                return
            with shoot_context(job.shoot_id):  # every record of the job, its pipeline's threads included
                self._publish(job)
                self._run(job)

    def _run(self, job: Job) -> None:
        log.info("pipeline job %d: shoot %s starts", job.id, job.shoot_id)

        def progress(stage: str, fraction: float, message: str = "", /) -> None:
            p = JobProgress(str(stage), float(fraction), str(message)).to_json()
            with self._lock:
                if not self._closed:
                    # one indexed read per report: cheap next to the write below, and it sees a cancel request made
                    # by another process on the same database as well
                    why = self._cancel_reason(job.id)
                    if why is not None:
                        raise JobCancelled(f"pipeline job {job.id} (shoot {job.shoot_id}) cancelled {why}")
                    self._db.execute("UPDATE jobs SET progress=? WHERE id=?", (json.dumps(p), job.id))
            if self._events is not None:
                self._events.publish("pipeline", {"job": job.id, "shot": job.shoot_id, "state": "running", **p})

        try:
            if job.stage:
                report = self._pipeline(Path(job.shoot_dir), progress, force=(job.stage,))
            else:
                report = self._pipeline(Path(job.shoot_dir), progress)
            text: str | None = json.dumps(report, default=str)
            state, error = "done", None
            if self._cancel_reason(job.id) is not None:
                log.info("pipeline job %d (shoot %s) finished before its cancel request took effect", job.id, job.shoot_id)
        except Exception as exc:  # a failed reconstruction must not kill the worker; the job records why
            text = None
            why = self._cancel_reason(job.id)
            if why is not None or isinstance(exc, JobCancelled):
                state, error = "cancelled", f"cancelled {why or 'on request'}"
                log.info("pipeline job %d (shoot %s) %s", job.id, job.shoot_id, error)
            else:
                state, error = "failed", " ".join(f"{type(exc).__name__}: {exc}".split())
                log.warning("pipeline job %d (shoot %s) failed: %s", job.id, job.shoot_id, error)
                log.debug("pipeline job %d traceback:\n%s", job.id, traceback.format_exc())
        self._make_outputs_private(job)
        with self._lock:
            if self._closed:
                return
            self._db.execute("UPDATE jobs SET state=?, finished_at=?, error=?, report=? WHERE id=?",
                             (state, self._clock(), error, text, job.id))
            self._current = None
            done = self.job(job.id)
        log.info("pipeline job %d: shoot %s %s in %.1f s", job.id, job.shoot_id, state, done.seconds or 0.0)
        self._publish(done)

    def _make_outputs_private(self, job: Job) -> None:
        """The pipeline writes its outputs into the shoot with the umask's modes: give them the store's (only inside
        the store this queue belongs to — the folder of its database — never a folder elsewhere)."""
        try:
            shoot = Path(job.shoot_dir).resolve()
            if not shoot.is_relative_to(self.db_path.parent.resolve()):
                return
            fixed = self._privacy.repair(shoot)
            if fixed:
                log.debug("pipeline job %d: made %d output path(s) private", job.id, fixed)
        except OSError as exc:
            log.warning("pipeline job %d (shoot %s): cannot make its outputs private: %s", job.id, job.shoot_id, exc)

    def _cancel_reason(self, job_id: int) -> str | None:
        """The stored cancel reason of job ``job_id`` (None: no cancel requested, or the queue is closed)."""
        with self._lock:
            if self._closed:
                return None
            r = self._db.execute("SELECT cancel_reason FROM jobs WHERE id=? AND cancel_at IS NOT NULL", (job_id,)).fetchone()
        return None if r is None else str(r[0] or "on request")

    def _publish(self, job: Job) -> None:
        if self._events is not None:
            d: dict[str, Any] = {"job": job.id, "shot": job.shoot_id, "state": job.state, "stage": job.stage}
            if job.error:
                d["error"] = job.error
            if job.cancelling:
                d["cancelling"] = True
            self._events.publish("pipeline", d)
