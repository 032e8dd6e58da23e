"""The persistent pipeline queue: states, errors and timings, persistence, crash re-queue, re-runs, cancelling,
a database of another schema refused, and the shoot id on every log record of a job."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import pytest

from capture.errors import CaptureError, JobCancelled
from capture.events import EventBus
from capture.queue import JobNotFound, JobProgress, PipelineQueue, QueueBusy, QueueSchemaError


class Recorder:
    """A pipeline callable that records its calls, reports progress, and fails for shoots named 'bad'."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[str, ...]]] = []
        self.gate = threading.Event()
        self.gate.set()

    def __call__(self, shoot_dir: Path, progress, *, force: tuple[str, ...] = ()) -> dict:
        self.gate.wait(10)
        self.calls.append((shoot_dir.name, force))
        progress("segment", 0.5, "half")
        if shoot_dir.name == "bad":
            raise RuntimeError("no hair found in any view")
        return {"cloud_points": 123, "dir": str(shoot_dir)}


def test_jobs_run_in_order_with_report_error_and_timings(tmp_path: Path) -> None:
    bus = EventBus()
    pipe = Recorder()
    q = PipelineQueue(tmp_path / "q.sqlite", pipe, events=bus)
    a = q.enqueue("a", tmp_path / "a")
    b = q.enqueue("b", tmp_path / "bad")
    assert (a.state, b.state) == ("queued", "queued")
    q.start()
    assert q.wait_idle(10)
    ja, jb = q.job(a.id), q.job(b.id)
    assert ja.state == "done" and ja.report == {"cloud_points": 123, "dir": str(tmp_path / "a")} and ja.error is None
    assert jb.state == "failed" and jb.error == "RuntimeError: no hair found in any view" and jb.report is None
    for j in (ja, jb):
        assert j.started_at >= j.enqueued_at and j.finished_at >= j.started_at and j.seconds >= 0 and j.attempts == 1
        assert j.progress == JobProgress("segment", 0.5, "half")
        assert j.to_json()["progress"] == {"stage": "segment", "fraction": 0.5, "message": "half"}
    assert [c[0] for c in pipe.calls] == ["a", "bad"]
    assert q.counts() == {"queued": 0, "running": 0, "done": 1, "failed": 1, "cancelled": 0}
    states = [(e.data["job"], e.data["state"]) for e in bus.since(0) if e.kind == "pipeline" and "fraction" not in e.data]
    assert states == [(1, "queued"), (2, "queued"), (1, "running"), (1, "done"), (2, "running"), (2, "failed")]
    q.close()
    assert not q.running


def test_queue_survives_reopen_and_rerun_with_a_stage(tmp_path: Path) -> None:
    pipe = Recorder()
    q = PipelineQueue(tmp_path / "q.sqlite", pipe)
    q.enqueue("s1", tmp_path / "s1")
    q.close()
    q2 = PipelineQueue(tmp_path / "q.sqlite", pipe)
    assert [j.state for j in q2.jobs()] == ["queued"]
    with pytest.raises(QueueBusy, match="s1 already has pipeline job 1"):
        q2.enqueue("s1", tmp_path / "s1")
    q2.start()
    assert q2.wait_idle(10)
    job = q2.rerun("s1", stage="stereo")
    assert job.stage == "stereo" and job.id == 2
    assert q2.wait_idle(10)
    assert pipe.calls == [("s1", ()), ("s1", ("stereo",))]
    assert q2.latest_for("s1").state == "done"
    with pytest.raises(JobNotFound):
        q2.rerun("never-queued")
    with pytest.raises(JobNotFound):
        q2.job(99)
    q2.close()


def test_a_job_running_at_a_crash_is_requeued(tmp_path: Path) -> None:
    pipe = Recorder()
    q = PipelineQueue(tmp_path / "q.sqlite", pipe)
    q.enqueue("s1", tmp_path / "s1")
    claimed = q._claim()  # what the worker does, then the process "dies" before finishing
    assert claimed is not None and q.job(claimed.id).state == "running"
    q._db.close()  # no clean shutdown
    q2 = PipelineQueue(tmp_path / "q.sqlite", pipe)
    j = q2.job(claimed.id)
    assert j.state == "queued" and "re-queued" in j.error and j.attempts == 1
    q2.start()
    assert q2.wait_idle(10)
    assert q2.job(claimed.id).state == "done" and q2.job(claimed.id).attempts == 2
    q2.close()


