"""The seam between capture and reconstruction: the one callable the pipeline queue runs.

The queue (:class:`capture.queue.PipelineQueue`) runs a :class:`Pipeline` on each stored hair shoot, one job at
a time, and keeps its latest progress report and its final report per job. The real one is
:func:`recon.pipeline.run_shoot`, passed in by the wiring (``ui.wiring.build_daemon``); tests pass small fakes
of the same shape. Progress is the one call shape of every stage (:class:`hairfit.progress.Progress`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from hairfit.progress import Progress

__all__ = ["Pipeline", "Progress"]


class Pipeline(Protocol):
    """``pipeline(shoot_dir, progress, *, force=())``: reconstruct a stored shoot; returns its report (JSON-ready).

    ``progress(stage, fraction, message)`` may be called at any rate, from any thread; the queue's
    progress callback raises :class:`~capture.errors.JobCancelled` once a cancel was requested, and the
    pipeline lets it propagate. ``force`` names stages to redo even when their outputs are up to date (a
    stage re-run asked for through the API).
    """

    def __call__(self, shoot_dir: Path, progress: Progress, *, force: tuple[str, ...] = ()) -> dict[str, Any]: ...
