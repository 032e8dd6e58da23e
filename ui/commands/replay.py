"""``hairbooth replay SHOOT_DIR --store DIR [--fault KIND:CAMERA ...] [--pipeline]``: a recorded shoot through
the whole daemon on the mock rig.

The shoot's cameras become replay cameras behind a simulated trigger (the real adapter, worker and daemon
code run; shutter lag and per-bus transfer are simulated); one shot is taken, verified and stored in
``--store``, with the given faults injected (``missing``, ``drop``, ``late[:SECONDS]``, ``no-frame``,
``corrupt``, ``swapped-serial``, ``card-full``, ``battery-low`` on a camera by rig position or serial;
``box-no-ack:A`` with ``--trigger esper``, ``usb-reset:BOARD`` with ``--trigger usb``). ``--pipeline`` also
runs the reconstruction pipeline on the stored shoot (otherwise it is only queued in the store). Prints
what happened, and the stored shoot's folder as its LAST line (exit status 1 when nothing was stored).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a recorded shoot through the daemon on the mock rig (with faults)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("shoot", type=Path, metavar="SHOOT_DIR", help="a recorded shoot (recon.shoot layout)")
    p.add_argument("--store", type=Path, required=True, help="shoot store folder (created)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND:CAMERA",
                   help="inject a fault, e.g. drop:37 or late:12:8 (repeatable)")
    p.add_argument("--trigger", choices=("gpiod", "esper", "usb"), default="gpiod", help="simulated trigger backend")
    p.add_argument("--pipeline", action="store_true", help="run the reconstruction pipeline on the stored shoot")
    p.add_argument("--pipeline-timeout", type=float, default=3600.0, help="seconds to wait for the pipeline")
    p.add_argument("--json", action="store_true", help="print the shot result as JSON (the folder stays the last line)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from capture.errors import CaptureError
    from ui.wiring import build_daemon, mock_config

    cfg = mock_config(args.shoot, args.store, trigger_backend=args.trigger)
    daemon = build_daemon(cfg, faults=args.fault, pipeline_worker=args.pipeline)
    code = 0
    result = None
    try:
        daemon.start()
        rig = [f"{dev}: {why}" for dev, why in _failures(daemon).items()]
        for line in rig:
            print(f"rig: {line}", file=sys.stderr)
        result = daemon.shoot_and_wait(float(cfg.timeouts.shot_s) + 60.0)
        print(f"shot {result.shot_id}: {result.state.value} ({result.status or 'nothing stored'})"
              + (f"; {len(result.missing)} camera(s) missing" if result.missing else ""))
        for serial, why in result.missing.items():
            pos = cfg.camera_by_serial(serial).position
            print(f"  camera {pos} ({serial}): {why}")
        t = result.timings_s
        if "total_s" in t:
            print(f"  took {t['total_s']:.2f} s (collect {t.get('collect_s', 0):.2f} s, verify {t.get('verify_s', 0):.2f} s, "
                  f"store {t.get('store_s', 0):.2f} s)")
        if args.json:
            print(json.dumps(result.to_json()))
        if not result.stored:
            code = 1
        elif args.pipeline:
            if not daemon.queue.wait_idle(args.pipeline_timeout):
                raise CaptureError(f"pipeline still running after {args.pipeline_timeout:g} s")
            job = daemon.queue.latest_for(result.shot_id)
            if job is None or job.state != "done":
                print(f"pipeline: {'not run' if job is None else job.state}: {job.error if job else ''}", file=sys.stderr)
                code = 1
            else:
                print(f"pipeline: done in {job.seconds or 0.0:.1f} s")
    finally:
        daemon.stop()
    if result is not None and result.shoot_dir is not None:
        print(result.shoot_dir)
    return code


def _failures(daemon: object) -> dict[str, str]:
    recs = daemon.devices.health(refresh=False)  # type: ignore[attr-defined]
    return {r.device: (r.cause or r.state) for r in recs if not r.ok}
