"""The event bus: ids, Last-Event-ID replay, bounded subscriber queues, many publishers."""

from __future__ import annotations

import threading

import pytest

from capture.events import EventBus


def test_ids_increase_and_sse_format() -> None:
    bus = EventBus()
    a = bus.publish("state", {"shot": "x", "state": "arming"})
    b = bus.publish("frame", {"received": 1, "expected": 66})
    assert (a.id, b.id, bus.last_id) == (1, 2, 2)
    assert b.sse() == 'id: 2\nevent: frame\ndata: {"received":1,"expected":66}\n\n'
    with pytest.raises(ValueError, match="unknown event kind"):
        bus.publish("nonsense", {})


def test_subscriber_resumes_after_last_event_id() -> None:
    bus = EventBus()
    for i in range(5):
        bus.publish("frame", {"received": i})
    with bus.subscribe(last_event_id=3) as sub:
        got = [sub.get(0.1), sub.get(0.1)]
        assert [e.id for e in got] == [4, 5]
        assert sub.get(0.01) is None
        bus.publish("verify", {"ok": 5})
        assert sub.get(1.0).kind == "verify"
    assert bus.subscribers == 0


def test_slow_subscriber_is_bounded_and_told_what_it_lost() -> None:
    bus = EventBus(queue_size=4)
    sub = bus.subscribe()
    for i in range(10):
        bus.publish("frame", {"received": i})
    first = sub.get(0.1)
    assert first.kind == "dropped" and first.data == {"count": 6}
    rest = [sub.get(0.1).data["received"] for _ in range(4)]
    assert rest == [6, 7, 8, 9]
    sub.close()


def test_resume_from_beyond_history_or_an_earlier_run_reports_a_gap() -> None:
    bus = EventBus(history=3)
    for i in range(10):
        bus.publish("frame", {"received": i})
    sub = bus.subscribe(last_event_id=2)
    e = sub.get(0.1)
    assert e.kind == "dropped" and e.data["count"] == 5  # ids 3..7 are no longer held
    assert [sub.get(0.1).id for _ in range(3)] == [8, 9, 10]
    stale = bus.subscribe(last_event_id=500)  # an id from before a daemon restart
    assert stale.get(0.1).kind == "dropped"
    sub.close()
    stale.close()


def test_concurrent_publishers_give_unique_ordered_ids() -> None:
    bus = EventBus(history=5000, queue_size=5000)
    sub = bus.subscribe()
    wakes = []
    sub.waker = lambda: wakes.append(1)

    def pub() -> None:
        for _ in range(200):
            bus.publish("frame", {})

    threads = [threading.Thread(target=pub) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ids = []
    while (e := sub.get(0.01)) is not None:
        ids.append(e.id)
    assert ids == list(range(1, 801)) and len(wakes) == 800


def test_close_wakes_a_blocked_reader() -> None:
    bus = EventBus()
    sub = bus.subscribe()
    out = []
    t = threading.Thread(target=lambda: out.append(sub.get(5.0)))
    t.start()
    bus.close()
    t.join(2.0)
    assert not t.is_alive() and out == [None] and sub.closed
