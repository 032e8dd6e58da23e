"""``hairbooth replay SHOOT_DIR --store DIR [--fault KIND:CAMERA ...] [--pipeline]``: a recorded shoot through
the whole daemon on the mock rig.

The shoot's cameras become replay cameras behind a simulated trigger (the real adapter, worker and daemon
code run; shutter lag and per-bus transfer are simulated); one shot is taken, verified and stored in
``--store``, with the given faults injected (``missing``, ``drop``, ``late[:SECONDS]``, ``no-frame``,
``corrupt``, ``swapped-serial``, ``card-full``, ``battery-low``, ``clock-skew:CAM:SECONDS``, ``unplug[:SECONDS]``,
and the image faults ``defocus[:PX]``, ``overexpose[:STOPS]``, ``bumped:CAM:DEGREES``, on a camera by rig position or
serial;
``box-no-ack:A`` with ``--trigger esper``, ``usb-reset:BOARD`` with ``--trigger usb``, the board's serial:
``HB001``…). ``--trigger`` picks the simulated trigger: ``gpiod`` (a fake chip), ``esper`` (stock TriggerBoxes
on ptys), ``usb`` (stock HID relay boards) or ``ch340`` (CH340 serial relay boards; they acknowledge nothing, so
the cameras are EXIF-synced). ``--pipeline`` also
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

from rig.config import TRIGGER_BACKENDS
from ui.commands import Outcome, add_json_option, follow_job, own_store
from ui.progress import ProgressDisplay


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a recorded shoot through the daemon on the mock rig (with faults)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("shoot", type=Path, metavar="SHOOT_DIR", help="a recorded shoot (recon.shoot layout)")
    p.add_argument("--store", type=Path, required=True, help="shoot store folder (created)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND:CAMERA",
                   help="inject a fault, e.g. drop:37 or late:12:8 (repeatable)")
    p.add_argument("--trigger", choices=TRIGGER_BACKENDS, default="gpiod", help="simulated trigger backend")
    p.add_argument("--nodes", type=int, default=0, metavar="N",
                   help="split the cameras over N capture-node processes on 127.0.0.1 (faults node-down:K, "
                        "node-restart:K[:S])")
    p.add_argument("--pipeline", action="store_true", help="run the reconstruction pipeline on the stored shoot")
    p.add_argument("--pipeline-timeout", type=float, default=3600.0, help="seconds to wait for the pipeline")
    add_json_option(p, "the shot, its folder and the pipeline job")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Outcome:
    from capture.errors import CaptureError
    from ui.nodes import parse_node_fault
    from ui.wiring import build_daemon, mock_config

    node_faults = [f for f in (parse_node_fault(x) for x in args.fault) if f is not None]
    faults = [x for x in args.fault if parse_node_fault(x) is None]
    if node_faults and not args.nodes:
        raise CaptureError("node faults (node-down:K, node-restart:K) need --nodes N")
    with own_store(args.store) as store:
        nodes = None
        checkpoint = None
        if args.nodes:
            cfg, nodes, checkpoint = _with_nodes(args, store, node_faults)
        else:
            cfg = mock_config(args.shoot, store, trigger_backend=args.trigger)
        try:
            daemon = build_daemon(cfg, faults=faults, pipeline_worker=args.pipeline, checkpoint=checkpoint)
        except BaseException:
            if nodes is not None:
                nodes.close()
            raise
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
            data["nodes"] = _print_nodes(result.shoot_dir)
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
            if nodes is not None:
                nodes.close()
        if data.get("shoot_dir") is not None:
            print(data["shoot_dir"])
        return Outcome(data, code)


def _failures(daemon: object) -> dict[str, str]:
    recs = daemon.devices.health(refresh=False)  # type: ignore[attr-defined]
    return {r.device: (r.cause or r.state) for r in recs if not r.ok}


def _with_nodes(args: argparse.Namespace, store: Path, node_faults: list[Any]) -> tuple[Any, Any, Any]:
    """The mock rig split over ``args.nodes`` node processes, and the checkpoint that strikes the node faults."""
    from ui.nodes import node_fault_checkpoint, start_mock_nodes
    from ui.wiring import mock_config_toml

    text = mock_config_toml(args.shoot, store, trigger_backend=args.trigger)
    root = Path(args.shoot).resolve()
    cfg, nodes = start_mock_nodes(text, args.nodes, source=f"mock booth for {root} on {args.nodes} node(s)",
                                  base_dir=root, keep_cards=any(f.kind == "node-restart" for f in node_faults))
    try:
        checkpoint = node_fault_checkpoint(node_faults, nodes) if node_faults else None
    except BaseException:
        nodes.close()
        raise
    for name, url in zip(nodes.names, nodes.urls, strict=True):
        print(f"node {name}: {url}", file=sys.stderr)
    return cfg, nodes, checkpoint


def _print_nodes(shoot_dir: Path | None) -> dict[str, Any]:
    """The stored shoot's capture nodes (state at arm, clock offset), printed; ``{}`` without nodes."""
    import json

    if shoot_dir is None:
        return {}
    try:
        capture = json.loads((Path(shoot_dir) / "manifest.json").read_text(encoding="utf-8")).get("capture") or {}
    except (OSError, ValueError):
        return {}
    nodes: dict[str, Any] = capture.get("nodes") or {}
    for name, n in nodes.items():
        pos = _ranges(n.get("positions", []))
        if n.get("state") == "up":
            c = n.get("clock") or {}
            off, unc = c.get("offset_s", 0.0) * 1000, c.get("uncertainty_s", 0.0) * 1000
            print(f"  node {name}: up, clock {off:+.1f} ms (± {unc:.1f} ms) off this host's; cameras {pos}")
        else:
            print(f"  node {name}: DOWN ({n.get('error')}); its cameras {pos} are missing")
    return nodes


def _ranges(positions: list[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    out: list[str] = []
    for p in sorted(positions):
        if out and out[-1].split("-")[-1] == str(p - 1):
            out[-1] = f"{out[-1].split('-')[0]}-{p}"
        else:
            out.append(str(p))
    return ", ".join(out)
