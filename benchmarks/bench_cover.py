"""Benchmark: grow cover strands through a 300k-point synthetic hair cloud.

The cloud samples points and tangents (with a little noise) along ~20k smooth random hair-like curves
that hang from a sphere of radius 95 mm (the head), plus an optional share of scattered outliers with
random orientations. Prints figures only (no assertions on time).

    .venv/bin/python benchmarks/bench_cover.py [--points 300000] [--curves 20000] [--outliers 0.3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hairfit.cloud import OrientedCloud
from hairfit.cover import CoverConfig, grow_cover_strands
from hairfit.strands import StrandSet


def hair_curves(n: int, rng: np.random.Generator, *, head_radius: float = 95.0, ds: float = 1.0) -> StrandSet:
    """``n`` smooth hair-like curves (mm): roots on the upper head sphere, flowing down and outward."""
    u = rng.normal(size=(n, 3))
    u[:, 1] = np.abs(u[:, 1]) + 0.2
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    length = rng.uniform(40.0, 140.0, n)
    m = int(np.ceil(length.max() / ds)) + 1
    p = np.empty((m, n, 3))
    p[0] = u * head_radius
    gravity = np.array([0.0, -1.0, 0.0])
    d = u + 0.8 * (gravity - (gravity @ u.T)[:, None] * u)  # leave the scalp, then fall
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    wave = rng.normal(size=(n, 3)) * 0.15
    freq = 2 * np.pi / rng.uniform(40.0, 120.0, n)
    for i in range(1, m):
        r = np.linalg.norm(p[i - 1], axis=1, keepdims=True)
        out = p[i - 1] / r
        push = np.clip((head_radius + 8.0 - r) / 8.0, 0.0, None) * out  # stay outside the head
        d = d + 0.05 * gravity + 0.08 * push + wave * np.sin(freq * i * ds)[:, None] * 0.1
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p[i] = p[i - 1] + ds * d
    counts = np.maximum(2, (length / ds).astype(np.int64) + 1)
    keep = np.arange(m)[:, None] < counts[None, :]
    pts = np.transpose(p, (1, 0, 2))[keep.T]
    return StrandSet.from_counts(pts, counts)


def sample_cloud(
    curves: StrandSet, n_points: int, rng: np.random.Generator, *, pos_noise: float = 0.2, angle_noise: float = 0.05
) -> OrientedCloud:
    """``n_points`` samples on the curves (uniform in arc length) with position / orientation noise."""
    fine = curves.resample(spacing=0.5)
    tangents = fine.tangents().astype(np.float64)
    pick = rng.integers(0, fine.n_points, n_points)
    p = fine.points[pick] + rng.normal(scale=pos_noise, size=(n_points, 3))
    o = tangents[pick] + rng.normal(scale=angle_noise, size=(n_points, 3))
    return OrientedCloud(p, o, rng.uniform(0.5, 1.0, n_points).astype(np.float32))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=300_000, help="hair points (before outliers)")
    ap.add_argument("--curves", type=int, default=20_000)
    ap.add_argument("--outliers", type=float, default=0.0, help="outlier points as a share of hair points")
    ap.add_argument("--step", type=float, default=1.0, help="growth step, mm")
    ap.add_argument("--radius", type=float, default=3.0, help="orientation neighbourhood radius, mm")
    ap.add_argument("--profile", action="store_true", help="print the top of a cProfile of the growth")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    t = time.perf_counter()
    curves = hair_curves(args.curves, rng)
    cloud = sample_cloud(curves, args.points, rng)
    n_out = int(args.outliers * args.points)
    if n_out:
        lo, hi = cloud.points.min(axis=0), cloud.points.max(axis=0)
        junk = OrientedCloud(
            rng.uniform(lo, hi, size=(n_out, 3)), rng.normal(size=(n_out, 3)), rng.uniform(0.0, 1.0, n_out).astype(np.float32)
        )
        cloud = OrientedCloud.concatenate([cloud, junk])
    print(
        f"cloud: {len(cloud)} points ({args.points} on {args.curves} curves, {n_out} outliers), "
        f"made in {time.perf_counter() - t:.2f} s"
    )
    cfg = CoverConfig(step=args.step, radius=args.radius, seed=args.seed)
    if args.profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        result = prof.runcall(grow_cover_strands, cloud, config=cfg)
        pstats.Stats(prof).sort_stats("cumulative").print_stats(15)
    else:
        result = grow_cover_strands(cloud, config=cfg)
    lengths = result.strands.lengths()
    inlier_cov = result.covered[: args.points].mean()
    print(
        f"grow: {result.seconds:.2f} s, {result.strands.n_strands} strands ({result.strands.n_points} points), "
        f"{result.seeds_tried} seeds in {result.rounds} rounds"
    )
    print(
        f"coverage {result.coverage:.3f} (hair points {inlier_cov:.3f}); strand length mm "
        f"median {np.median(lengths):.1f}, max {lengths.max():.1f}; seeds short {result.stats['short']:.0f}, "
        f"duplicates {result.stats['duplicates']:.0f}"
    )


if __name__ == "__main__":
    main()
