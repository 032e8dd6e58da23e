"""Bus scheduling: at most ``cameras.max_downloads_per_bus`` frame downloads at once on one USB bus.

Cameras on one bus share its bandwidth: starting all of a bus's downloads together only makes every transfer
late (and each one risks its own ``timeouts.download_s``), so :class:`BusScheduler` starts up to ``limit`` per
bus and queues the rest first come, first served; each finished (or given-up) transfer starts the next one
waiting on its bus. Buses are independent of each other. The transfers themselves run wherever ``launch``
puts them (each camera's worker thread, :meth:`capture.devices.RigDevices.call`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future

from rig.cameras.base import Frame, FrameRef

__all__ = ["BusScheduler"]


class BusScheduler:
    """At most ``limit`` downloads at once per bus; the rest wait their turn (FIFO per bus).

    ``launch(serial, ref)`` starts one download and returns its future; ``done(serial, future)`` is called when
    it has finished (on the thread that finished it). ``started[serial]`` is the :func:`time.monotonic` time a
    download actually began, so its deadline counts from there, not from its wait in the queue.
    """

    def __init__(self, limit: int, launch: Callable[[str, FrameRef], Future[Frame]],
                 done: Callable[[str, Future[Frame]], None]) -> None:
        self._limit = max(1, int(limit))
        self._launch = launch
        self._done = done
        self._lock = threading.Lock()
        self._active: dict[str, set[str]] = {}
        self._waiting: dict[str, list[tuple[str, FrameRef]]] = {}
        self.started: dict[str, float] = {}

    def request(self, bus: str, serial: str, ref: FrameRef) -> None:
        """Download ``ref`` of camera ``serial`` on ``bus`` now, or as soon as the bus has a free slot."""
        with self._lock:
            act = self._active.setdefault(bus, set())
            if len(act) >= self._limit:
                self._waiting.setdefault(bus, []).append((serial, ref))
                return
            act.add(serial)
        self._start(bus, serial, ref)

    def _start(self, bus: str, serial: str, ref: FrameRef) -> None:
        self.started[serial] = time.monotonic()
        try:
            fut = self._launch(serial, ref)
        except Exception as exc:  # the worker refused the job: report it like a failed download
            fut = Future()
            fut.set_exception(exc)
        fut.add_done_callback(lambda f: self._finished(bus, serial, f))

    def _finished(self, bus: str, serial: str, fut: Future[Frame] | None) -> None:
        if fut is not None:
            self._done(serial, fut)
        nxt = None
        with self._lock:
            act = self._active.get(bus, set())
            if serial not in act:
                return
            act.discard(serial)
            wait = self._waiting.get(bus)
            if wait:
                nxt = wait.pop(0)
                act.add(nxt[0])
        if nxt is not None:
            self._start(bus, *nxt)

    def give_up(self, bus: str, serial: str) -> None:
        """Free the slot of a download that ran past its deadline (its late result is ignored by the shot)."""
        with self._lock:
            wait = self._waiting.get(bus, [])
            self._waiting[bus] = [w for w in wait if w[0] != serial]
        self._finished(bus, serial, None)
