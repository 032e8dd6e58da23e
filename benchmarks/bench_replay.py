"""Benchmark: one 66-camera replay shot through a WorkerPool — trigger, wait for every frame, download all.

The replay rig's bus model says how long emptying the cards must take: the busiest bus moves its bytes at
``bus_mb_per_s``, so the shot cannot finish before ``max(lag) + max_bus(bytes / bandwidth)``. The benchmark
prints the measured time, that bound and their ratio (1.0 = the simulation adds no overhead of its own), and
the per-bus peak concurrency. Run: .venv/bin/python benchmarks/bench_replay.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from hwmocks.devices.replay import MB, ReplayRig
from recon.shoot import ShootWriter
from rig.cameras.worker import WorkerPool

N_CAMERAS = 66
N_BUSES = 4
BUS_MB_PER_S = 18.0


def synthetic_jpeg(seed: int) -> bytes:
    """An 864×1296 JPEG with smooth structure and sensor-like noise (~ the size of the virtual rig's images)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:1296, 0:864].astype(np.float32)
    base = 128 + 60 * np.sin(x / (40 + seed % 7)) * np.cos(y / 55)
    img = np.clip(base[..., None] + rng.normal(0, 6, (1296, 864, 3)), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 92])
    assert ok
    return buf.tobytes()


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "shoot"
        writer = ShootWriter(root, shoot_id="bench", rig_id="bench", calibration_ref="none")
        entries = []
        for pos in range(1, N_CAMERAS + 1):
            serial = f"SN{pos:06X}"
            writer.add_image(position=pos, serial=serial, data=synthetic_jpeg(pos))
            entries.append((serial, pos, f"usb{pos % N_BUSES}", pos - 1))
        writer.finish()
        rig = ReplayRig(root, entries, bus_mb_per_s=BUS_MB_PER_S)
        sizes = {c.serial: len(c.image or b"") for c in rig}
        per_bus: dict[str, int] = {}
        for c in rig:
            per_bus[c.bus] = per_bus.get(c.bus, 0) + sizes[c.serial]
        with WorkerPool(rig.cameras, keepalive_s=60) as pool:
            assert pool.open(10) == {}
            WorkerPool.gather(pool.call("arm"), 10)
            waits = pool.call("wait_frame", 5.0)
            t0 = time.monotonic()
            rig.on_release(tuple(range(N_CAMERAS)), round(t0 * 1e9))
            downloads = {s: pool[s].download(f.result(5.0)) for s, f in waits.items()}
            failures = WorkerPool.gather(downloads, 30.0)
            elapsed = time.monotonic() - t0
            assert not failures, failures
            lags = [f.result().ref.capture_time - rig.to_epoch(t0) for f in downloads.values()]
        # a bus cannot start before its first frame lands, and the last frame still has to cross its bus
        busiest = max(b / (BUS_MB_PER_S * MB) for b in per_bus.values())
        bound = max(min(lags) + busiest, max(lags) + max(sizes.values()) / (BUS_MB_PER_S * MB))
        mean_mb = np.mean(list(sizes.values())) / MB
        print(f"{N_CAMERAS} cameras, {N_BUSES} buses at {BUS_MB_PER_S:g} MB/s, frames {mean_mb:.2f} MB on average "
              f"({sum(sizes.values()) / MB:.1f} MB in all)")
        print(f"trigger -> all frames downloaded: {elapsed:.3f} s; bus-model bound {bound:.3f} s; "
              f"ratio {elapsed / bound:.2f}")
        peaks = ", ".join(f"{n}: {b.peak_concurrency}" for n, b in sorted(rig.buses.items()))
        print(f"peak concurrent transfers per bus: {peaks}")


if __name__ == "__main__":
    main()
