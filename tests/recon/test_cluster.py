"""The pipeline on a real Dask cluster: a ``dask scheduler`` and ``dask worker --no-nanny`` *processes*.

The slow tests share one cluster (module fixture): a killed worker mid-task and the job still ending with the
embedded run's outputs, digest for digest; a cancelled job leaving no task behind; ``hairbooth batch``'s lines
and exit status. The fast ones pin the errors of a scheduler that is not there.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from recon.cluster import Cluster, ClusterError, ClusterPipeline, SchedulerSpec, connect
from recon.pipeline import RECON_STAGES, PipelineConfig, run_pipeline
from tests.recon.test_pipeline import plain_folder, synthetic_shoot

REPO = Path(__file__).resolve().parents[2]
DASK = Path(sys.executable).with_name("dask")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------------------------------- no scheduler
def test_an_unreachable_scheduler_is_one_clear_error_within_the_timeout(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(ClusterError, match=rf"cannot reach the Dask scheduler at {address} within 1 s"):
        connect(SchedulerSpec(address, timeout_s=1.0))
    with pytest.raises(ClusterError, match=r"scheduler file .*missing\.json does not exist"):
        connect(SchedulerSpec(file=tmp_path / "missing.json"))
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ClusterError, match=r"bad\.json is unreadable"):
        connect(SchedulerSpec(file=tmp_path / "bad.json"))
    (tmp_path / "stale.json").write_text(json.dumps({"address": address}))
    with pytest.raises(ClusterError, match=rf"at {address} \(from .*stale.json\) within 1 s"):
        connect(SchedulerSpec(file=tmp_path / "stale.json", timeout_s=1.0))
    with pytest.raises(ClusterError, match="not both or neither"):
        SchedulerSpec()
    with pytest.raises(ClusterError, match="not of the form tcp://HOST:PORT"):
        SchedulerSpec("127.0.0.1:8786")
    # the daemon's pipeline: the job fails with that one line, and tries again at the next job
    pipeline = ClusterPipeline(SchedulerSpec(address, timeout_s=1.0))
    with pytest.raises(ClusterError, match="cannot reach"):
        pipeline(tmp_path, lambda *a: None)


def test_batch_and_run_name_the_unreachable_scheduler_on_one_line(tmp_path: Path, capsys) -> None:
    from ui.cli import main

    address = f"tcp://127.0.0.1:{_free_port()}"
    assert main(["batch", str(tmp_path), "--scheduler", address, "--scheduler-timeout", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hairbooth: error: cannot reach the Dask scheduler at {address} within 1 s (timed out; is it "
                   "running?)"]
    assert main(["run", str(tmp_path), "--scheduler-file", str(tmp_path / "none.json")]) == 2
    assert "none.json does not exist" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- a real cluster
class LocalDask:
    """A scheduler and worker processes, as a user starts them (``--no-nanny``: a killed worker stays dead)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.file = root / "scheduler.json"
        self.env = {**os.environ, "PYTHONPATH": str(REPO)}
        self.log = open(root / "dask.log", "ab")
        self.scheduler = subprocess.Popen([str(DASK), "scheduler", "--scheduler-file", str(self.file), "--port", "0",
                                           "--no-dashboard", "--host", "127.0.0.1"],
                                          env=self.env, stdout=self.log, stderr=subprocess.STDOUT)
        self.workers: dict[str, subprocess.Popen[bytes]] = {}

    def add_worker(self, name: str) -> None:
        self.workers[name] = subprocess.Popen(
            [str(DASK), "worker", "--scheduler-file", str(self.file), "--no-nanny", "--nthreads", "1", "--name", name,
             "--no-dashboard", "--host", "127.0.0.1", "--local-directory", str(self.root / "work")],
            env=self.env, stdout=self.log, stderr=subprocess.STDOUT)

    def wait_for_workers(self, cluster: Cluster, n: int, timeout_s: float = 120.0) -> None:
        t0 = time.monotonic()
        while cluster.workers() < n:
            assert time.monotonic() - t0 < timeout_s, f"{n} workers did not join (see {self.root / 'dask.log'})"
            time.sleep(0.2)

    def stop(self) -> None:
        for p in [*self.workers.values(), self.scheduler]:
            if p.poll() is None:
                p.terminate()
        for p in [*self.workers.values(), self.scheduler]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.log.close()


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LocalDask, Cluster]]:
    local = LocalDask(tmp_path_factory.mktemp("dask"))
    try:
        t0 = time.monotonic()
        while not local.file.is_file():
            assert local.scheduler.poll() is None and time.monotonic() - t0 < 60, "the scheduler did not start"
            time.sleep(0.1)
        for name in ("w1", "w2"):
            local.add_worker(name)
        with connect(SchedulerSpec(file=local.file, timeout_s=30)) as cluster:
            local.wait_for_workers(cluster, 2)
            yield local, cluster
    finally:
        local.stop()


