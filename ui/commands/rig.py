"""``hairbooth rig check|status|test-trigger --config rig.toml``: the rig configuration and its devices.

Each subcommand's own text is in :data:`CHECK`, :data:`STATUS` and :data:`TEST_TRIGGER` (its ``--help``).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from recon.shoot import image_name
from rig.config import RigConfig, check_rig_config, load_rig_config
from rig.errors import RigHealthError
from ui.commands import Outcome, add_json_option

#: ``hairbooth rig --help``
RIG = """The rig configuration (TOML) and the devices it names: check the file, show each device's health,
fire the trigger. 'hairbooth rig COMMAND --help' describes each command."""

#: ``hairbooth rig check --help``
CHECK = """List every problem of a rig configuration at once, each naming its key; then every check the capture
daemon runs when it starts (the store is a folder it can create and write, of store.group; the devices'
wiring; a replay rig's recorded shoot can be read; the listen address is this machine's), and what shots need
beyond that: a readable calibration of this rig whose image names cover every camera. Opens no device; tries
the store with a throwaway folder it removes. Exit status 2 when there is any problem."""

#: ``hairbooth rig status --help``
STATUS = """Open every device of the rig and print one line each: the trigger, then the cameras in rig order
(state, battery, free shots, settings that differ from the rig's). Any failing device makes it end with one
error naming them all (exit status 2)."""

#: ``hairbooth rig test-trigger --help``
TEST_TRIGGER = """Fire one trigger channel (--channel N) or every wired one (--all) and print the spread of the
line assertions, and of the X-contact (flash-sync) feedback where the trigger has it. The cameras take pictures.

--measure-lag fires the channels --shots times, with no per-channel delays, and prints each camera's shutter
lag measured from its X-contact feedback (release line active to contact closed: median and first-to-last
spread, ms) and the per-channel delays that would make every camera expose with the slowest one;
--write-delays also writes them into the config file as [trigger.channel_delays_ms] (its other settings and
comments kept), which every trigger backend applies at the fire."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="check the rig configuration, show device health, test the trigger",
                       description=RIG, formatter_class=argparse.RawDescriptionHelpFormatter)
    rs = p.add_subparsers(dest="rig_command", metavar="COMMAND")
    rs.required = True

    c = rs.add_parser("check", help="list every problem of a rig config", description=CHECK,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("--config", type=Path, required=True, help="rig configuration (TOML)")
    add_json_option(c, "the problems (none: the rig's summary)")
    c.set_defaults(func=run_check)

    s = rs.add_parser("status", help="open every device and print its health", description=STATUS,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--config", type=Path, required=True, help="rig configuration (TOML)")
    s.add_argument("--fault", action="append", default=[], metavar="KIND:CAMERA",
                   help="inject a fault into a simulated rig (e.g. missing:37, battery-low:12); repeatable")
    add_json_option(s, "the health records")
    s.set_defaults(func=run_status)

    t = rs.add_parser("test-trigger", help="fire one channel or all channels and print the spread", description=TEST_TRIGGER,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("--config", type=Path, required=True, help="rig configuration (TOML)")
    which = t.add_mutually_exclusive_group(required=True)
    which.add_argument("--channel", type=int, help="the trigger channel to fire")
    which.add_argument("--all", action="store_true", help="fire every channel a camera is wired to")
    t.add_argument("--measure-lag", action="store_true", help="measure each camera's shutter lag from its feedback")
    t.add_argument("--shots", type=int, default=5, help="firings for --measure-lag (default 5)")
    t.add_argument("--interval", type=float, default=1.0, metavar="SECONDS",
                   help="pause between the --measure-lag firings (default 1 s: the bodies write their frames)")
    t.add_argument("--write-delays", action="store_true",
                   help="with --measure-lag: write the equalising delays into the config's trigger.channel_delays_ms")
    add_json_option(t, "the fire report (or the lag measurement)")
    t.set_defaults(func=run_test_trigger)


def start_problems(config: RigConfig) -> list[str]:
    """Every check the daemon runs when it starts (:func:`ui.wiring.daemon_problems`: the store, the devices'
    wiring), the listen address, then what a shot needs beyond that: the rig's calibration as the daemon loads
    it (:func:`capture.calibration.rig_calibration`), with an image for every camera."""
    from capture.calibration import rig_calibration
    from capture.errors import CaptureError
    from ui.commands.daemon import listen_problems
    from ui.wiring import daemon_problems

    problems = daemon_problems(config) + listen_problems(config.api.host)
    try:
        calib = rig_calibration(config)
    except CaptureError as exc:
        problems.append(f"store.calibration: {exc}")
    else:
        names = set(calib.model.names())
        missing = [f"{c.position}" for c in config.cameras if image_name(c.position, c.serial) not in names]
        if missing:
            problems.append(f"store.calibration: no image for camera position(s) {', '.join(missing[:12])}"
                            + (f" and {len(missing) - 12} more" if len(missing) > 12 else "")
                            + " (names must be posNN_SERIAL.jpg)")
    return problems


def run_check(args: argparse.Namespace) -> Outcome:
    from ui.cli import EXIT_USER_ERROR

    problems = check_rig_config(args.config)
    if not problems:
        problems = start_problems(load_rig_config(args.config))
    if problems:
        data = {"config": str(args.config), "ok": False, "problems": problems}
        if args.json:
            return Outcome(data, EXIT_USER_ERROR, error=f"{args.config}: {len(problems)} problem(s) (listed in the JSON)")
        print(f"{args.config}: {len(problems)} problem(s):")
        for p in problems:
            print(f"  {p}")
        return Outcome(data, EXIT_USER_ERROR)
    cfg = load_rig_config(args.config)
    trig = f"{cfg.trigger.backend}{' (simulated)' if cfg.trigger.simulated else ''}"
    print(f"{args.config}: ok: rig {cfg.rig_id}, {len(cfg.cameras)} cameras on {len(cfg.buses())} bus(es), "
          f"trigger {trig}, cameras {cfg.camera_backend.backend}")
    return Outcome({"config": str(args.config), "ok": True, "problems": [], "rig_id": cfg.rig_id,
                    "cameras": len(cfg.cameras), "buses": len(cfg.buses()), "trigger": cfg.trigger.backend,
                    "trigger_simulated": cfg.trigger.simulated, "camera_backend": cfg.camera_backend.backend})


def run_status(args: argparse.Namespace) -> Outcome:
    from ui.wiring import build_devices

    cfg = load_rig_config(args.config)
    devices = build_devices(cfg, faults=args.fault)
    try:
        records = devices.open()
    finally:
        devices.close()
    if not args.json:
        for r in records:
            d = r.details
            extra = []
            if d.get("battery_pct") is not None:
                extra.append(f"battery {d['battery_pct']} %")
            if d.get("free_shots") is not None:
                extra.append(f"{d['free_shots']} free shots")
            if d.get("settings_differences"):
                extra.append("settings differ: " + ", ".join(f"{k} {v[1]} (rig {v[0]})" for k, v in
                                                                d["settings_differences"].items()))
            cause = f": {r.cause}" if r.cause else ""
            print(f"{'ok  ' if r.ok else 'FAIL'} {r.device} [{r.state}]{cause}" + (f"  ({'; '.join(extra)})" if extra else ""))
    failures = {r.device: (r.cause or r.state) for r in records if not r.ok}
    data = {"ok": not failures, "devices": [r.to_json() for r in records]}
    if failures and args.json:  # the records say what failed; the one-line error names the devices
        from ui.cli import EXIT_USER_ERROR

        return Outcome(data, EXIT_USER_ERROR, error=str(RigHealthError(failures)))
    if failures:
        raise RigHealthError(failures)
    return Outcome(data)


def run_test_trigger(args: argparse.Namespace) -> Outcome:
    from capture.daemon import UnknownChannel
    from capture.errors import CaptureError
    from ui.wiring import build_devices

    if args.write_delays and not args.measure_lag:
        raise CaptureError("--write-delays needs --measure-lag")
    if args.measure_lag and not 1 <= args.shots <= 1000:
        raise CaptureError(f"--shots must be in [1, 1000], got {args.shots}")
    if not 0 <= args.interval <= 60:
        raise CaptureError(f"--interval must be in [0, 60] seconds, got {args.interval:g}")
    cfg = load_rig_config(args.config)
    devices = build_devices(cfg)
    try:
        devices.trigger.open()
        wired = devices.channels
        if args.channel is not None and args.channel not in wired:
            raise UnknownChannel(f"no camera is wired to trigger channel {args.channel}")
        chans = sorted(wired) if args.all else [args.channel]
        if args.measure_lag:
            return _measure_lag(args, cfg, devices, chans)
        report = devices.fire(chans)
    finally:
        devices.close()
    out = {"channels": list(report.channels), "spread_ms": report.spread_ms, "feedback_spread_ms": report.feedback_spread_ms}
    if args.json:
        return Outcome(out)
    fb = "" if report.feedback_spread_ms is None else f", flash feedback spread {report.feedback_spread_ms:.3f} ms"
    print(f"fired {len(report.channels)} channel(s) on {devices.trigger_label}: line spread {report.spread_ms:.3f} ms{fb}")
    return Outcome(out)


def _measure_lag(args: argparse.Namespace, cfg: RigConfig, devices: object, chans: list[int]) -> Outcome:
    """``--measure-lag`` (and ``--write-delays``): the lag table, then the delays written into the config."""
    from capture.lag import measure_lags
    from rig.config.writing import write_channel_delays

    fire = devices.fire  # type: ignore[attr-defined]
    report = measure_lags(lambda c, d: fire(c, delays_ms=d), chans, shots=args.shots, interval_s=args.interval)
    delays = report.delays_ms
    wired = cfg.trigger_channels()
    data = report.to_json()
    if args.write_delays:
        write_channel_delays(args.config, delays)
        data["written"] = str(args.config)
    if args.json:
        return Outcome(data)
    print(f"shutter lag over {report.shots} firing(s), from X-contact feedback (ms):")
    print("  channel  camera                    median   spread  missing  delay")
    for c, lag in report.channels.items():
        name = " + ".join(f"{e.position} ({e.serial})" for e in wired.get(c, ())) or "-"
        med = "-" if lag.median_ms is None else f"{lag.median_ms:8.2f}"
        spr = "-" if lag.spread_ms is None else f"{lag.spread_ms:8.2f}"
        dly = "-" if c not in delays else f"{delays[c]:6.1f}"
        print(f"  {c:7d}  {name:24s} {med:>8s} {spr:>8s} {lag.missing:8d} {dly:>6s}")
    if report.firing_spreads_ms:
        print(f"exposure spread per firing without delays: median {statistics.median(report.firing_spreads_ms):.2f} ms, "
              f"max {max(report.firing_spreads_ms):.2f} ms")
    if args.write_delays:
        print(f"wrote trigger.channel_delays_ms for {len(delays)} channel(s) into {args.config}")
    return Outcome(data)
