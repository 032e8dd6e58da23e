"""The shot state machine: an explicit table of legal transitions, and a history of every state entered.

A shot goes ``idle → arming → firing → collecting → verifying → storing → stored`` when every camera
delivers. The other ends are ``incomplete`` (stored, but some cameras are missing and named),
``failed`` (nothing usable was stored; the reason is the note) and ``aborted`` (stopped on request).
A daemon restarted after a crash enters ``resuming`` from whatever active state the journal held, then
goes on collecting (frames still on the cards are fetched again), verifying and storing — or fails.

The table is the single place that says what may follow what: :meth:`ShotStateMachine.advance` raises
:class:`IllegalTransition` for anything else, so an orchestration bug shows up as an error naming both
states instead of as a shoot in a state nobody planned for. Times in the history are UTC ISO 8601 strings
(the manifest's ``capture.history``).
"""

from __future__ import annotations

import datetime as _dt
import enum
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from capture.errors import CaptureError

__all__ = [
    "ACTIVE_STATES",
    "ERROR_STATES",
    "STORED_STATES",
    "TERMINAL_STATES",
    "TRANSITIONS",
    "IllegalTransition",
    "ShotState",
    "ShotStateMachine",
    "Transition",
    "utc_iso",
]


class IllegalTransition(CaptureError, ValueError):
    """A state change the transition table does not allow (names the shot and both states)."""


class ShotState(enum.StrEnum):
    IDLE = "idle"
    ARMING = "arming"
    FIRING = "firing"
    COLLECTING = "collecting"
    VERIFYING = "verifying"
    STORING = "storing"
    RESUMING = "resuming"
    STORED = "stored"
    INCOMPLETE = "incomplete"
    FAILED = "failed"
    ABORTED = "aborted"


S = ShotState
#: States in which a shot is in progress (the daemon is busy; a crash here leaves a journal to resume).
ACTIVE_STATES = frozenset({S.ARMING, S.FIRING, S.COLLECTING, S.VERIFYING, S.STORING, S.RESUMING})
#: Ends of a shot: nothing follows them.
TERMINAL_STATES = frozenset({S.STORED, S.INCOMPLETE, S.FAILED, S.ABORTED})
#: Ends where a shoot folder was stored (and handed to the pipeline).
STORED_STATES = frozenset({S.STORED, S.INCOMPLETE})
#: Ends that a technician should look at.
ERROR_STATES = frozenset({S.INCOMPLETE, S.FAILED, S.ABORTED})

#: state -> the states that may follow it.
TRANSITIONS: Mapping[ShotState, frozenset[ShotState]] = {
    S.IDLE: frozenset({S.ARMING, S.FAILED, S.ABORTED}),
    S.ARMING: frozenset({S.FIRING, S.FAILED, S.ABORTED, S.RESUMING}),
    S.FIRING: frozenset({S.COLLECTING, S.FAILED, S.ABORTED, S.RESUMING}),
    S.COLLECTING: frozenset({S.VERIFYING, S.FAILED, S.ABORTED, S.RESUMING}),
    S.VERIFYING: frozenset({S.STORING, S.FAILED, S.ABORTED, S.RESUMING}),
    S.STORING: frozenset({S.STORED, S.INCOMPLETE, S.FAILED, S.RESUMING}),
    S.RESUMING: frozenset({S.COLLECTING, S.VERIFYING, S.STORING, S.STORED, S.INCOMPLETE, S.FAILED}),
    S.STORED: frozenset(),
    S.INCOMPLETE: frozenset(),
    S.FAILED: frozenset(),
    S.ABORTED: frozenset(),
}


def utc_iso(t: float) -> str:
    """Epoch seconds -> UTC ISO 8601 (``2026-12-13T11:00:00.123456+00:00``)."""
    return _dt.datetime.fromtimestamp(t, _dt.UTC).isoformat()


@dataclass(frozen=True)
class Transition:
    """One entry of the history: the state entered, when (UTC ISO 8601) and why."""

    state: ShotState
    at: str
    note: str = ""

    def to_json(self) -> dict[str, str]:
        return {"state": self.state.value, "at": self.at, "note": self.note}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Transition:
        return cls(ShotState(d["state"]), str(d["at"]), str(d.get("note", "")))


class ShotStateMachine:
    """The state of one shot, changed only through :meth:`advance` (thread-safe).

    ``clock`` gives epoch seconds (injected so tests can pin times); ``on_change(machine, transition)`` is
    called after every change, outside the lock — the shot journals and publishes events from it.
    """

    def __init__(
        self,
        shot_id: str,
        *,
        clock: Callable[[], float] = time.time,
        on_change: Callable[[ShotStateMachine, Transition], None] | None = None,
        history: Iterable[Transition] = (),
    ) -> None:
        self.shot_id = shot_id
        self._clock = clock
        self._on_change = on_change
        self._lock = threading.Lock()
        hist = list(history)
        self._history: list[Transition] = hist or [Transition(S.IDLE, utc_iso(clock()), "")]

    @property
    def state(self) -> ShotState:
        with self._lock:
            return self._history[-1].state

    @property
    def history(self) -> tuple[Transition, ...]:
        with self._lock:
            return tuple(self._history)

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL_STATES

    def can(self, to: ShotState) -> bool:
        return to in TRANSITIONS[self.state]

    def advance(self, to: ShotState, note: str = "", *, at: str | None = None) -> Transition:
        """Enter state ``to``; :class:`IllegalTransition` unless the table allows it from the current state.

        ``at`` (UTC ISO 8601) records a time already written elsewhere (the manifest's final entry) instead of now.
        """
        to = ShotState(to)
        with self._lock:
            cur = self._history[-1].state
            if to not in TRANSITIONS[cur]:
                allowed = ", ".join(sorted(s.value for s in TRANSITIONS[cur])) or "nothing (terminal)"
                raise IllegalTransition(f"shot {self.shot_id}: cannot go from {cur.value} to {to.value} (allowed: {allowed})")
            tr = Transition(to, at or utc_iso(self._clock()), " ".join(note.split()))
            self._history.append(tr)
        if self._on_change is not None:
            self._on_change(self, tr)
        return tr

    def history_json(self) -> list[dict[str, str]]:
        return [t.to_json() for t in self.history]

    @classmethod
    def from_history(
        cls,
        shot_id: str,
        history: Iterable[Mapping[str, Any]],
        *,
        clock: Callable[[], float] = time.time,
        on_change: Callable[[ShotStateMachine, Transition], None] | None = None,
    ) -> ShotStateMachine:
        """Rebuild a machine from a journal's history (the restart path)."""
        return cls(shot_id, clock=clock, on_change=on_change, history=[Transition.from_json(d) for d in history])
