"""A thread-safe event bus: what the daemon tells the booth page, the console and ``hairbooth shoot``.

Every event gets an increasing integer id, so a server-sent-events client that reconnects sends
``Last-Event-ID`` and gets what it missed from a bounded history. Each subscriber has its own bounded
queue: a slow client can never make the daemon wait or grow memory without bound — when its queue is
full the oldest events are dropped and the client receives one ``dropped`` event (with the count) telling
it to re-read the state from the API instead of trusting its event stream.

Event kinds (``Event.kind``) and their ``data``:

- ``state``      ``{"shot": id, "state": "collecting", "note": str, "at": ISO}`` — a shot changed state
- ``frame``      ``{"shot": id, "serial", "position", "received": n, "expected": 66}`` — a frame was stored
- ``camera``     ``{"shot": id, "serial", "position", "error": str}`` — a camera failed during the shot
- ``verify``     ``{"shot": id, "ok": n, "failed": {serial: why}, "spread_ms": float}``
- ``stored``     ``{"shot": id, "stored": bool, "state": final state, "dir": path, "status": manifest status,
  "missing": {serial: why}}`` — the last event of every shot (``stored`` false: kept under failed/, ``note`` why)
- ``checks``     ``{"shot": id, "dir": path, "ok": bool (None: could not check), "failures": [{"serial", "position",
  "check", "message"}], "recalibrate": bool, "retake": bool, "reason": str, "seconds", "at", "file"}`` — the shot
  checks of a stored hair shot (:mod:`capture.checks`), seconds after its ``stored``
- ``pipeline``   ``{"job": id, "shot": id, "state": "queued"|"running"|"done"|"failed"|"cancelled", "stage",
  "fraction"}`` (``"cancelling": true`` while a running job has been asked to stop)
- ``fault``      ``{"device": name, "cause": str}`` — a device problem outside a shot (or a trigger error)
- ``rig``        ``{"ok": bool, "failures": {device: cause}}`` — rig health after open / a status refresh
- ``dropped``    ``{"count": n}`` — this subscriber lost ``n`` events (queue overflow)
"""

from __future__ import annotations

import collections
import json
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["EVENT_KINDS", "Event", "EventBus", "Subscription"]

EVENT_KINDS = ("state", "frame", "camera", "verify", "stored", "checks", "pipeline", "fault", "rig", "dropped")


@dataclass(frozen=True)
class Event:
    """One event: ``id`` (increasing from 1), ``kind`` (see the module docstring), JSON-able ``data``, epoch ``time``."""

    id: int
    kind: str
    data: dict[str, Any]
    time: float

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "time": self.time, "data": self.data}

    def sse(self) -> str:
        """The event as one server-sent-events message (``id:``, ``event:``, ``data:`` and a blank line)."""
        return f"id: {self.id}\nevent: {self.kind}\ndata: {json.dumps(self.data, separators=(',', ':'))}\n\n"


class Subscription:
    """One subscriber's bounded queue. Use :meth:`get` (blocking with a timeout) or iterate; :meth:`close` ends it.

    ``waker`` (optional) is called from the publishing thread after an event is queued — an asyncio server
    sets it to ``loop.call_soon_threadsafe(event.set)`` so it does not need a thread per client.
    """

    def __init__(self, bus: EventBus, maxsize: int) -> None:
        self._bus = bus
        self._q: collections.deque[Event] = collections.deque()
        self._maxsize = maxsize
        self._dropped = 0
        self._cond = threading.Condition()
        self._closed = False
        self.waker: Callable[[], None] | None = None

    @property
    def closed(self) -> bool:
        return self._closed

    def _put(self, ev: Event) -> None:
        with self._cond:
            if self._closed:
                return
            if len(self._q) >= self._maxsize:
                self._q.popleft()
                self._dropped += 1
            self._q.append(ev)
            self._cond.notify_all()
        waker = self.waker
        if waker is not None:
            waker()

    def get(self, timeout: float | None = None) -> Event | None:
        """The next event, or None after ``timeout`` seconds (or when closed). Reports overflow first."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._q and not self._closed and not self._dropped:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
            if self._dropped:
                n, self._dropped = self._dropped, 0
                last = self._q[0].id - 1 if self._q else self._bus.last_id
                return Event(last, "dropped", {"count": n}, time.time())
            if self._q:
                return self._q.popleft()
            return None

    def get_nowait(self) -> Event | None:
        return self.get(timeout=0)

    def __iter__(self) -> Iterator[Event]:
        while not self._closed:
            ev = self.get(timeout=0.5)
            if ev is not None:
                yield ev

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._q.clear()
            self._cond.notify_all()
        self._bus._remove(self)
        waker = self.waker
        if waker is not None:
            waker()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EventBus:
    """Publish/subscribe with ids, a replay history of ``history`` events and per-subscriber queues of ``queue_size``."""

    def __init__(self, *, history: int = 2000, queue_size: int = 1000, clock: Callable[[], float] = time.time) -> None:
        if history < 1 or queue_size < 1:
            raise ValueError(f"history and queue_size must be >= 1, got {history}, {queue_size}")
        self._lock = threading.Lock()
        self._history: collections.deque[Event] = collections.deque(maxlen=history)
        self._subs: list[Subscription] = []
        self._next = 1
        self._queue_size = queue_size
        self._clock = clock

    @property
    def last_id(self) -> int:
        """Id of the latest event (0 before the first)."""
        with self._lock:
            return self._next - 1

    def publish(self, kind: str, data: dict[str, Any] | None = None) -> Event:
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {kind!r} (known: {', '.join(EVENT_KINDS)})")
        with self._lock:
            ev = Event(self._next, kind, dict(data or {}), self._clock())
            self._next += 1
            self._history.append(ev)
            # delivered under the bus lock, so every subscriber sees ids in order even with many publishers
            for s in self._subs:
                s._put(ev)
        return ev

    def subscribe(self, *, last_event_id: int | None = None) -> Subscription:
        """A new subscription; with ``last_event_id`` it first receives the retained events after that id."""
        sub = Subscription(self, self._queue_size)
        with self._lock:
            if last_event_id is not None and last_event_id >= self._next:
                # an id from an earlier daemon run (ids restart at 1): the client must resync from the API
                sub._dropped = 1
                last_event_id = None
            if last_event_id is not None:
                missed = [e for e in self._history if e.id > last_event_id]
                first_kept = self._history[0].id if self._history else self._next
                # events older than the retained history (or beyond this queue) are lost: say so
                sub._dropped = max(0, first_kept - last_event_id - 1) + max(0, len(missed) - self._queue_size)
                for e in missed[-self._queue_size :]:
                    sub._q.append(e)
            self._subs.append(sub)
        return sub

    def since(self, last_event_id: int = 0) -> list[Event]:
        """Retained events after ``last_event_id`` (for polling clients)."""
        with self._lock:
            return [e for e in self._history if e.id > last_event_id]

    @property
    def subscribers(self) -> int:
        with self._lock:
            return len(self._subs)

    def _remove(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def close(self) -> None:
        """Close every subscription (server shutdown)."""
        with self._lock:
            subs = list(self._subs)
        for s in subs:
            s.close()
