"""Every log record of a pipeline job carries its shoot id: the job's own thread, the pipeline's pool threads
(:mod:`recon.parallel`, :meth:`recon.pipeline._Run.map_views` copy the context), the camera worker calls of
:class:`capture.devices.RigDevices`; records outside a job carry none."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import pytest

from capture.logcontext import LOG_FORMAT, current_shoot, install_record_factory, shoot_context
from capture.queue import PipelineQueue
from hairfit.progress import Progress
from recon.parallel import map_threads

log = logging.getLogger("tests.logcontext")


def _shoot(record: logging.LogRecord) -> str | None:
    return getattr(record, "shoot_id")  # noqa: B009  (set by the record factory, not a LogRecord attribute)


def _records(caplog: pytest.LogCaptureFixture, text: str) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.getMessage().startswith(text)]


def test_a_record_logged_inside_a_job_from_a_worker_thread_carries_the_shoot_id(tmp_path: Path, caplog) -> None:
    caplog.set_level(logging.INFO)

    def pipeline(shoot_dir: Path, progress: Progress, *, force: tuple[str, ...] = ()) -> dict[str, int]:
        log.info("job thread")
        map_threads(lambda i: log.info("pool thread %d", i), range(4), workers=2)
        bare = threading.Thread(target=lambda: log.info("bare thread"))  # a thread that does not copy the context
        bare.start()
        bare.join()
        return {}

    q = PipelineQueue(tmp_path / "q.sqlite", pipeline)
    q.enqueue("20261218-101500-ab12", tmp_path / "shoot")
    q.start()
    assert q.wait_idle(10)
    q.close()
    job = _records(caplog, "job thread")
    pool = _records(caplog, "pool thread")
    assert len(job) == 1 and len(pool) == 4
    assert {_shoot(r) for r in job + pool} == {"20261218-101500-ab12"}
    assert {r.threadName for r in pool} != {job[0].threadName}
    assert [_shoot(r) for r in _records(caplog, "bare thread")] == [None]
    queue_records = [r for r in caplog.records if r.name == "capture.queue" and "starts" in r.getMessage()]
    assert [_shoot(r) for r in queue_records] == ["20261218-101500-ab12"]


def test_a_shot_and_its_job_log_with_the_shot_id_and_camera_calls_run_in_its_context(make_daemon, caplog) -> None:
    caplog.set_level(logging.DEBUG)

    def pipeline(shoot_dir: Path, progress: Progress, *, force: tuple[str, ...] = ()) -> dict[str, int]:
        log.info("pipeline of %s", shoot_dir.name)
        return {}

    d, _ = make_daemon(pipeline=pipeline)
    result = d.shoot_and_wait(10)
    assert result.stored and d.queue.wait_idle(10)
    shot_records = [r for r in caplog.records if r.threadName == f"shot-{result.shot_id}"]
    assert shot_records and {_shoot(r) for r in shot_records} == {result.shot_id}
    assert [_shoot(r) for r in _records(caplog, "pipeline of")] == [result.shot_id]
    serial = d.devices.usable[0]
    with shoot_context("on-a-camera"):
        assert d.devices.call(serial, current_shoot).result(5) == "on-a-camera"
    assert d.devices.call(serial, current_shoot).result(5) is None


def test_shoot_context_nests_and_the_format_names_the_shoot(caplog) -> None:
    install_record_factory()
    factory = logging.getLogRecordFactory()
    install_record_factory()  # once per process: a second call does not wrap the factory again
    assert logging.getLogRecordFactory() is factory
    caplog.set_level(logging.INFO)
    assert current_shoot() is None
    with shoot_context("s1"):
        with shoot_context("s2"):
            assert current_shoot() == "s2"
            log.info("inner")
        log.info("outer")
    log.info("outside")
    fmt = logging.Formatter(LOG_FORMAT)
    lines = [fmt.format(r) for r in caplog.records if r.name == log.name]
    assert [ln.split(" ", 3)[3] for ln in lines] == ["tests.logcontext [shoot s2]: inner",
                                                    "tests.logcontext [shoot s1]: outer", "tests.logcontext: outside"]
    assert current_shoot() is None
