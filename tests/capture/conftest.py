"""Fixtures: a daemon over the fake card rig, stopped (and checked for leaked threads) after each test."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from capture.daemon import Daemon
from capture.devices import RigDevices
from capture.events import EventBus
from capture.queue import PipelineQueue
from capture.store import ShootStore
from tests.capture.fakes import FakeRig, rig_config


def _ours() -> set[str]:
    return {t.name for t in threading.enumerate() if t.name.startswith(("camera-", "shot-", "pipeline-queue"))}


@pytest.fixture
def make_daemon(tmp_path: Path) -> Iterator[Callable[..., tuple[Daemon, FakeRig]]]:
    before = _ours()
    made: list[Daemon] = []

    def make(n: int = 6, *, faults: dict[int, str] | None = None, trigger_fail: str | None = None,
             pipeline: Callable[..., dict] | None = None, late_s: float = 3.0, start: bool = True,
             checkpoint: Callable[[str], None] | None = None, **cfg: Any) -> tuple[Daemon, FakeRig]:
        config = rig_config(tmp_path, n, **cfg)
        rig = FakeRig(config, tmp_path / "cards", faults=faults, trigger_fail=trigger_fail, late_s=late_s)
        devices = RigDevices(config, rig.trigger, rig.cameras)
        store = ShootStore(config.store_dir)
        events = EventBus()
        queue = PipelineQueue(store.queue_path, pipeline or (lambda d, p, **kw: {"shoot": d.name}), events=events)
        d = Daemon(config, devices, store, queue, events, checkpoint=checkpoint)
        made.append(d)
        if start:
            d.start()
        return d, rig

    yield make
    for d in made:
        d.stop()
    leaked = _ours() - before
    assert not leaked, f"threads left running: {sorted(leaked)}"
