"""Benchmark: 2D orientation maps of a 66-view shoot (target <= 30 s on 2 cores) and their accuracy per style.

1. Speed: a 66-view 864x1296 'wavy' shoot (rendered once, cached like :mod:`bench_segment`'s shoots) is
   segmented automatically (with plates; that time is printed too), then its orientation maps are computed
   on ``--workers`` threads with those masks, and again with the ground-truth masks. Prints the times, s/view
   and the ratio to the 30 s target.
2. Accuracy: median angular error vs the ground-truth orientation on hair pixels with high confidence
   (per view, the top 50 % by confidence among the true-mask pixels that have a truth angle), pooled over
   views, for the 66-view shoot and every style's small shoot; also the median over all those pixels and
   the worst view. Each style is marked against the 10° target, and a last line sums up both targets
   (the 66-view time with automatic masks, the worst style's confident-half median). Figures only, no
   assertions.

    .venv/bin/python benchmarks/bench_orient2d.py [--cameras 66] [--styles ...] [--style-cameras 6] [--shoots DIR]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from bench_segment import STYLES, default_cache, ensure_shoot

from recon.orient2d import OrientationMap, OrientConfig, angular_difference, orientation_maps
from recon.segment import segment_hairs
from recon.shoot import Shoot

TARGET_S = 30.0
TARGET_DEG = 10.0


def errors(shoot: Shoot, maps: list[OrientationMap]) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Errors (deg) of the confident half and of all truth-hair pixels, pooled; and each view's confident median."""
    top, every, per_view = [], [], []
    for cam, omap in zip(shoot.cameras, maps, strict=True):
        angle, valid = shoot.read_orientation(cam)
        sel = shoot.read_mask(cam) & valid & (omap.confidence > 0)
        if not sel.any():
            continue
        conf = omap.confidence[sel]
        err = np.degrees(angular_difference(omap.angle[sel], angle[sel]))
        hi = err[conf >= np.median(conf)]
        top.append(hi)
        every.append(err)
        per_view.append(float(np.median(hi)))
    return np.concatenate(top), np.concatenate(every), per_view


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=66, help="views of the speed shoot")
    ap.add_argument("--styles", default=",".join(STYLES), help="styles for the accuracy table ('' for none)")
    ap.add_argument("--style-cameras", type=int, default=6)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--shoots", type=Path, default=None, help="shoot cache folder")
    args = ap.parse_args()
    cache = args.shoots or default_cache()
    cache.mkdir(parents=True, exist_ok=True)

    shoot = ensure_shoot(cache, "wavy", cameras=args.cameras, seed=0)
    images = [shoot.read_image(c) for c in shoot.cameras]
    plates = [shoot.read_plate(c) for c in shoot.cameras]
    truths = [shoot.read_mask(c) for c in shoot.cameras]
    n = len(images)
    h, w = images[0].shape[:2]
    print(f"orientation config: {OrientConfig()}")
    print(f"speed shoot: {n} views of {w}x{h}, 'wavy' 30k strands, {args.workers} threads")

    t, c = time.perf_counter(), time.process_time()
    auto = segment_hairs(images, plates, workers=args.workers)
    t_seg, cpu = time.perf_counter() - t, time.process_time() - c
    print(f"  segmentation (with plates): {t_seg:.1f} s ({t_seg / n:.2f} s/view), CPU time {cpu:.1f} s")
    times = {}
    for label, masks in (("automatic masks", auto), ("ground-truth masks", truths)):
        t, c = time.perf_counter(), time.process_time()
        maps = orientation_maps(images, masks, workers=args.workers)
        dt, cpu = time.perf_counter() - t, time.process_time() - c
        times[label] = dt
        box = np.mean([float(m.any(axis=1).sum() * m.any(axis=0).sum()) for m in masks]) / 1e6
        print(
            f"  orientation maps, {label}: {dt:.1f} s ({dt / n:.3f} s/view, mean mask box {box:.2f} Mpx)  "
            f"ratio to the {TARGET_S:.0f} s target: {dt / TARGET_S:.2f}"
        )
        print(
            f"    CPU time {cpu:.1f} s: {cpu / args.workers:.1f} s on {args.workers} otherwise idle cores "
            f"(ratio {cpu / args.workers / TARGET_S:.2f}); load average now {os.getloadavg()[0]:.1f}"
        )
        top, every, per_view = errors(shoot, maps)
        print(
            f"    accuracy: median error {np.median(top):.2f} deg on the confident half, {np.median(every):.2f} deg on all "
            f"truth hair, worst view {max(per_view):.2f} deg"
        )

    medians: dict[str, float] = {}
    if args.styles:
        print(f"accuracy per style ({args.style_cameras} views, seed {args.seed}, ground-truth masks):")
        for style in args.styles.split(","):
            s = ensure_shoot(cache, style, cameras=args.style_cameras, seed=args.seed)
            maps = orientation_maps(
                [s.read_image(c) for c in s.cameras], [s.read_mask(c) for c in s.cameras], workers=args.workers
            )
            top, every, per_view = errors(s, maps)
            medians[style] = float(np.median(top))
            verdict = "meets" if medians[style] <= TARGET_DEG else "MISSES"
            print(
                f"  {style:15s} confident half {medians[style]:5.2f} deg ({verdict} {TARGET_DEG:.0f})  "
                f"all {np.median(every):5.2f} deg  views {' '.join(f'{v:.1f}' for v in per_view)}"
            )
    dt = times["automatic masks"]
    line = f"summary: {n} views in {dt:.1f} s ({'meets' if dt <= TARGET_S else 'MISSES'} {TARGET_S:.0f} s)"
    if medians:
        worst = max(medians, key=medians.__getitem__)
        line += (
            f"; worst style {worst} {medians[worst]:.2f} deg "
            f"({'meets' if medians[worst] <= TARGET_DEG else 'MISSES'} {TARGET_DEG:.0f} deg on every style)"
        )
    print(line)


if __name__ == "__main__":
    main()
