"""Per-view work on a thread pool: OpenCV and the numba kernels release the GIL, so threads use every core.

OpenCV also runs its own worker threads inside each call; with one view per pool thread those only
oversubscribe the cores (measured 2x slower for the orientation maps on 2 cores), so while a pool of more
than one thread runs, cv2's process-wide thread count is held at 1 and restored afterwards.

Each item runs in a copy of the caller's :mod:`contextvars` context, as it would in the caller's own thread:
the log records of a capture job's pipeline carry its shoot id from every pool thread (:mod:`capture.logcontext`).
"""

from __future__ import annotations

import contextvars
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any

import cv2

__all__ = ["map_threads", "one_cv2_thread_per_worker"]


@contextmanager
def one_cv2_thread_per_worker(workers: int) -> Iterator[None]:
    """cv2 single-threaded while ``workers > 1`` pool threads run (see the module docstring)."""
    previous = cv2.getNumThreads()
    if workers > 1:
        cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)


def map_threads(fn: Callable[[Any], Any], items: Iterable[Any], *, workers: int) -> list[Any]:
    """``[fn(x) for x in items]`` on ``workers`` threads, in order, cv2 single-threaded meanwhile; each call in a
    copy of the caller's context. The first failure is raised, the items not started by then are dropped."""
    with one_cv2_thread_per_worker(workers), ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(contextvars.copy_context().run, fn, x) for x in items]
        try:
            return [f.result() for f in futures]
        finally:
            for f in futures:
                f.cancel()
