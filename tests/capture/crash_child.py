"""A daemon process for the SIGKILL tests: ``python -m tests.capture.crash_child WORKDIR MODE``.

MODE ``hold:<checkpoint>`` shoots once, prints ``CP <name>`` at every checkpoint and, at the named one,
prints ``HOLD`` and waits to be killed. MODE ``loop:<n>`` shoots ``n`` times, printing ``SHOT <id> <state>``.
MODE ``restart`` starts a daemon on the same store and cards (it resumes what it finds), prints one JSON
line (the resumed shots, the store's contents) and stops cleanly. The rig is the fake card rig of
tests/capture/fakes.py, so the frames a killed process left on the cards are there for the restart.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from capture.daemon import Daemon
from capture.devices import RigDevices
from capture.events import EventBus
from capture.queue import PipelineQueue
from capture.store import ShootStore
from tests.capture.fakes import FakeRig, rig_config


def build(work: Path, checkpoint=None) -> Daemon:
    cfg = rig_config(work, 6)
    rig = FakeRig(cfg, work / "cards")
    store = ShootStore(cfg.store_dir)
    events = EventBus()
    queue = PipelineQueue(store.queue_path, lambda d, p, **kw: {"shoot": d.name}, events=events)
    return Daemon(cfg, RigDevices(cfg, rig.trigger, rig.cameras), store, queue, events, checkpoint=checkpoint)


def main(work: Path, mode: str) -> int:
    kind, _, arg = mode.partition(":")
    if kind == "hold":
        def checkpoint(name: str) -> None:
            print(f"CP {name}", flush=True)
            if name == arg:
                print("HOLD", flush=True)
                time.sleep(3600)

        d = build(work, checkpoint).start()
        r = d.shoot_and_wait(60)
        print(f"SHOT {r.shot_id} {r.state.value}", flush=True)
        d.stop()
        return 0
    if kind == "loop":
        d = build(work).start()
        print("READY", flush=True)
        for _ in range(int(arg)):
            r = d.shoot_and_wait(60)
            print(f"SHOT {r.shot_id} {r.state.value}", flush=True)
        d.stop()
        return 0
    if kind == "restart":
        d = build(work).start()
        d.queue.wait_idle(20)
        out = {
            "resumed": [r.to_json() for r in d.resumed],
            "stored": d.store.stored_ids(),
            "failed": sorted(p.name for p in d.store.failed_dir.iterdir()),
            "staging": sorted(p.name for p in d.store.staging_dir.iterdir()),
            "jobs": {j.shoot_id: j.state for j in d.queue.jobs()},
        }
        d.stop()
        print(json.dumps(out), flush=True)
        return 0
    raise SystemExit(f"unknown mode {mode!r}")


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), sys.argv[2]))
