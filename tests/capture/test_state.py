"""The shot state machine: the transition table, illegal transitions, the recorded history."""

from __future__ import annotations

import datetime as dt

import pytest

from capture.errors import CaptureError
from capture.state import (
    ACTIVE_STATES,
    STORED_STATES,
    TERMINAL_STATES,
    TRANSITIONS,
    IllegalTransition,
    ShotState,
    ShotStateMachine,
)

S = ShotState
HAPPY = [S.ARMING, S.FIRING, S.COLLECTING, S.VERIFYING, S.STORING, S.STORED]


def test_happy_path_and_history_times() -> None:
    t = iter(range(1_800_000_000, 1_800_000_100))
    m = ShotStateMachine("s1", clock=lambda: float(next(t)))
    for st in HAPPY:
        m.advance(st, note=f"to {st.value}")
    assert m.state is S.STORED and m.terminal
    hist = m.history
    assert [h.state for h in hist] == [S.IDLE, *HAPPY]
    times = [dt.datetime.fromisoformat(h.at) for h in hist]
    assert all(x.utcoffset() == dt.timedelta(0) for x in times)
    assert times == sorted(times) and times[1] - times[0] == dt.timedelta(seconds=1)
    assert m.history_json()[2] == {"state": "firing", "at": hist[2].at, "note": "to firing"}


def test_every_state_is_in_the_table_and_terminal_states_have_no_exit() -> None:
    assert set(TRANSITIONS) == set(ShotState)
    for st in TERMINAL_STATES:
        assert TRANSITIONS[st] == frozenset()
    assert STORED_STATES <= TERMINAL_STATES
    assert not (ACTIVE_STATES & TERMINAL_STATES)


def test_every_state_can_reach_an_end() -> None:
    for start in ShotState:
        seen, todo = {start}, [start]
        while todo:
            for nxt in TRANSITIONS[todo.pop()]:
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        assert seen & TERMINAL_STATES, start


@pytest.mark.parametrize(("path", "bad"), [
    ([], S.FIRING),                                   # idle -> firing skips arming
    ([S.ARMING], S.STORED),                           # nothing stored yet
    ([S.ARMING, S.FIRING, S.COLLECTING], S.ARMING),   # no going back
    (HAPPY, S.FAILED),                                # stored is final
    ([S.ARMING, S.FIRING, S.COLLECTING, S.VERIFYING, S.STORING], S.ABORTED),  # storing is not interrupted
])
def test_illegal_transitions_raise_naming_both_states(path: list[ShotState], bad: ShotState) -> None:
    m = ShotStateMachine("shot-x")
    for st in path:
        m.advance(st)
    before = m.history
    with pytest.raises(IllegalTransition) as e:
        m.advance(bad)
    assert isinstance(e.value, CaptureError) and isinstance(e.value, ValueError)
    assert "shot-x" in str(e.value) and f"from {m.state.value} to {bad.value}" in str(e.value)
    assert m.history == before


def test_resume_path_and_rebuild_from_history() -> None:
    seen = []
    m = ShotStateMachine("s2", on_change=lambda mach, tr: seen.append(tr.state))
    for st in (S.ARMING, S.FIRING, S.COLLECTING):
        m.advance(st)
    again = ShotStateMachine.from_history("s2", m.history_json())
    assert again.state is S.COLLECTING and again.history == m.history
    again.advance(S.RESUMING, "daemon restarted")
    again.advance(S.COLLECTING)
    again.advance(S.VERIFYING)
    again.advance(S.STORING)
    again.advance(S.INCOMPLETE, "2 cameras missing")
    assert again.history[-1].note == "2 cameras missing"
    assert seen == [S.ARMING, S.FIRING, S.COLLECTING]


def test_advance_with_a_given_time_and_notes_on_one_line() -> None:
    m = ShotStateMachine("s3")
    tr = m.advance(S.ARMING, "two\nlines", at="2026-01-01T00:00:00+00:00")
    assert tr.at == "2026-01-01T00:00:00+00:00" and tr.note == "two lines"
