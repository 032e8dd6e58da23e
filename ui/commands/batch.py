"""``hairbooth batch SHOOT_DIR...``: reconstruct recorded shoots, on a Dask cluster or one after another here.

Every stage of ``hairbooth run`` with its defaults (``recon.pipeline.run_shoot``, what the capture daemon runs),
on each shoot folder. With ``--scheduler tcp://HOST:PORT`` or ``--scheduler-file F`` all the shoots are
submitted at once to that Dask cluster: the per-view stages as one task per view, the later stages as one task
each, so the shoots spread over the cluster's workers (every worker must see the folders at the same paths).
Without, they run one after another in this process. Finished stages are skipped, as with ``run``: a batch
stopped half way (Ctrl-C cancels the cluster's tasks) continues where it stopped.

Progress goes to stderr (a bar per shoot on a terminal, a line per stage otherwise); at the end one line per
shoot on stdout, ``<folder> done`` or ``<folder> failed: <reason>``. The exit status is 1 when a shoot failed.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

from ui.commands import Outcome, add_json_option
from ui.commands.recon import add_scheduler_arguments, open_cluster

if TYPE_CHECKING:
    from rich.progress import Progress as RichProgress
    from rich.progress import TaskID

    from recon.cluster import Cluster

__all__ = ["BatchDisplay", "register", "run"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("batch", help="reconstruct recorded shoots, all at once on a Dask cluster (or one by one here)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("shoots", nargs="+", type=Path, metavar="SHOOT_DIR", help="shoot folders")
    add_scheduler_arguments(p)
    add_json_option(p, "each shoot's outcome and report")
    p.set_defaults(func=run)


class BatchStopped(Exception):
    """The batch was interrupted: each shoot's pipeline stops at its next progress report."""


class BatchDisplay:
    """Progress of several shoots at once on ``stream`` (stderr by default): on a terminal one `rich` bar per shoot
    (its fraction of all the stages, the current stage and message); elsewhere a line when a shoot's stage starts
    and one when it ends. :meth:`progress` gives a shoot's :class:`hairfit.progress.Progress`."""

    def __init__(self, labels: list[str], stream: IO[str] | None = None, *, tty: bool | None = None) -> None:
        from recon.pipeline import STAGES

        self._stages = STAGES
        self.stream: IO[str] = stream if stream is not None else sys.stderr
        self.tty: bool = self.stream.isatty() if tty is None else tty
        self._labels = labels
        self._lock = threading.Lock()
        self._current: dict[str, tuple[str, bool]] = {}  # label -> (stage, ended)
        self._bars: RichProgress | None = None
        self._tasks: dict[str, TaskID] = {}

    def __enter__(self) -> BatchDisplay:
        if self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

            width = max(len(label) for label in self._labels)
            self._bars = Progress(TextColumn(f"{{task.description:<{width}}}", markup=False), BarColumn(),
                                  TaskProgressColumn(), TimeElapsedColumn(),
                                  TextColumn("{task.fields[message]}", markup=False),
                                  console=Console(file=self.stream, force_terminal=True, highlight=False))
            self._bars.start()
            self._tasks = {label: self._bars.add_task(label, total=1.0, message="waiting") for label in self._labels}
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        with self._lock:
            bars, self._bars = self._bars, None
        if bars is not None:
            bars.stop()

    def progress(self, label: str, stop: threading.Event) -> Callable[..., None]:
        """The progress callback of shoot ``label``; it raises :class:`BatchStopped` once ``stop`` is set."""

        def report(stage: str, fraction: float | None, message: str = "", /) -> None:
            if stop.is_set():
                raise BatchStopped("interrupted")
            self.show(label, stage, fraction, message)

        return report

    def show(self, label: str, stage: str, fraction: float | None, message: str = "") -> None:
        frac = None if fraction is None else min(max(float(fraction), 0.0), 1.0)
        with self._lock:
            if self._bars is not None:
                i = self._stages.index(stage) if stage in self._stages else 0
                update: dict[str, Any] = {"message": f"{stage} {message}".strip()}
                if frac is not None:
                    update["completed"] = (i + frac) / len(self._stages)
                self._bars.update(self._tasks[label], **update)
                return
            now, ended = self._current.get(label, ("", False))
            if stage != now:
                self.stream.write(f"{label}: {stage} started\n")
                now, ended = stage, False
            if frac is not None and frac >= 1.0 and not ended:
                self.stream.write(f"{label}: {stage} {message or 'done'}\n")
                ended = True
            self._current[label] = (now, ended)
            self.stream.flush()

    def finish(self, label: str, line: str) -> None:
        """A shoot is over (``line``: its outcome): a full bar, or nothing more in the plain form."""
        with self._lock:
            if self._bars is not None:
                self._bars.update(self._tasks[label], completed=1.0, message=line)


