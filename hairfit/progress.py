"""The one progress call shape of every long-running stage, from a kernel loop up to the capture queue.

A stage reports ``progress(stage, fraction, message)``: ``stage`` a short name (``"segment"``, ``"voting"``),
``fraction`` in [0, 1] of that stage, ``message`` an optional human line ("view 12/66"). Lower layers
(hairfit, recon) accept any callable of this shape; the capture queue, the CLI's progress display and the
web console's job view are such callables. It lives here, in the lowest layer, so every package can name it.
"""

from __future__ import annotations

from typing import Protocol

__all__ = ["Progress", "no_progress", "steps"]


class Progress(Protocol):
    """``progress(stage, fraction, message="")``: ``fraction`` of ``stage`` done, in [0, 1]."""

    def __call__(self, stage: str, fraction: float, message: str = "", /) -> None: ...


def no_progress(stage: str, fraction: float, message: str = "", /) -> None:
    """A progress sink that drops every report (the default of a stage called without one)."""


def steps(progress: Progress, stage: str, done: int, total: int, message: str = "") -> None:
    """Report ``done`` of ``total`` items of ``stage`` as a fraction (a stage of no items reports 1)."""
    progress(stage, 1.0 if total <= 0 else min(1.0, max(0.0, done / total)), message)
