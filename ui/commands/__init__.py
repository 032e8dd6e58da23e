"""One module per hairbooth subcommand group; each exposes ``register(subparsers)``.

Also the conventions the handlers share: :class:`Outcome` (what a handler returns when it has a result for
``--json``), :func:`add_json_option`, :func:`own_store` (a store folder the command made itself is
removed again when the command fails) and :func:`follow_job` (a queued pipeline job awaited with its progress).
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from capture.queue import Job, PipelineQueue
    from hairfit.progress import Progress

__all__ = ["Outcome", "add_json_option", "follow_job", "own_store"]


@dataclass(frozen=True)
class Outcome:
    """A handler's result: ``data`` is printed as the one JSON object on stdout under ``--json`` (and dropped
    otherwise, the handler having printed its summary); ``status`` is the exit status; ``error``, when set
    under ``--json``, is printed as the one-line error on stderr (the failure's details are in ``data``)."""

    data: dict[str, Any] = field(default_factory=dict)
    status: int = 0
    error: str | None = None


def add_json_option(p: argparse.ArgumentParser, what: str = "the result") -> None:
    """``--json``: ``what`` as one JSON object on stdout; the command's other output goes to stderr."""
    p.add_argument("--json", action="store_true",
                   help=f"print {what} as one JSON object on stdout (progress and other output go to stderr)")


@contextlib.contextmanager
def own_store(path: Path | None, *, prefix: str = "hairbooth-store-") -> Iterator[Path]:
    """The store folder ``path``, or a new temporary folder when None, for the block's time.

    A folder this command created and that holds no shot (stored, failed or staged) is removed when the
    block fails, and a temporary one also when it ends: a failed command leaves no store behind. A store
    that existed before, or one with a shot in it, is never removed.
    """
    made = path is None or not path.exists()
    root = Path(tempfile.mkdtemp(prefix=prefix)) if path is None else path
    failed = True
    try:
        yield root
        failed = False
    finally:
        if made and (failed or path is None) and _holds_no_shot(root):
            shutil.rmtree(root, ignore_errors=True)


def _holds_no_shot(root: Path) -> bool:
    for sub in ("staging", "shoots", "failed"):
        d = root / sub
        if d.is_dir() and any(d.iterdir()):
            return False
    return True


def follow_job(queue: PipelineQueue, shoot_id: str, timeout_s: float, progress: Progress, *,
               poll_s: float = 0.5) -> Job | None:
    """Wait for the pipeline job of ``shoot_id`` in ``queue`` to end, showing its progress; returns the job (None
    when none was queued), still pending after ``timeout_s``.

    The job's progress is the queue's stored latest report (:class:`capture.queue.JobProgress`), read back at
    each poll and passed on to ``progress(stage, fraction, message)``.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        job = queue.latest_for(shoot_id)
        if job is None:  # the daemon queues a stored shoot once its shot (and its checks) ended: none will come
            return None
        if job.progress is not None:
            progress(job.progress.stage, job.progress.fraction, job.progress.message)
        if job.state not in ("queued", "running") or time.monotonic() > deadline:
            return job
        time.sleep(poll_s)
