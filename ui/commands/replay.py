"""``hairbooth replay SHOOT_DIR --store DIR [--fault KIND:CAMERA ...] [--pipeline]``: a recorded shoot through
the whole daemon on the mock rig.

The shoot's cameras become replay cameras behind a simulated trigger (the real adapter, worker and daemon
code run; shutter lag and per-bus transfer are simulated); one shot is taken, verified and stored in
``--store``, with the given faults injected (``missing``, ``drop``, ``late[:SECONDS]``, ``no-frame``,
``corrupt``, ``swapped-serial``, ``card-full``, ``battery-low``, ``clock-skew:CAM:SECONDS``, ``unplug[:SECONDS]``,
and the image faults ``defocus[:PX]``, ``overexpose[:STOPS]``, ``bumped:CAM:DEGREES``, on a camera by rig position or
serial;
``box-no-ack:A`` with ``--trigger esper``, ``usb-reset:BOARD`` with ``--trigger usb``). ``--pipeline`` also
runs the reconstruction pipeline on the stored shoot (otherwise it is only queued in the store). The stored
shoot's checks (:mod:`capture.checks`: focus, exposure, hair coverage, calibration drift) are waited for and
printed, one line per camera they name (``checks: camera 12 is out of focus ...``). Prints
what happened, and the stored shoot's folder as its LAST line (exit status 1 when nothing was stored);
``--json`` prints the shot, the folder and the pipeline job as one JSON object instead. A store folder it
created is removed again when the replay fails with no shot in it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ui.commands import Outcome, add_json_option, follow_job, own_store
from ui.progress import ProgressDisplay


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
    add_json_option(p, "the shot, its folder and the pipeline job")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Outcome:
    from capture.errors import CaptureError
    from ui.wiring import build_daemon, mock_config

    with own_store(args.store) as store:
        cfg = mock_config(args.shoot, store, trigger_backend=args.trigger)
        daemon = build_daemon(cfg, faults=args.fault, pipeline_worker=args.pipeline)
        code = 0
        data: dict[str, Any] = {}
        try:
            daemon.start()
            rig = _failures(daemon)
            for dev, why in rig.items():
                print(f"rig: {dev}: {why}", file=sys.stderr)
            result = daemon.shoot_and_wait(float(cfg.timeouts.shot_s) + 60.0)
            data = {"shot": result.to_json(), "shoot_dir": result.shoot_dir, "rig_failures": rig}
            print(f"shot {result.shot_id}: {result.state.value} ({result.status or 'nothing stored'})"
                  + (f"; {len(result.missing)} camera(s) missing" if result.missing else ""))
            for serial, why in result.missing.items():
                pos = cfg.camera_by_serial(serial).position
                print(f"  camera {pos} ({serial}): {why}")
            t = result.timings_s
            if "total_s" in t:
                print(f"  took {t['total_s']:.2f} s (collect {t.get('collect_s', 0):.2f} s, verify {t.get('verify_s', 0):.2f} s, "
                      f"store {t.get('store_s', 0):.2f} s)")
            if result.stored:
                checks = daemon.wait_checks(result.shot_id, 60.0)
                data["checks"] = checks
                if checks is not None:
                    t_checks = checks.get("seconds", 0.0)
                    print(f"checks: {'all passed' if checks['ok'] else 'take it again'} ({t_checks:.1f} s after storing, "
                          f"{checks.get('cpu_s', 0.0):.1f} CPU-s)")
                    for f in checks["failures"]:
                        print(f"  {f['message']}")
            if not result.stored:
                code = 1
            elif args.pipeline:
                with ProgressDisplay() as show:
                    job = follow_job(daemon.queue, result.shot_id, args.pipeline_timeout, show)
                if job is not None and job.state in ("queued", "running"):
                    raise CaptureError(f"pipeline still running after {args.pipeline_timeout:g} s")
                data["pipeline"] = None if job is None else {"state": job.state, "error": job.error,
                                                             "seconds": job.seconds, "report": job.report}
                if job is None or job.state != "done":
                    print(f"pipeline: {'not run' if job is None else job.state}: {job.error if job else ''}", file=sys.stderr)
                    code = 1
                else:
                    print(f"pipeline: done in {job.seconds or 0.0:.1f} s")
        finally:
            daemon.stop()
        if data.get("shoot_dir") is not None:
            print(data["shoot_dir"])
        return Outcome(data, code)


def _failures(daemon: object) -> dict[str, str]:
    recs = daemon.devices.health(refresh=False)  # type: ignore[attr-defined]
    return {r.device: (r.cause or r.state) for r in recs if not r.ok}
