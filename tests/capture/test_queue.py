"""The persistent pipeline queue: states, errors and timings, persistence, crash re-queue, re-runs."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from capture.events import EventBus
from capture.queue import JobNotFound, PipelineQueue, QueueBusy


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
        assert j.progress == {"stage": "segment", "fraction": 0.5, "message": "half"}
    assert [c[0] for c in pipe.calls] == ["a", "bad"]
    assert q.counts() == {"queued": 0, "running": 0, "done": 1, "failed": 1}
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