def _record_outputs(root: Path, stages: tuple[str, ...]) -> dict[str, dict[str, str]]:
    return {s: json.loads((root / "recon" / "stages" / f"{s}.json").read_text())["outputs"] for s in stages}


def _scheduler_tasks(cluster: Cluster) -> int:
    return int(cluster.client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)))


@pytest.mark.slow
def test_a_cancelled_job_leaves_no_task_on_the_cluster(dask_cluster: tuple[LocalDask, Cluster], tmp_path: Path) -> None:
    _, cluster = dask_cluster
    root = plain_folder(tmp_path / "ds", n=8)

    class Cancelled(Exception):
        pass

    def progress(stage: str, fraction: float, message: str = "") -> None:
        if stage == "segment" and message.startswith("view"):
            raise Cancelled("cancelled")  # what the capture queue raises after a cancel request

    with pytest.raises(Cancelled):
        run_pipeline(root, stages=("segment", "orient"), progress=progress, cluster=cluster)
    t0 = time.monotonic()
    while _scheduler_tasks(cluster) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert _scheduler_tasks(cluster) == 0
    assert not (root / "recon" / "stages" / "segment.json").exists()
    # a rerun does the stage again and records it
    report = run_pipeline(root, stages=("segment", "orient"), cluster=cluster)
    assert [s["status"] for s in report["stages"].values()] == ["ran", "ran"] and report["cluster"] == cluster.address
    assert not list((root / "recon" / "views").glob(".tmp-*"))  # no temporary file left behind


@pytest.mark.slow
def test_a_worker_killed_mid_task_and_the_job_ends_as_the_embedded_run(dask_cluster: tuple[LocalDask, Cluster],
                                                                       tmp_path: Path) -> None:
    local, cluster = dask_cluster
    here = synthetic_shoot(tmp_path / "here", max_angle_deg=30.0)
    there = tmp_path / "there"
    shutil.copytree(here, there)
    embedded = run_pipeline(here, stages=RECON_STAGES, config=PipelineConfig())
    killed: list[tuple[str, list[str]]] = []

    def progress(stage: str, fraction: float, message: str = "") -> None:
        if killed or stage != "stereo" or "on the cluster" not in message:
            return
        busy = {a: keys for a, keys in cluster.client.processing().items() if keys}
        if not busy:
            return
        address, keys = next(iter(busy.items()))
        name = cluster.client.scheduler_info()["workers"][address]["name"]
        local.workers[name].send_signal(signal.SIGKILL)  # mid-task: a stereo view is running on it
        local.workers[name].wait()
        killed.append((name, keys))
        local.add_worker(f"{name}-again")

    report = run_pipeline(there, stages=RECON_STAGES, config=PipelineConfig(), progress=progress, cluster=cluster)
    assert killed and killed[0][1][0].startswith("stereo-"), killed
    assert local.workers[killed[0][0]].returncode == -signal.SIGKILL
    assert [s["status"] for s in report["stages"].values()] == ["ran"] * 4
    assert _record_outputs(there, RECON_STAGES) == _record_outputs(here, RECON_STAGES)
    assert report["stages"]["cloud"]["info"] == embedded["stages"]["cloud"]["info"]
    local.wait_for_workers(cluster, 2)
    # the records are the truth: a second run skips every stage
    again = run_pipeline(there, stages=RECON_STAGES, config=PipelineConfig(), cluster=cluster)
    assert [s["status"] for s in again["stages"].values()] == ["skipped"] * 4