def test_stop_waits_for_the_running_job(tmp_path: Path) -> None:
    pipe = Recorder()
    pipe.gate.clear()
    q = PipelineQueue(tmp_path / "q.sqlite", pipe)
    q.enqueue("s1", tmp_path / "s1")
    q.start()
    deadline = time.monotonic() + 5
    while q.job(1).state != "running" and time.monotonic() < deadline:
        time.sleep(0.01)
    threading.Timer(0.2, pipe.gate.set).start()
    assert q.stop(5.0)
    assert q.job(1).state == "done"
    q.close()


class Steady:
    """A pipeline that reports progress every 10 ms until ``release`` is set (then returns), for at most 10 s.

    It records what its progress callback raised; ``wrap=True`` re-raises that as another error, the way a
    pipeline stage that wraps its failures would.
    """

    def __init__(self, *, wrap: bool = False) -> None:
        self.started = threading.Event()
        self.release = threading.Event()
        self.calls: list[str] = []
        self.raised: list[BaseException] = []
        self.wrap = wrap

    def __call__(self, shoot_dir: Path, progress, **kw) -> dict:
        self.calls.append(shoot_dir.name)
        self.started.set()
        try:
            for i in range(1000):
                progress("stereo", i / 1000, f"view {i}")
                if self.release.wait(0.01):
                    return {"dir": shoot_dir.name}
        except JobCancelled as exc:
            self.raised.append(exc)
            if self.wrap:
                raise RuntimeError("stereo stage stopped") from exc
            raise
        raise RuntimeError("neither released nor cancelled within 10 s")


def _until(pred, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.01)


def test_cancel_stops_a_running_job_at_its_next_progress_report_and_a_queued_one_at_once(tmp_path: Path) -> None:
    bus = EventBus()
    pipe = Steady()
    q = PipelineQueue(tmp_path / "q.sqlite", pipe, events=bus)
    a = q.enqueue("a", tmp_path / "a")
    b = q.enqueue("b", tmp_path / "b")
    q.start()
    assert pipe.started.wait(5)
    jb = q.cancel("b", reason="by a retake (booth page)")
    assert jb is not None and jb.id == b.id and jb.state == "cancelled" and not jb.pending
    assert jb.error == "cancelled by a retake (booth page)" and jb.finished_at is not None and jb.started_at is None
    assert q.cancel("b") is None  # nothing pending any more
    ja = q.cancel("a", reason="from the console")
    assert ja is not None and ja.state == "running" and ja.cancelling and ja.cancel_reason == "from the console"
    assert ja.to_json()["cancelling"] is True
    assert q.wait_idle(5)
    done = q.job(a.id)
    assert done.state == "cancelled" and done.error == "cancelled from the console" and done.report is None
    assert done.seconds is not None and not done.cancelling
    (exc,) = pipe.raised
    assert isinstance(exc, JobCancelled) and isinstance(exc, CaptureError) and "job 1 (shoot a) cancelled" in str(exc)
    assert pipe.calls == ["a"]  # the cancelled queued job never ran
    assert q.counts() == {"queued": 0, "running": 0, "done": 0, "failed": 0, "cancelled": 2}
    ev = [(e.data["job"], e.data["state"], e.data.get("cancelling", False)) for e in bus.since(0)
          if e.kind == "pipeline" and "fraction" not in e.data]
    assert ev == [(1, "queued", False), (2, "queued", False), (1, "running", False), (2, "cancelled", False),
                  (1, "running", True), (1, "cancelled", False)]
    last = [e for e in bus.since(0) if e.kind == "pipeline"][-1]
    assert last.data["error"] == "cancelled from the console"
    q.close()
    # persistent, and a cancelled shoot can be reconstructed again
    pipe.release.set()
    q2 = PipelineQueue(tmp_path / "q.sqlite", pipe)
    assert [(j.id, j.state) for j in q2.jobs()] == [(2, "cancelled"), (1, "cancelled")]
    again = q2.rerun("b")
    assert again.state == "queued" and again.id == 3
    q2.start()
    assert q2.wait_idle(5) and q2.job(3).state == "done" and pipe.calls == ["a", "b"]
    q2.close()


def test_a_cancel_ends_the_job_cancelled_even_when_the_pipeline_wraps_the_exception(tmp_path: Path) -> None:
    pipe = Steady(wrap=True)
    q = PipelineQueue(tmp_path / "q.sqlite", pipe)
    job = q.enqueue("s", tmp_path / "s")
    q.start()
    assert pipe.started.wait(5)
    q.cancel("s")
    assert q.wait_idle(5)
    j = q.job(job.id)
    assert j.state == "cancelled" and j.error == "cancelled on request" and len(pipe.raised) == 1
    q.close()


