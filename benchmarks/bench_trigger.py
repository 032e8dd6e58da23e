"""Benchmark: fan-out spread of one 66-channel fire through the gpiod adapter on the fake chip.

The spread is first to last release line set, as the simulated chip recorded it (one time per ``set_values``
call, as the kernel applies a request's values in one ioctl). 66 cameras have 132 focus + release lines;
the kernel caps a request at 64 lines, so the 66 release lines span two requests and a release edge is two
back-to-back ``set_values`` calls: the spread is the gap between them (Python and fake-chip overhead), which
a real chip's ioctl only shortens. Target: <= 1 ms. Prints figures only (no assertions on time).

    .venv/bin/python benchmarks/bench_trigger.py [--reps 300] [--cameras 66] [--pulse-ms 1] [--no-focus]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hwmocks.devices.fake_gpiod import FakeGpiod
from rig.config import GpiodConfig
from rig.triggers.gpio import GpiodTrigger

TARGET_MS = 1.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=300, help="fires to time")
    ap.add_argument("--cameras", type=int, default=66)
    ap.add_argument("--pulse-ms", type=float, default=1.0, help="release pulse length, ms")
    ap.add_argument("--no-focus", action="store_true", help="release lines only (66 lines: still two requests)")
    args = ap.parse_args()
    n = args.cameras
    cfg = GpiodConfig(
        chip="/dev/gpiochip0",
        release_lines={c: 2 * c for c in range(n)},
        focus_lines={} if args.no_focus else {c: 2 * c + 1 for c in range(n)},
    )
    fake = FakeGpiod.for_config(cfg)
    release = set(cfg.release_lines.values())
    trig = GpiodTrigger(cfg, gpiod_module=fake)
    trig.open()
    print(f"{n} channels, {len(cfg.release_lines) + len(cfg.focus_lines)} lines in {trig.health().details['requests']} "
          f"request(s), pulse {args.pulse_ms:g} ms, {args.reps} fires; host load {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs (preemption between the two set_values calls shows up in the tail)")
    trig.fire(range(n), pulse_ms=args.pulse_ms)  # warm-up
    chip_ms, report_ms = [], []
    t0 = time.perf_counter()
    for _ in range(args.reps):
        k = len(fake.changes)
        report = trig.fire(range(n), pulse_ms=args.pulse_ms)
        on = [x.timestamp_ns for x in fake.changes[k:] if x.active and x.offset in release]
        chip_ms.append((max(on) - min(on)) / 1e6)
        report_ms.append(report.spread_ms)
        del fake.changes[:]  # keep the record short over many reps
    wall = time.perf_counter() - t0
    trig.close()
    chip = np.asarray(chip_ms)
    rep = np.asarray(report_ms)
    med, p99 = float(np.median(chip)), float(np.percentile(chip, 99))
    print(f"fan-out spread on the chip: median {med * 1e3:.1f} us, p99 {p99 * 1e3:.1f} us, max {chip.max() * 1e3:.1f} us")
    print(f"adapter-reported spread (call midpoints): median {np.median(rep) * 1e3:.1f} us, p99 "
          f"{np.percentile(rep, 99) * 1e3:.1f} us")
    print(f"{wall / args.reps * 1e3:.2f} ms per fire (pulse included)")
    print(f"ratio to the {TARGET_MS:g} ms target: median {med / TARGET_MS:.3f}, p99 {p99 / TARGET_MS:.3f} "
          f"({'met' if p99 <= TARGET_MS else 'NOT met'} at p99)")


if __name__ == "__main__":
    main()