@pytest.mark.slow
def test_batch_prints_a_line_per_shoot_and_fails_when_one_did(dask_cluster: tuple[LocalDask, Cluster],
                                                             tmp_path: Path, capsys) -> None:
    from ui.cli import main

    local, _ = dask_cluster
    good = plain_folder(tmp_path / "good", n=3)
    empty = tmp_path / "empty"
    empty.mkdir()
    # no dataset (the driver finds it), and one whose stereo finds no hair hull (on a worker): both named, in order
    assert main(["batch", str(empty), str(good), "--scheduler-file", str(local.file)]) == 1
    out = capsys.readouterr()
    assert out.out.strip().splitlines() == [
        f"{empty} failed: {empty}: no images (expected PNG or JPEG files in {empty / 'images'})",
        f"{good} failed: no point of the scene falls in enough hair masks: check the masks and the calibration"]
    assert "0 done, 2 failed" in out.err and f"{good}: orient done" in out.err
    assert json.loads((good / "recon" / "stages" / "orient.json").read_text())["stage"] == "orient"


def test_batch_here_runs_the_shoots_one_after_another_and_its_status_says_if_one_failed(tmp_path: Path, capsys,
                                                                                         monkeypatch) -> None:
    import recon.pipeline
    from recon.pipeline import PipelineError
    from ui.cli import main

    ran: list[tuple[str, object]] = []

    def run_shoot(shoot: Path, progress, *, force=(), cluster=None) -> dict:
        ran.append((shoot.name, cluster))
        progress("segment", 0.0, "")
        progress("segment", 1.0, "done in 0.1 s")
        if shoot.name == "bad":
            raise PipelineError("the hair cloud is empty")
        return {"dataset": shoot.name}

    monkeypatch.setattr(recon.pipeline, "run_shoot", run_shoot)
    a, b, bad = (tmp_path / n for n in ("a", "b", "bad"))
    assert main(["batch", str(a), str(b)]) == 0
    out = capsys.readouterr()
    assert out.out.splitlines() == [f"{a} done", f"{b} done"] and ran == [("a", None), ("b", None)]
    assert f"{a}: segment started\n{a}: segment done in 0.1 s\n" in out.err
    assert main(["batch", str(a), str(bad), str(b)]) == 1
    assert capsys.readouterr().out.splitlines() == [f"{a} done", f"{bad} failed: the hair cloud is empty", f"{b} done"]
    assert main(["batch", str(a), str(a)]) == 2
    assert "named twice" in capsys.readouterr().err


def test_the_daemon_and_the_worker_submit_to_the_configured_scheduler(tmp_path: Path) -> None:
    from recon.pipeline import run_shoot
    from rig.config.model import PipelineConfig as QueueConfig
    from rig.config.reading import load_rig_config
    from ui.wiring import pipeline_of

    example = load_rig_config(REPO / "configs" / "example-rig.toml")
    assert pipeline_of(example) is run_shoot  # no scheduler: in the daemon's process, as before
    on = pipeline_of(example.model_copy(update={"pipeline": QueueConfig(scheduler="tcp://10.0.0.5:8786",
                                                                        scheduler_timeout_s=3.0)}))
    assert isinstance(on, ClusterPipeline) and on.spec == SchedulerSpec("tcp://10.0.0.5:8786", timeout_s=3.0)
    by_file = pipeline_of(example.model_copy(update={"pipeline": QueueConfig(scheduler_file=tmp_path / "f.json")}))
    assert isinstance(by_file, ClusterPipeline) and by_file.spec.file == tmp_path / "f.json"
