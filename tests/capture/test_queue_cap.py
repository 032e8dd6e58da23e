"""The pipeline queue's cap (``pipeline.max_queued_jobs``): a hair shoot stored while the queue is full is kept,
said to be deferred (event, shot list, shot), and queued once there is room — through the real daemon."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from capture.state import ShotState
from rig.config import PipelineConfig


def test_a_shoot_stored_beyond_the_cap_is_deferred_then_queued_when_there_is_room(make_daemon) -> None:
    gate = threading.Event()
    ran: list[str] = []

    def pipeline(shoot_dir: Path, progress, **kw) -> dict:
        ran.append(shoot_dir.name)
        gate.wait(20)
        return {}

    d, _ = make_daemon(2, pipeline=pipeline, pipeline_config=PipelineConfig(max_queued_jobs=1))
    first = d.shoot_and_wait(20)
    deadline = time.monotonic() + 10
    while not ran:  # the first job runs (and so no longer waits in the queue) ...
        assert time.monotonic() < deadline
        time.sleep(0.02)
    second, third = d.shoot_and_wait(20), d.shoot_and_wait(20)  # ... the second waits: the queue is full
    assert {r.state for r in (first, second, third)} == {ShotState.STORED} and third.shoot_dir.is_dir()
    assert d.queue.latest_for(second.shot_id).state == "queued" and d.queue.latest_for(third.shot_id) is None
    assert d.deferred() == [third.shot_id]
    rows = {r["id"]: r for r in d.shots()}
    assert rows[third.shot_id]["pipeline"] == {"id": None, "state": "deferred", "error": None}
    assert d.shot(third.shot_id)["deferred"] is True and d.shot(second.shot_id)["deferred"] is False
    said = [e.data for e in d.events.since(0) if e.kind == "pipeline" and e.data.get("shot") == third.shot_id]
    assert said == [{"shot": third.shot_id, "job": None, "state": "deferred",
                     "error": "processing is behind (1 shoots wait): the photos are kept and queued when there is room"}]
    gate.set()  # the queue drains: the deferred shoot is queued and run, in order
    assert d.queue.wait_idle(20)
    deadline = time.monotonic() + 20
    while d.queue.latest_for(third.shot_id) is None or d.queue.latest_for(third.shot_id).state != "done":
        assert time.monotonic() < deadline, d.deferred()
        time.sleep(0.05)
    assert ran == [first.shot_id, second.shot_id, third.shot_id] and d.deferred() == []
