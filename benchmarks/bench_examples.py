"""Benchmark: Super-Helix example databases (Hu et al. 2014, §4) against the paper's ~5 min per database.

Simulates one 256-example database (16 φ × 16 lengths, κ1⁰ = 0.03, k = 1.0) and then all 18 databases of the
paper's grid, without the cache, and prints wall-clock times, the ratio to the paper's 300 s per database,
iterations, convergence and the deepest penetration (wall time and CPU time: on a loaded machine the CPU time, divided by the
cores, is the better figure). Targets on the 2-core machine: ≤ 10 s for one database,
≤ 3 min for all 18. Figures only, no assertions. The first run also pays numba's one-off compilation (cached
on disk afterwards); it is timed separately as "warm-up".

Run: .venv/bin/python benchmarks/bench_examples.py [--phi 16] [--lengths 16] [--one-only]
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numba
import numpy as np

from hairfit.examples import DatabaseParams, grid_params, simulate_database

PAPER_SECONDS = 300.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phi", type=int, default=16)
    ap.add_argument("--lengths", type=int, default=16)
    ap.add_argument("--one-only", action="store_true", help="skip the 18-database grid")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    print(f"CPU cores: {os.cpu_count()}, numba threads: {numba.get_num_threads()}")

    t0 = time.perf_counter()
    simulate_database(DatabaseParams(n_phi=1, n_lengths=2))
    print(f"warm-up (numba compile or cache load): {time.perf_counter() - t0:.2f} s")

    params = DatabaseParams(curvature=0.03, stiffness=1.0, n_phi=args.phi, n_lengths=args.lengths)
    c0 = time.process_time()
    db = simulate_database(params)
    cpu = time.process_time() - c0
    q = db.params
    print(
        f"one database ({q.n_examples} examples, {q.n_elements} elements x {q.samples_per_element} samples): "
        f"{db.seconds:.2f} s wall, {cpu:.2f} s CPU  (paper ~{PAPER_SECONDS:.0f} s: {PAPER_SECONDS / db.seconds:.0f}x faster; "
        "target <= 10 s)"
    )
    print(
        f"  converged {db.converged.mean() * 100:.1f} %, max penetration {db.penetration.max():.3f} mm, "
        f"{db.cylinder.sum()} on the cylinder, {(~db.cylinder).sum()} on the sphere"
    )
    if args.one_only:
        return

    times = []
    worst_pen, unconverged = 0.0, 0
    t0, c0 = time.perf_counter(), time.process_time()
    for p in grid_params(n_phi=args.phi, n_lengths=args.lengths):
        d = simulate_database(p)
        times.append(d.seconds)
        worst_pen = max(worst_pen, float(d.penetration.max()))
        unconverged += int((~d.converged).sum())
        print(f"  {p.name():16s} {d.seconds:6.2f} s")
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    t = np.asarray(times)
    print(
        f"all {len(t)} databases: {total:.1f} s wall, {cpu:.1f} s CPU  "
        f"(min {t.min():.2f}, median {np.median(t):.2f}, max {t.max():.2f} s per db; "
        f"paper ~{len(t) * PAPER_SECONDS:.0f} s: {len(t) * PAPER_SECONDS / total:.0f}x faster; target <= 180 s)"
    )
    print(f"  max penetration {worst_pen:.3f} mm; examples at the iteration cap: {unconverged} of {len(t) * params.n_examples}")


if __name__ == "__main__":
    main()
