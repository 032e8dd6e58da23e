"""Benchmark: the capture daemon on the mock rig (issue 7 target: stored and verified <= 5 s after the last transfer).

(1) One 66-camera shot replayed at full size (864x1296 JPEGs) through the whole daemon: the real gpiod
trigger adapter over the fake chip, replay cameras with simulated shutter lag (97 +- 7 ms) and per-bus
transfer (18 MB/s per bus, 6 buses, 2 downloads at a time per bus), one worker thread per camera, the
journal, verification (sizes, SHA-256, JPEG structure, capture-time spread), the calibration and the
manifest, ``load_shoot`` and the commit rename. Prints the time from the last simulated transfer to the
committed shoot and its ratio to the 5 s target, and the stages.

(2) ``--shots`` consecutive shots (default 100, smaller 432x648 images so the run stays short; each stored
shoot is deleted after it is stored; frames are deleted from the cards as a booth does) with memory: Python
allocated blocks and RSS after the warm-up and at the end, and tracemalloc growth split by who allocated
(the daemon vs the simulators, which log every line change by design), measured over ``--traced`` shots once
everything the daemon retains was allocated under tracing (tracemalloc slows every allocation, so it is not
on for all 100); threads and open file descriptors while running and after the daemon stops, when they
must be back to where they started. Prints figures only.

(3) ``--real-sizes``: instead, one shot at a real booth's sizes: every body writes its full 18 MP frame (4 × the
864x1296 working size, 3456x5184, a 6-9 MB JPEG with sensor-like grain; ``--raw`` adds its RAW, a DNG) over 6 USB
2.0 buses of ``--bus-mb-s`` (30) MB/s shared by their cameras' transfers. Prints the MB per bus, how long the buses
were busy against the bus limit (a bus's bytes at its rate: no schedule can move them faster), and the time from
the last transfer to the committed shoot against the 5 s target.

    .venv/bin/python benchmarks/bench_capture.py [--cameras 66] [--shots 100]
    PYTHONPATH=. .venv/bin/python benchmarks/bench_capture.py --real-sizes [--raw] [--bus-mb-s 30] [--nodes 3]

(4) ``--real-sizes --nodes N``: then the same shot with the cameras over N ``hairbooth node`` processes on the
loopback (the bodies' buses split between them), the frames streamed to the daemon over HTTP.
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import os
import shutil
import sys
import tempfile
import threading
import time
import tracemalloc
from pathlib import Path

import cv2
import numpy as np

from recon.colmap_model import Camera, ColmapModel
from recon.shoot import ShootWriter
from studio.rig import IMAGE_HEIGHT, IMAGE_WIDTH, make_rig
from ui.wiring import build_daemon, mock_config

TARGET_S = 5.0


def recorded_shoot(root: Path, n: int, scale: int = 1) -> Path:
    """A recorded shoot of ``n`` cameras of the virtual rig with photo-like JPEGs (smooth shading + noise)."""
    rig = make_rig(seed=0, n_cameras=n)
    w_px, h_px = IMAGE_WIDTH // scale, IMAGE_HEIGHT // scale
    model = rig.colmap_model()
    if scale != 1:
        model = ColmapModel({i: Camera(c.camera_id, c.model, w_px, h_px, c.params / scale) for i, c in model.cameras.items()},
                            model.images)
    w = ShootWriter(root, shoot_id="bench", rig_id=rig.rig_id, calibration_ref="bench",
                    trigger_time=dt.datetime(2026, 1, 1, tzinfo=dt.UTC))
    w.write_calibration(model)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:h_px, 0:w_px]
    for c in rig.cameras:
        base = 90 + 60 * np.sin(xx / (40 + c.position) + yy / 97.0)
        img = np.clip(base[..., None] + rng.normal(0, 6, (h_px, w_px, 3)), 0, 255).astype(np.uint8)
        _, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        w.add_image(position=c.position, serial=c.serial, data=buf.tobytes())
    w.finish()
    return root


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def n_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def one_shot(tmp: Path, n: int) -> None:
    shoot = recorded_shoot(tmp / "rec66", n)
    mb = sum(p.stat().st_size for p in (shoot / "images").iterdir()) / 1e6
    cfg = mock_config(shoot, tmp / "store66")
    d = build_daemon(cfg, pipeline=lambda p, pr, **k: {})
    d.start()
    try:
        d.shoot_and_wait(120)  # warm-up (imports, first allocations)
        r = d.shoot_and_wait(120)
    finally:
        d.stop()
    t = r.timings_s
    print(f"(1) one {n}-camera shot, {mb:.1f} MB of JPEGs over {len(cfg.buses())} buses: {r.state.value} "
          f"({len(r.missing)} missing)")
    print(f"    arm {t['settings_s'] + t['arm_s']:.3f} s, fire {t['fire_s']:.3f} s, collect {t['collect_s']:.3f} s, "
          f"verify {t['verify_s']:.3f} s, store {t['store_s']:.3f} s, total {t['total_s']:.3f} s")
    lag = t["last_transfer_to_stored_s"]
    print(f"    last simulated transfer -> stored and verified: {lag:.3f} s (target <= {TARGET_S:g} s, "
          f"ratio {lag / TARGET_S:.3f})")


def real_sizes(tmp: Path, n: int, *, raw: bool, bus_mb_s: float) -> None:
    from rig.cameras.base import CameraSettings

    shoot = recorded_shoot(tmp / "rec-real", n)
    cfg = mock_config(shoot, tmp / "store-real")
    cams = cfg.camera_backend
    settings = CameraSettings(**{**cams.settings.to_json(), "image_format": "raw+jpeg" if raw else "jpeg"})
    cams = cams.model_copy(update={"settings": settings, "replay": cams.replay.model_copy(
        update={"frame_scale": 4, "bus_mb_per_s": bus_mb_s})})
    cfg = cfg.model_copy(update={"camera_backend": cams, "timeouts": cfg.timeouts.model_copy(
        update={"frame_s": 120.0, "download_s": 120.0, "shot_s": 300.0})})  # a bus serves its bodies in turn
    t0 = time.perf_counter()
    d = build_daemon(cfg, pipeline=lambda p, pr, **k: {})  # the bodies' full-size frames are made here
    made_s = time.perf_counter() - t0
    rig = next(iter(d.devices.cameras.values())).rig  # type: ignore[attr-defined]
    d.start()
    try:
        if raw:  # the bodies are set to RAW (each makes its RAW frame then) before the shots, as a technician does
            d.devices.apply_settings(timeout_s=600)
        d.shoot_and_wait(300)  # warm-up (imports, first allocations)
        base = {b: (bus.bytes_total, bus.last_end) for b, bus in rig.buses.items()}
        for bus in rig.buses.values():
            bus.first_start = None
        r = d.shoot_and_wait(300)
    finally:
        d.stop()
    t = r.timings_s
    per_bus = {b: bus.bytes_total - base[b][0] for b, bus in rig.buses.items()}
    total = sum(per_bus.values())
    busy = max(bus.last_end - bus.first_start for bus in rig.buses.values()
               if bus.first_start is not None and bus.last_end is not None)
    limit = max(per_bus.values()) / (bus_mb_s * 1e6)
    sizes = sorted(len(c.image or b"") for c in rig.cameras)
    what = "JPEG + DNG RAW" if raw else "JPEG"
    print(f"(3) one {n}-camera shot at real sizes ({what}; 3456x5184 JPEGs {sizes[0] / 1e6:.1f}-{sizes[-1] / 1e6:.1f} MB, "
          f"made in {made_s:.0f} s) over {len(per_bus)} buses of {bus_mb_s:g} MB/s: {r.state.value} "
          f"({len(r.missing)} missing)")
    print(f"    {total / 1e6:.0f} MB moved, {min(per_bus.values()) / 1e6:.0f}-{max(per_bus.values()) / 1e6:.0f} MB per bus")
    print(f"    transfers: buses busy {busy:.2f} s against the bus limit {limit:.2f} s (the fullest bus's bytes at "
          f"{bus_mb_s:g} MB/s; ratio {busy / limit:.3f})")
    print(f"    arm {t['settings_s'] + t['arm_s']:.3f} s, fire {t['fire_s']:.3f} s, collect {t['collect_s']:.3f} s, "
          f"verify {t['verify_s']:.3f} s, store {t['store_s']:.3f} s, total {t['total_s']:.3f} s")
    lag = t["last_transfer_to_stored_s"]
    print(f"    last transfer -> stored and verified: {lag:.3f} s (target <= {TARGET_S:g} s, ratio {lag / TARGET_S:.3f})")


def real_sizes_nodes(tmp: Path, n: int, nodes: int, *, bus_mb_s: float) -> None:
    """(4) The shot of (3) with the cameras split over ``nodes`` capture-node processes on the loopback
    (``hairbooth node``, as ``replay --nodes``): each node's bodies on its own USB buses (the same 6 buses in all,
    contiguous blocks), frames spooled on the node and streamed to the daemon over HTTP with their SHA-256."""
    import re

    from ui.nodes import start_mock_nodes
    from ui.wiring import mock_config_toml

    shoot = tmp / "rec-real"
    if not shoot.is_dir():
        recorded_shoot(shoot, n)
    text = mock_config_toml(shoot, tmp / "store-nodes")
    text = re.sub(r"^bus_mb_per_s = .*$", f"bus_mb_per_s = {bus_mb_s}\nframe_scale = 4", text, count=1, flags=re.M)
    for key, value in (("frame_s", 120.0), ("download_s", 120.0), ("shot_s", 300.0)):
        text = re.sub(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.M)
    t0 = time.perf_counter()
    cfg, mock = start_mock_nodes(text, nodes, source="bench", base_dir=shoot)  # the nodes make the full-size frames
    made_s = time.perf_counter() - t0
    try:
        d = build_daemon(cfg, pipeline=lambda p, pr, **k: {})
        clients = d.devices.node_clients()
        d.start()
        try:
            d.shoot_and_wait(300)  # warm-up
            before = {k: c.call("x", "GET", "/v1/mock/buses", params={"reset": "true"}) for k, c in clients.items()}
            r = d.shoot_and_wait(300)
            after = {k: c.call("x", "GET", "/v1/mock/buses") for k, c in clients.items()}
            stats = {k: c.stats() for k, c in clients.items()}
        finally:
            d.stop()
    finally:
        mock.close()
    t = r.timings_s
    per_bus = {f"{k}/{b}": v["bytes"] - before[k][b]["bytes"] for k in after for b, v in after[k].items()}
    busy = max(v["last_end"] - v["first_start"] for k in after for v in after[k].values()
               if v["first_start"] is not None and v["last_end"] is not None)
    limit = max(per_bus.values()) / (bus_mb_s * 1e6)
    total = sum(per_bus.values())
    collect = t["collect_s"]
    print(f"(4) the same {n}-camera shot over {nodes} capture nodes (made in {made_s:.0f} s): {r.state.value} "
          f"({len(r.missing)} missing, {r.status})")
    print(f"    {total / 1e6:.0f} MB moved over {len(per_bus)} buses, {min(per_bus.values()) / 1e6:.0f}-"
          f"{max(per_bus.values()) / 1e6:.0f} MB per bus; bus limit {limit:.2f} s (the fullest bus at {bus_mb_s:g} MB/s)")
    print(f"    transfers: buses busy {busy:.2f} s against the bus limit {limit:.2f} s (ratio {busy / limit:.3f}); collect "
          f"(frames off the cards on the nodes, streamed to the daemon, written) {collect:.2f} s (ratio {collect / limit:.3f})")
    for k, st in stats.items():
        print(f"    {k}: {st['frames']} frames, {st['mb']:.0f} MB, mean {st['mean_mb_s']} MB/s a frame over HTTP, "
              f"clock {st['clock']['offset_s'] * 1000 if st['clock'] else float('nan'):+.2f} ms")
    print(f"    arm {t['settings_s'] + t['arm_s']:.3f} s, fire {t['fire_s']:.3f} s, collect {t['collect_s']:.3f} s, "
          f"verify {t['verify_s']:.3f} s, store {t['store_s']:.3f} s, total {t['total_s']:.3f} s")
    lag = t["last_transfer_to_stored_s"]
    print(f"    last transfer -> stored and verified: {lag:.3f} s (target <= {TARGET_S:g} s, ratio {lag / TARGET_S:.3f})")


def _growth_by_area(before: tracemalloc.Snapshot, after: tracemalloc.Snapshot) -> dict[str, float]:
    """Traced bytes gained between two snapshots, by who allocated them: the simulators (``hwmocks``: they
    keep a log of every line change, by design), the daemon (``capture``, ``rig``, ``recon``, ``ui``), other."""
    out = {"daemon": 0.0, "simulators": 0.0, "other": 0.0}
    root = str(Path(__file__).resolve().parents[1])
    for st in after.compare_to(before, "traceback"):
        files = [f.filename for f in st.traceback]
        ours = [f[len(root) + 1:].split("/")[0] for f in files if f.startswith(root)]
        area = "simulators" if "hwmocks" in ours else ("daemon" if ours else "other")
        out[area] += st.size_diff
    return out


def many_shots(tmp: Path, n: int, shots: int, traced: int, warmup: int) -> None:
    from capture.daemon import Daemon
    from capture.events import EventBus
    from capture.queue import PipelineQueue
    from capture.store import ShootStore
    from ui.wiring import build_devices

    shoot = recorded_shoot(tmp / "rec-small", n, scale=2)
    cfg = mock_config(shoot, tmp / "store-many")
    # as a booth runs: frames are deleted from the cards once stored (else the simulated cards grow)
    cfg = cfg.model_copy(update={"camera_backend": cfg.camera_backend.model_copy(update={"delete_after_download": True})})
    threads0, fds0 = threading.active_count(), n_fds()
    store = ShootStore(cfg.store_dir)
    events = EventBus(history=200)  # fills within 3 shots
    d = Daemon(cfg, build_devices(cfg), store, PipelineQueue(store.queue_path, lambda p, pr, **k: {}, events=events), events)
    d.start()
    samples: dict[int, tuple[float, int, int, int]] = {}
    snaps: dict[int, tracemalloc.Snapshot] = {}
    states: dict[str, int] = {}
    # tracing starts at the warm-up; the first sample waits until every retained object (event history,
    # the 16 recent results) was allocated under tracing, or replacing untraced ones would look like growth
    t_on, s_a, s_b = warmup, warmup + 17, min(shots, warmup + 17 + traced)
    t0 = time.perf_counter()
    try:
        for i in range(1, shots + 1):
            if i == t_on + 1:
                tracemalloc.start(4)
            r = d.shoot_and_wait(120)
            states[r.state.value] = states.get(r.state.value, 0) + 1
            if r.shoot_dir is not None:
                d.queue.wait_idle(10)
                shutil.rmtree(r.shoot_dir.parent if r.shoot_dir.name == "shoot" else r.shoot_dir)
            if i in (s_a, s_b, shots):
                gc.collect()
                samples[i] = (rss_mb(), sys.getallocatedblocks(), threading.active_count(), n_fds())
                if tracemalloc.is_tracing():
                    snaps[i] = tracemalloc.take_snapshot()
            if i == s_b:
                tracemalloc.stop()
    finally:
        elapsed = time.perf_counter() - t0
        d.stop()
    gc.collect()
    threads1, fds1 = threading.active_count(), n_fds()
    a, z = samples[s_a], samples[shots]
    g = _growth_by_area(snaps[s_a], snaps[s_b])
    k = max(1, s_b - s_a)
    print(f"(2) {shots} consecutive {n}-camera shots in {elapsed:.1f} s ({elapsed / shots:.2f} s each; shots "
          f"{t_on + 1}-{s_b} under tracemalloc): {states}")
    print(f"    traced growth over shots {s_a + 1}-{s_b}: daemon {g['daemon'] / 1e3 / k:+.2f} kB/shot, simulators "
          f"{g['simulators'] / 1e3 / k:+.2f} kB/shot (their line-change log), other {g['other'] / 1e3 / k:+.2f} kB/shot")
    print(f"    Python allocated blocks: {a[1]} after {s_a} shots, {z[1]} after {shots} "
          f"({(z[1] - a[1]) / max(1, shots - s_a):+.1f} per shot)")
    print(f"    RSS: {a[0]:.0f} MB after {s_a} shots, {z[0]:.0f} MB after {shots} (growth {z[0] - a[0]:+.0f} MB)")
    print(f"    threads while running: {a[2]} after {s_a} shots, {z[2]} after {shots}; file descriptors: {a[3]} -> {z[3]}")
    print(f"    after stop: threads {threads0} -> {threads1}, file descriptors {fds0} -> {fds1} "
          f"({'no leak' if (threads1, fds1) == (threads0, fds0) else 'LEAK'})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=66)
    ap.add_argument("--shots", type=int, default=100)
    ap.add_argument("--traced", type=int, default=10, help="shots between the two tracemalloc samples (slow)")
    ap.add_argument("--warmup", type=int, default=20,
                    help="shots before tracemalloc starts (past the start-up transients: recent-results cache)")
    ap.add_argument("--real-sizes", action="store_true", help="one shot of full-size frames over USB 2.0 buses (3)")
    ap.add_argument("--raw", action="store_true", help="with --real-sizes: raw+jpeg (each body adds its RAW)")
    ap.add_argument("--bus-mb-s", type=float, default=30.0, help="with --real-sizes: USB bus bandwidth, MB/s")
    ap.add_argument("--nodes", type=int, default=0,
                    help="with --real-sizes: then the same shot over N capture-node processes (4)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-capture-"))
    try:
        if args.real_sizes:
            real_sizes(tmp, args.cameras, raw=args.raw, bus_mb_s=args.bus_mb_s)
            if args.nodes:
                real_sizes_nodes(tmp, args.cameras, args.nodes, bus_mb_s=args.bus_mb_s)
            return
        one_shot(tmp, args.cameras)
        many_shots(tmp, args.cameras, max(args.warmup + 18 + args.traced, args.shots), max(1, args.traced),
                   max(1, args.warmup))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
