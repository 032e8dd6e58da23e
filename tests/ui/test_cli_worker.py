"""Capture and processing as separate processes: ``hairbooth daemon --no-pipeline`` stores and queues shots,
``hairbooth worker --store DIR`` runs them; real processes on the loopback, stopped with SIGTERM. And the queue's
claims between real processes: two workers never run one job, and a worker killed mid-job leaves it to the next."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from capture.queue import PipelineQueue
from tests.capture.fakes import write_recorded_shoot
from tests.ui.processes import ROOT, base_url, start, start_mock_daemon
from ui.cli import main

pytestmark = pytest.mark.slow


def _job_of(base: str, sid: str) -> dict | None:
    jobs = httpx.get(f"{base}/api/shots/{sid}", timeout=10).json()["pipeline"]
    return jobs[0] if jobs else None


def _until(check, timeout_s: float = 60.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        assert time.monotonic() < deadline, what
        time.sleep(0.1)


@pytest.mark.hwsim
def test_a_capture_only_daemon_queues_and_a_separate_worker_runs_the_job(tmp_path: Path) -> None:
    store = tmp_path / "store"
    daemon = start_mock_daemon(write_recorded_shoot(tmp_path / "recorded", 3), store, "--no-pipeline")
    worker = None
    try:
        base, booth = base_url(daemon), daemon.value("booth token")
        assert daemon.value("pipeline").startswith("not run here (--no-pipeline): hairbooth worker --store")
        r = httpx.post(f"{base}/api/shots", headers={"Authorization": f"Bearer {booth}"}, timeout=10)
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        _until(lambda: _job_of(base, sid) is not None, what="the shot was not stored and queued")
        time.sleep(1.0)
        assert _job_of(base, sid)["state"] == "queued"  # nobody runs it here
        assert httpx.get(f"{base}/api/health", timeout=10).json()["pipeline"]["worker"] is False
        with httpx.stream("GET", f"{base}/api/events?last_event_id=0", timeout=60) as events:
            worker = start(["worker", "--store", str(store)])
            worker.read_until(lambda ln: ln.startswith("hairbooth worker (pid"))
            # the daemon's event stream follows the job the other process runs, to its end (the real pipeline
            # gives up on the replay's noise photos within seconds: failed is an end like done)
            ends = []
            for line in events.iter_lines():
                if line.startswith("data:"):
                    d = json.loads(line[5:])
                    if d.get("shot") == sid and d.get("state") in ("running", "done", "failed"):
                        ends.append(d["state"])
                        if d["state"] in ("done", "failed"):
                            break
        # the daemon reads the other process's progress from the queue database at intervals: a job that fails
        # within one of them reaches the stream as its end alone
        assert ends and ends[-1] in ("done", "failed") and ends[0] in ("running", ends[-1])
        job = _job_of(base, sid)
        assert job["state"] in ("done", "failed") and job["attempts"] == 1
        health = httpx.get(f"{base}/api/health", timeout=10).json()["pipeline"]
        assert health["worker"] is True and health["workers"] == 1
    finally:
        if worker is not None:
            code, rest = worker.stop()
            assert code == 0 and rest.strip().endswith("hairbooth worker stopped"), rest
        code, rest = daemon.stop()
        assert code == 0, rest
    assert not list((store / "pipeline.sqlite.workers").iterdir())


def test_the_worker_refuses_a_folder_without_a_queue(tmp_path: Path, capsys) -> None:
    assert main(["worker", "--store", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hairbooth: error: --store {tmp_path}: no pipeline queue there (pipeline.sqlite); start the daemon "
                   "on this store first"]
    assert main(["worker", "--store", str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert not (tmp_path / "pipeline.sqlite").exists()


#: a worker process over one queue file: each job appends "<shoot> <pid>" to runs.txt; a shoot named slow* blocks
_WORKER = """
import os, sys, time
from pathlib import Path
from capture.queue import PipelineQueue
db, log = Path(sys.argv[1]), Path(sys.argv[2])
def pipeline(shoot_dir, progress, **kw):
    with open(log, "a") as f:
        f.write(f"{shoot_dir.name} {os.getpid()}\\n")
    for i in range(3000 if shoot_dir.name.startswith("slow") else 10):
        progress("segment", i / 3000)
        time.sleep(0.01)
    return {}
q = PipelineQueue(db, pipeline)
q.start()
print("ready", flush=True)
sys.stdin.read()  # until the test closes it
q.close()
"""


def _worker_process(db: Path, log: Path) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, "-c", _WORKER, str(db), str(log)], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def _runs(log: Path) -> list[tuple[str, int]]:
    return [(a, int(b)) for a, b in (ln.split() for ln in log.read_text().splitlines())] if log.exists() else []


def test_two_worker_processes_run_each_job_once_and_a_killed_ones_job_is_run_again(tmp_path: Path) -> None:
    db, log = tmp_path / "pipeline.sqlite", tmp_path / "runs.txt"
    q = PipelineQueue(db, lambda *a, **k: {})  # this process only queues and looks
    a, b = _worker_process(db, log), _worker_process(db, log)
    names = [f"s{k:02d}" for k in range(30)]
    try:
        for n in names:
            q.enqueue(n, tmp_path / n)
        assert q.wait_idle(60)
        runs = _runs(log)
        assert sorted(n for n, _ in runs) == names and {pid for _, pid in runs} == {a.pid, b.pid}
        assert {j.attempts for j in q.jobs(limit=100)} == {1}
        # a worker killed in the middle of a job: the other one takes the job up again
        slow = q.enqueue("slow", tmp_path / "slow")
        _until(lambda: any(n == "slow" for n, _ in _runs(log)), 20, "the slow job did not start")
        first = next(pid for n, pid in _runs(log) if n == "slow")
        victim, survivor = (a, b) if first == a.pid else (b, a)
        os.kill(victim.pid, signal.SIGKILL)
        victim.wait(10)
        _until(lambda: [pid for n, pid in _runs(log) if n == "slow"] == [first, survivor.pid], 30,
               "the survivor did not take up the killed worker's job")
        assert q.job(slow.id).attempts == 2 and q.job(slow.id).state == "running"
        q.cancel("slow", reason="by the test")
        _until(lambda: q.job(slow.id).state == "cancelled", 20)
    finally:
        for p in (a, b):
            if p.poll() is None:
                p.stdin.close()
                p.wait(20)
        q.close()
