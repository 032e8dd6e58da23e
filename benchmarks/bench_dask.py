"""Benchmark: the pipeline on a Dask cluster of 1 and 2 worker processes, against the embedded run.

Figures, each on freshly forced stages of small rendered shoots (``--cameras`` front views of the virtual rig,
864×1296):

* **embedded** — one shoot in this process (the per-view thread pool): the baseline, what ``hairbooth run``
  and the daemon do without a scheduler;
* **latency** — one shoot on the cluster (per-view tasks spread over the workers), for 1 and 2 workers;
* **throughput** — ``--shoots`` shoots submitted at once (what ``hairbooth batch`` does), in shoots per hour;
* **task overhead** — scheduler time per task: ``--tasks`` no-op tasks through :class:`recon.cluster.Cluster`
  (submit, poll, result), per task;
* **LocalCluster start** — what routing the embedded case through ``LocalCluster(processes=True)`` would add
  per command (its start and stop), the reason the embedded case stays in-process.

Ratios printed against the issue's targets: throughput 2 workers / 1 worker (≥ 1.8× on 2 shoots) and one
shoot's latency 1 worker / 2 workers (≥ 1.5×). The workers are ``dask worker --no-nanny --nthreads 1``
processes started by this script (and stopped at the end); each runs one small job first, so that imports
and the numba cache loads are not counted (a cluster's workers are long-lived). On a machine with fewer free
cores than workers the ratios measure the machine, not the code.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_dask.py [--cameras 8] [--shoots 2] [--stages recon|all]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from recon.cluster import Cluster, SchedulerSpec, connect  # noqa: E402
from recon.pipeline import RECON_STAGES, STAGES, PipelineConfig, run_pipeline  # noqa: E402

DASK = Path(sys.executable).with_name("dask")


def _noop(i: int) -> int:
    return i


def render(out: Path, cameras: int, seed: int) -> Path:
    """A shoot of the ``cameras`` views of the virtual rig nearest the front (short straight hair)."""
    import numpy as np

    from studio.head import default_head
    from studio.rig import VirtualRig, make_rig
    from studio.shoot import write_synthetic_shoot
    from studio.styles import generate_style

    full = make_rig(seed=0)
    aim = np.array([0.0, -30.0, 10.0])
    ang = [float(np.degrees(np.arccos((c.centre - aim)[2] / np.linalg.norm(c.centre - aim)))) for c in full.cameras]
    front = [full.cameras[i] for i in np.argsort(ang)[:cameras]]
    strands = generate_style("short_straight", n_strands=4000, seed=seed)
    write_synthetic_shoot(out, strands, default_head().mesh(resolution_mm=6.0), seed=seed,
                          rig=VirtualRig(full.rig_id, tuple(front)), shoot_id=out.name)
    return out


class Workers:
    """A ``dask scheduler`` and ``n`` ``dask worker --no-nanny`` processes."""

    def __init__(self, root: Path, n: int) -> None:
        self.file = root / f"scheduler-{n}.json"
        self.file.unlink(missing_ok=True)  # a stale one names a scheduler that is gone
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        self.log = open(root / f"dask-{n}.log", "ab")
        self.procs = [subprocess.Popen([str(DASK), "scheduler", "--scheduler-file", str(self.file), "--port", "0",
                                        "--no-dashboard", "--host", "127.0.0.1"], env=env, stdout=self.log,
                                       stderr=subprocess.STDOUT)]
        while not self.file.is_file():
            time.sleep(0.1)
        for i in range(n):
            self.procs.append(subprocess.Popen(
                [str(DASK), "worker", "--scheduler-file", str(self.file), "--no-nanny", "--nthreads", "1",
                 "--name", f"w{i}", "--no-dashboard", "--host", "127.0.0.1", "--local-directory", str(root / "work")],
                env=env, stdout=self.log, stderr=subprocess.STDOUT))
        try:
            self.cluster = connect(SchedulerSpec(file=self.file, timeout_s=30))
            while self.cluster.workers() < n:
                time.sleep(0.2)
        except BaseException:
            self._end()
            raise

    def stop(self) -> None:
        self.cluster.close()
        self._end()

    def _end(self) -> None:
        for p in reversed(self.procs):
            p.terminate()
        for p in self.procs:
            p.wait(timeout=30)
        self.log.close()


def run_once(shoot: Path, stages: tuple[str, ...], cluster: Cluster | None, *, show: str = "") -> float:
    t = time.perf_counter()
    report = run_pipeline(shoot, stages=stages, config=PipelineConfig(), force=stages, cluster=cluster)
    took = time.perf_counter() - t
    if show:
        print(f"  {show}: " + ", ".join(f"{k} {v['seconds']:.1f} s" for k, v in report["stages"].items()))
    return took


def run_many(shoots: list[Path], stages: tuple[str, ...], cluster: Cluster) -> float:
    t = time.perf_counter()
    errors: list[BaseException] = []

    def one(s: Path) -> None:
        try:
            run_once(s, stages, cluster)
        except BaseException as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=one, args=(s,)) for s in shoots]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    if errors:
        raise errors[0]
    return time.perf_counter() - t


def task_overhead(cluster: Cluster, n: int) -> float:
    t = time.perf_counter()
    cluster.map("noop", _noop, list(range(n)))
    return (time.perf_counter() - t) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--shoots", type=int, default=2)
    ap.add_argument("--stages", choices=("recon", "all"), default="recon",
                    help="recon: segment..cloud (default); all: with the hairstyle and the exports")
    ap.add_argument("--tasks", type=int, default=200, help="no-op tasks for the per-task overhead")
    ap.add_argument("--keep", type=Path, default=None, help="render the shoots here and keep them")
    args = ap.parse_args()
    stages = RECON_STAGES if args.stages == "recon" else STAGES
    print(f"cpu cores: {os.cpu_count()}; load average {os.getloadavg()[0]:.1f}; stages {', '.join(stages)}")

    with tempfile.TemporaryDirectory(prefix="bench-dask-") as tmp:
        root = args.keep or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        shoots = []
        for i in range(args.shoots):
            s = root / f"shoot{i}"
            if not (s / "manifest.json").is_file():
                shutil.rmtree(s, ignore_errors=True)
                t = time.perf_counter()
                render(s, args.cameras, seed=i)
                print(f"rendered {s.name}: {args.cameras} views in {time.perf_counter() - t:.1f} s (not counted)")
            shoots.append(s)
        warm = root / "warm"
        if not warm.is_dir():
            shutil.copytree(shoots[0], warm, ignore=shutil.ignore_patterns("recon", "hair"))

        run_once(warm, stages, None)  # this process's imports and numba cache
        embedded = run_once(shoots[0], stages, None, show="embedded stages")
        print(f"embedded (this process, threads): one shoot {embedded:.1f} s")

        t = time.perf_counter()
        from distributed import Client, LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as lc, Client(lc):
            started = time.perf_counter() - t
        local_s = time.perf_counter() - t
        print(f"LocalCluster(processes=True, 2 workers): started in {started:.1f} s, started+stopped {local_s:.1f} s "
              f"per command ({100 * local_s / embedded:.0f} % of the embedded shoot), before any work")

        latency: dict[int, float] = {}
        per_hour: dict[int, float] = {}
        for n in (1, 2):
            w = Workers(root, n)
            try:
                run_once(warm, stages, w.cluster)  # the workers' imports and numba cache
                overhead = task_overhead(w.cluster, args.tasks)
                latency[n] = run_once(shoots[0], stages, w.cluster, show=f"{n} worker(s) stages")
                many = run_many(shoots, stages, w.cluster)
                per_hour[n] = 3600.0 * len(shoots) / many
                print(f"{n} worker(s): one shoot {latency[n]:.1f} s; {len(shoots)} shoots at once {many:.1f} s = "
                      f"{per_hour[n]:.0f} shoots/h; scheduler overhead {1000 * overhead:.1f} ms per task")
            finally:
                w.stop()
    print(f"throughput 2 workers / 1 worker: {per_hour[2] / per_hour[1]:.2f}x (target >= 1.8x on 2 shoots)")
    print(f"latency 1 worker / 2 workers: {latency[1] / latency[2]:.2f}x (target >= 1.5x)")
    print(f"embedded / 1 worker latency: {embedded / latency[1]:.2f}x; embedded / 2 workers: {embedded / latency[2]:.2f}x")


if __name__ == "__main__":
    main()
