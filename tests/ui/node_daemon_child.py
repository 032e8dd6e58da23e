"""A booth daemon whose cameras are on capture nodes, for the SIGKILL test: ``python -m tests.ui.node_daemon_child
CONFIG MODE``.

MODE ``hold:<checkpoint>`` shoots once and, at the named checkpoint, prints ``HOLD`` and waits to be killed;
MODE ``restart`` starts a daemon on the same store (it resumes what it finds through the nodes) and prints one
JSON line: the resumed shots and the store's contents. The nodes run in the test's process, not here, so
they outlive this one as a booth's capture computers outlive a crashed daemon.
"""

from __future__ import annotations

import json
import sys
import time

from rig.config import load_rig_config
from ui.wiring import build_daemon


def main(config: str, mode: str) -> int:
    kind, _, arg = mode.partition(":")
    cfg = load_rig_config(config)
    if kind == "hold":
        def checkpoint(name: str) -> None:
            print(f"CP {name}", flush=True)
            if name == arg:
                print("HOLD", flush=True)
                time.sleep(3600)

        d = build_daemon(cfg, pipeline=lambda p, pr, **k: {}, checkpoint=checkpoint).start()
        r = d.shoot_and_wait(120)
        print(f"SHOT {r.shot_id} {r.state.value}", flush=True)
        d.stop()
        return 0
    d = build_daemon(cfg, pipeline=lambda p, pr, **k: {}, pipeline_worker=False).start()
    out = {"resumed": [r.to_json() for r in d.resumed], "stored": d.store.stored_ids(),
           "staging": sorted(p.name for p in d.store.staging_dir.iterdir())}
    d.stop()
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