def test_a_pipeline_that_finishes_before_its_next_report_ends_done(tmp_path: Path) -> None:
    gate = threading.Event()
    entered = threading.Event()

    def pipeline(shoot_dir: Path, progress, **kw) -> dict:
        progress("export", 0.5)
        entered.set()
        gate.wait(5)
        return {"hair": "written"}  # no progress report after the cancel request: the work is done

    q = PipelineQueue(tmp_path / "q.sqlite", pipeline)
    job = q.enqueue("s", tmp_path / "s")
    q.start()
    assert entered.wait(5)
    assert q.cancel("s").cancelling
    gate.set()
    assert q.wait_idle(5)
    j = q.job(job.id)
    assert j.state == "done" and j.report == {"hair": "written"} and j.cancel_at is not None
    q.close()


def test_a_job_cancelled_while_running_at_a_crash_stays_cancelled(tmp_path: Path) -> None:
    q = PipelineQueue(tmp_path / "q.sqlite", Steady())
    q.enqueue("s1", tmp_path / "s1")
    q.enqueue("s2", tmp_path / "s2")
    claimed = q._claim()  # the worker took s1 ...
    assert claimed is not None and claimed.shoot_id == "s1"
    assert q.cancel("s1", reason="by a retake (booth page)").cancelling  # ... a retake asked it to stop ...
    q._db.close()  # ... and the process died before the pipeline's next report
    q2 = PipelineQueue(tmp_path / "q.sqlite", Steady())
    j = q2.job(claimed.id)
    assert j.state == "cancelled" and j.error.startswith("cancelled by a retake (booth page)") and "restarted" in j.error
    assert q2.latest_for("s2").state == "queued"  # the others are untouched
    q2.close()


_FIRST_SCHEMA = """
CREATE TABLE jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT, shoot_id TEXT NOT NULL, shoot_dir TEXT NOT NULL, stage TEXT,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'done', 'failed')),
    enqueued_at REAL NOT NULL, started_at REAL, finished_at REAL, attempts INTEGER NOT NULL DEFAULT 0,
    error TEXT, report TEXT, progress TEXT
);
CREATE INDEX jobs_state ON jobs (state, id);
CREATE INDEX jobs_shoot ON jobs (shoot_id, id);
"""


def test_a_database_of_the_first_schema_is_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "q.sqlite"
    db = sqlite3.connect(path)
    db.executescript(_FIRST_SCHEMA)
    db.execute("INSERT INTO jobs (shoot_id, shoot_dir, state, enqueued_at, attempts) VALUES ('old', '/s/old', 'queued', 1.0, 0)")
    db.commit()
    db.close()
    with pytest.raises(QueueSchemaError, match=r"q\.sqlite: its jobs table lacks column\(s\) cancel_at, cancel_reason"):
        PipelineQueue(path, Steady())
    db = sqlite3.connect(path)
    assert db.execute("SELECT shoot_id, state FROM jobs").fetchall() == [("old", "queued")]
    db.close()


def test_a_jobs_table_without_the_cancelled_state_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "q.sqlite"
    db = sqlite3.connect(path)
    db.executescript(_FIRST_SCHEMA.replace("progress TEXT", "progress TEXT, cancel_at REAL, cancel_reason TEXT"))
    db.close()
    with pytest.raises(QueueSchemaError, match="lacks the 'cancelled' job state"):
        PipelineQueue(path, Steady())


def test_a_foreign_jobs_table_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "q.sqlite"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE jobs (id INTEGER PRIMARY KEY, name TEXT)")
    db.commit()
    db.close()
    with pytest.raises(QueueSchemaError, match="lacks"):
        PipelineQueue(path, Steady())


# ---------------------------------------------------------------------------------------------- several workers
def test_two_workers_on_one_database_run_each_job_once(tmp_path: Path) -> None:
    """Two queues on one file are two connections and two worker locks, as two processes would have."""
    ran: list[str] = []
    lock = threading.Lock()

    def pipeline(shoot_dir: Path, progress, **kw) -> dict:
        with lock:
            ran.append(shoot_dir.name)
        progress("segment", 1.0)
        time.sleep(0.005)
        return {}

    a, b = (PipelineQueue(tmp_path / "q.sqlite", pipeline) for _ in range(2))
    names = [f"s{k:02d}" for k in range(40)]
    for n in names:
        a.enqueue(n, tmp_path / n)
    a.start()
    b.start()
    assert a.summary()["workers"] == 2 and b.summary()["worker"] is True
    assert a.wait_idle(20)
    assert sorted(ran) == names  # each once
    assert {j.attempts for j in a.jobs(limit=100)} == {1} and a.counts()["done"] == 40
    workers = {r[0] for r in a._db.execute("SELECT DISTINCT worker FROM jobs")}
    assert len(workers) == 2  # both took part
    a.close()
    b.close()
    assert not list(a.workers_dir.iterdir())  # each worker's lock file went with it


