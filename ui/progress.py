"""The one progress display of every long ``hairbooth`` command: a bar with ETA on a terminal, plain lines otherwise.

:class:`ProgressDisplay` is a :class:`hairfit.progress.Progress`: the command passes it to the stage it runs,
which calls ``display(stage, fraction, message)``. Where the stream (stderr by default) is a terminal, each
stage gets one `rich` bar line (stage, bar, percentage, time left, the latest message), redrawn in place;
output printed while the bars are up (the command's own lines, log records) appears above them. Anywhere
else (a pipe, a log file, CI) it writes plain lines and no control characters: one when a stage starts,
one at each quarter of it, one when it ends. The display is a context manager; leaving it ends the bars
(on success and on an error alike) so that later output starts on a clean line.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from types import TracebackType
from typing import IO, TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress as RichProgress
    from rich.progress import TaskID

__all__ = ["ProgressDisplay"]


class ProgressDisplay:
    """``display(stage, fraction, message="")`` drawn on ``stream`` (stderr by default).

    ``tty`` forces the terminal (True) or the plain-line (False) form; by default it is the stream's
    ``isatty()``. ``fraction`` is clamped to [0, 1]; None (a stage that cannot tell how far it is) updates
    only the message. Calls may come from several threads (the pipeline's per-view workers).
    """

    def __init__(self, stream: IO[str] | None = None, *, tty: bool | None = None) -> None:
        self.stream: IO[str] = stream if stream is not None else sys.stderr
        self.tty: bool = self.stream.isatty() if tty is None else tty
        self._lock = threading.Lock()
        # plain lines: the current stage, the quarters of it already written, whether its end was written
        self._stage: str | None = None
        self._quarter = 0
        self._ended = False
        self._t_stage = 0.0
        # terminal: the rich bars, one task per stage, and the log handlers moved above the bars
        self._bars: RichProgress | None = None
        self._tasks: dict[str, TaskID] = {}
        self._moved: list[tuple[logging.StreamHandler[IO[str]], IO[str]]] = []

    def __call__(self, stage: str, fraction: float | None, message: str = "", /) -> None:
        frac = None if fraction is None else min(max(float(fraction), 0.0), 1.0)
        with self._lock:
            if self.tty:
                self._draw(stage, frac, message)
            else:
                self._line(stage, frac, message)

    def __enter__(self) -> ProgressDisplay:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """End the bars (a terminal): the last state of each stays on screen, later output goes below it."""
        with self._lock:
            bars, self._bars = self._bars, None
            if bars is None:
                return
            for handler, stream in self._moved:
                handler.setStream(stream)
            self._moved = []
            bars.stop()

    # ---------------------------------------------------------------------------------------- plain lines
    def _line(self, stage: str, frac: float | None, message: str) -> None:
        now = time.monotonic()
        if stage != self._stage:
            self._stage, self._quarter, self._ended, self._t_stage = stage, 0, False, now
            self.stream.write(f"{stage}: started{f' ({message})' if message else ''}\n")
        if frac is None or self._ended:
            self.stream.flush()
            return
        if frac >= 1.0:
            self._ended = True
            self.stream.write(f"{stage}: {message or f'done in {now - self._t_stage:.1f} s'}\n")
        elif int(4 * frac) > self._quarter:
            self._quarter = int(4 * frac)
            self.stream.write(f"{stage}: {25 * self._quarter} %{f' {message}' if message else ''}\n")
        self.stream.flush()

    # ---------------------------------------------------------------------------------------- terminal
    def _draw(self, stage: str, frac: float | None, message: str) -> None:
        bars = self._bars if self._bars is not None else self._start()
        task = self._tasks.get(stage)
        if task is None:
            for other in self._tasks.values():  # a new stage: the ones before it are over
                bars.update(other, completed=1.0)
            task = self._tasks[stage] = bars.add_task(stage, total=1.0, message="")
        if frac is None:
            bars.update(task, message=message)
        else:
            bars.update(task, completed=frac, message=message)

    def _start(self) -> RichProgress:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeRemainingColumn

        console = Console(file=self.stream, force_terminal=True, highlight=False)
        stdout_here = sys.stdout.isatty() and _same_terminal(sys.stdout, self.stream)
        bars = Progress(TextColumn("{task.description:<10}", markup=False), BarColumn(), TaskProgressColumn(),
                        TimeRemainingColumn(), TextColumn("{task.fields[message]}", markup=False),
                        console=console, redirect_stdout=stdout_here, redirect_stderr=self.stream is sys.stderr)
        bars.start()
        # log handlers hold the stream itself, not sys.stderr: their records go through the console, above the bars
        for handler in logging.getLogger().handlers:
            if type(handler) is logging.StreamHandler and handler.stream is self.stream:
                old = handler.setStream(_AboveBars(console))
                if old is not None:
                    self._moved.append((handler, old))
        self._bars = bars
        return bars


class _AboveBars:
    """A text stream whose complete lines are printed above the bars (for the log handlers)."""

    def __init__(self, console: Console) -> None:
        self._console = console
        self._buffer = ""

    def write(self, text: str) -> int:
        self._buffer += text
        if "\n" in self._buffer:
            done, _, self._buffer = self._buffer.rpartition("\n")
            self._console.print(done, markup=False, highlight=False, soft_wrap=True)
        return len(text)

    def flush(self) -> None:
        pass


def _same_terminal(a: IO[str], b: IO[str]) -> bool:
    """Whether two streams write to the same terminal device (stdout and stderr on one console)."""
    import os

    try:
        return os.path.samestat(os.fstat(a.fileno()), os.fstat(b.fileno()))
    except (OSError, ValueError, AttributeError):
        return False