def _reason(exc: BaseException) -> str:
    """One line for a shoot's failure: the message of an error a user can meet, else its type and message."""
    from ui.cli import _one_line, _user_errors

    return _one_line(exc) if isinstance(exc, _user_errors()) else f"{type(exc).__name__}: {_one_line(exc)}"


def _run_shoots(shoots: list[Path], labels: list[str], cluster: Cluster | None, show: BatchDisplay
                ) -> dict[str, dict[str, Any] | BaseException]:
    """Each shoot's report, or what it failed with; on the cluster all at once, else one after another."""
    from recon.pipeline import run_shoot

    stop = threading.Event()
    out: dict[str, dict[str, Any] | BaseException] = {}

    def one(shoot: Path, label: str) -> dict[str, Any]:
        return run_shoot(shoot, show.progress(label, stop), cluster=cluster)

    with ThreadPoolExecutor(max_workers=len(shoots) if cluster is not None else 1, thread_name_prefix="batch") as pool:
        futures: dict[Future[dict[str, Any]], str] = {pool.submit(one, s, lb): lb for s, lb in zip(shoots, labels, strict=True)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in done:
                    label = futures[fut]
                    exc = fut.exception()
                    out[label] = fut.result() if exc is None else exc
                    show.finish(label, "done" if exc is None else f"failed: {_reason(exc)}")
        except BaseException:  # Ctrl-C: the running pipelines stop at their next report, the waiting ones at once
            stop.set()
            for fut in pending:
                fut.cancel()
            raise
    return out


def run(args: argparse.Namespace) -> Outcome:
    shoots: list[Path] = list(args.shoots)
    labels = [str(s) for s in shoots]
    if len(set(labels)) != len(labels):
        from recon.pipeline import PipelineError

        dup = next(lb for lb in labels if labels.count(lb) > 1)
        raise PipelineError(f"shoot folder {dup} is named twice")
    t0 = time.perf_counter()
    with open_cluster(args) as cluster, BatchDisplay(labels) as show:
        if cluster is not None:
            print(f"batch: {len(shoots)} shoot(s) on the Dask cluster at {cluster.address} ({cluster.workers()} workers)",
                  file=sys.stderr, flush=True)
        results = _run_shoots(shoots, labels, cluster, show)
    lines: list[str] = []
    data: dict[str, dict[str, Any]] = {}
    for label in labels:
        res = results[label]
        if isinstance(res, BaseException):
            lines.append(f"{label} failed: {_reason(res)}")
            data[label] = {"status": "failed", "reason": _reason(res)}
        else:
            lines.append(f"{label} done")
            data[label] = {"status": "done", "report": res}
    for line in lines:
        print(line)
    failed = sum(1 for r in results.values() if isinstance(r, BaseException))
    print(f"batch: {len(shoots) - failed} done, {failed} failed in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return Outcome({"shoots": data}, status=1 if failed else 0,
                   error=f"{failed} of {len(shoots)} shoot(s) failed" if failed else None)