def test_opening_the_queue_beside_a_live_worker_leaves_its_running_job_alone(tmp_path: Path) -> None:
    pipe = Steady()
    worker = PipelineQueue(tmp_path / "q.sqlite", pipe)
    job = worker.enqueue("s1", tmp_path / "s1")
    worker.start()
    assert pipe.started.wait(10)
    other = PipelineQueue(tmp_path / "q.sqlite", Steady())  # the capture daemon starting on the same store
    assert other.job(job.id).state == "running" and other.job(job.id).attempts == 1
    other._requeue_interrupted()  # and what a waiting worker does every few seconds
    assert other.job(job.id).state == "running"
    pipe.release.set()
    assert worker.wait_idle(10) and other.job(job.id).state == "done" and other.job(job.id).attempts == 1
    worker.close()
    assert other.summary()["workers"] == 0 and other.summary()["worker"] is False
    other.close()


def test_a_job_whose_worker_is_gone_is_requeued_by_a_waiting_worker(tmp_path: Path, monkeypatch) -> None:
    pipe = Recorder()
    q = PipelineQueue(tmp_path / "q.sqlite", pipe)
    q.enqueue("s1", tmp_path / "s1")
    q._db.execute("UPDATE jobs SET state='running', attempts=1, worker='4242-deadbeef'")  # a worker that is gone
    monkeypatch.setattr("capture.queue._SWEEP_S", 0.0)
    q.start()  # nothing queued: it sweeps while it waits, finds the job's worker lock free, re-queues and runs it
    deadline = time.monotonic() + 10
    while q.latest_for("s1").state != "done":
        assert time.monotonic() < deadline
        time.sleep(0.02)
    assert q.latest_for("s1").attempts == 2 and [c[0] for c in pipe.calls] == ["s1"]
    q.close()


def test_watch_turns_another_workers_progress_and_end_into_events(tmp_path: Path) -> None:
    bus = EventBus()
    daemon_side = PipelineQueue(tmp_path / "q.sqlite", Steady(), events=bus)  # runs no worker: it watches
    daemon_side.watch(interval_s=0.02)
    pipe = Steady()
    worker = PipelineQueue(tmp_path / "q.sqlite", pipe)
    job = daemon_side.enqueue("s1", tmp_path / "s1")
    worker.start()
    assert pipe.started.wait(10)
    time.sleep(0.2)
    pipe.release.set()
    assert worker.wait_idle(10)
    deadline = time.monotonic() + 10
    while not any(e.data.get("state") == "done" for e in bus.since(0) if e.kind == "pipeline"):
        assert time.monotonic() < deadline
        time.sleep(0.02)
    events = [e.data for e in bus.since(0) if e.kind == "pipeline"]
    assert [d["state"] for d in events if "fraction" not in d] == ["queued", "running", "done"]
    progress = [d for d in events if "fraction" in d]
    assert progress and all(d["job"] == job.id and d["stage"] == "stereo" and d["state"] == "running" for d in progress)
    daemon_side.close()
    worker.close()


def test_a_queue_of_the_version_before_workers_gets_the_worker_column(tmp_path: Path) -> None:
    path = tmp_path / "q.sqlite"
    db = sqlite3.connect(path)
    db.executescript(_FIRST_SCHEMA.replace("'failed')", "'failed', 'cancelled')")
                     .replace("progress TEXT", "progress TEXT, cancel_at REAL, cancel_reason TEXT"))
    db.execute("INSERT INTO jobs (shoot_id, shoot_dir, state, enqueued_at, attempts) VALUES ('old', '/s/old', 'running', 1.0, 1)")
    db.commit()
    db.close()
    q = PipelineQueue(path, Steady())
    assert q.latest_for("old").state == "queued"  # running with no worker named: interrupted, as before
    assert "worker" in {r[1] for r in q._db.execute("PRAGMA table_info(jobs)")}
    q.close()
