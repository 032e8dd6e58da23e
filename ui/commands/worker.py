"""``hairbooth worker --store DIR``: run the pipeline queue of a shoot store, apart from the capture daemon.

With ``hairbooth daemon --no-pipeline`` the daemon stores and queues shots and runs no reconstruction; this
command runs the queue's jobs (the reconstruction pipeline, one job at a time), so capture and processing can
be separate processes — or separate users: the store's group (``store.group``) lets a processing user read
the photos, and the outputs it writes are given the store's modes and group (the group of DIR itself). Several
workers may run on one store: each job is claimed by one of them (:mod:`capture.queue`), and the job of a
worker that died (even ``kill -9``) is queued again by the next worker or daemon that looks.

It prints one line when it is running and serves until Ctrl-C / SIGTERM; a running job then has
``--stop-timeout`` seconds to end, after which the worker exits anyway and that job is queued again for the
next worker (its pipeline resumes from its finished stages). The store must already hold a queue
(``pipeline.sqlite``, made by the daemon): a mistyped folder is refused, not given a new empty queue.
``--scheduler``/``--scheduler-file``: each job's work on that Dask cluster (as the daemon's ``pipeline.scheduler``).
"""

from __future__ import annotations

import argparse
import grp
import logging
import os
import signal
import threading
from pathlib import Path
from typing import Any

from ui.commands.recon import add_scheduler_arguments

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("worker", help="run a shoot store's pipeline queue (apart from the daemon)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", type=Path, required=True, help="the shoot store folder whose queue to run")
    p.add_argument("--stop-timeout", type=float, default=30.0, metavar="S",
                   help="seconds a running job has to end after Ctrl-C / SIGTERM (default 30)")
    add_scheduler_arguments(p)
    p.set_defaults(func=run)


def _store_group(store: Path) -> str | None:
    """The group the store's folders carry (what ``store.group`` gave them), by name; None when it has none."""
    try:
        return grp.getgrgid(store.stat().st_gid).gr_name
    except KeyError:
        return None


def run(args: argparse.Namespace) -> int:
    from capture.errors import CaptureError
    from capture.files import Privacy
    from capture.queue import PipelineQueue
    from capture.store import ShootStore
    from ui.wiring import build_pipeline

    store_dir: Path = args.store
    queue_path = ShootStore.queue_path_of(store_dir)
    if not store_dir.is_dir():
        raise CaptureError(f"--store {store_dir}: no such folder")
    if not queue_path.is_file():
        raise CaptureError(f"--store {store_dir}: no pipeline queue there ({queue_path.name}); start the daemon on "
                           "this store first")
    if not args.stop_timeout >= 0:
        raise CaptureError(f"--stop-timeout must be >= 0 seconds, got {args.stop_timeout}")
    if args.scheduler is None and args.scheduler_file is None:
        pipeline = build_pipeline()
    else:
        from recon.cluster import ClusterPipeline, SchedulerSpec

        pipeline = ClusterPipeline(SchedulerSpec(args.scheduler, args.scheduler_file, args.scheduler_timeout))
    queue = PipelineQueue(queue_path, pipeline, privacy=Privacy(_store_group(store_dir)))
    stop = threading.Event()

    def on_signal(sig: int, frame: Any) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        queue.start()
        print(f"hairbooth worker (pid {os.getpid()}) running the pipeline queue of {store_dir}", flush=True)
        stop.wait()
        print("hairbooth worker stopping: waiting for the running job" if queue.summary()["running"] is not None
              else "hairbooth worker stopping", flush=True)
    finally:
        ended = queue.stop(args.stop_timeout)
        if ended:
            queue.close()
        for s, h in previous.items():
            signal.signal(s, h)
    if not ended:
        print("hairbooth worker stopped with a job still running: it is queued again for the next worker", flush=True)
        # the job's thread cannot be stopped from outside, nor safely left to the interpreter's shutdown: end the
        # process now, which frees the job's claim (capture.queue: its worker lock)
        os._exit(0)
    print("hairbooth worker stopped", flush=True)
    return 0
