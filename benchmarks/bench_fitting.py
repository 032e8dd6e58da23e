"""Benchmark: voting fitting at the paper's Table-1 "Fig. 1f" size — 5,860 cover strands against 112
examples (target ≤ 60 s on the 2-core machine, < 4 GB; the paper: 10–40 min on a quad-core i7).

The cover strands are pieces of the database's own examples placed around the head (turned about +y),
with noise — a workload of the right size and shape whose answer is known. Prints the time of each
stage, peak memory, the ratio to the paper's 10 minutes, and the effect of the early-exit pruning on
the clustering (share of strands claimed by the same example with and without pruning).

Run: .venv/bin/python benchmarks/bench_fitting.py [--cover 5860]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
from scipy.spatial.transform import Rotation

from hairfit.examples import DatabaseParams, load_or_simulate
from hairfit.fitting import FitConfig, fit_votes
from hairfit.strands import StrandSet
from hairfit.synthesis import SynthesisConfig, synthesize

PAPER_S = 600.0


def cover_from_examples(examples: StrandSet, n: int, rng: np.random.Generator) -> tuple[StrandSet, np.ndarray]:
    pieces, labels = [], []
    for _ in range(n):  # building the synthetic input: n small arrays
        e = int(rng.integers(examples.n_strands))
        pts = examples.strand(e).astype(np.float64) @ Rotation.from_euler("y", rng.uniform(-np.pi, np.pi)).as_matrix().T
        a = int(rng.integers(0, max(len(pts) - 30, 1)))
        b = min(a + int(rng.integers(12, 30)), len(pts))
        pieces.append(pts[a:b] + rng.normal(scale=0.5, size=(b - a, 3)))
        labels.append(e)
    return StrandSet.from_list(pieces), np.array(labels)


def scalp_samples(radius: float, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(40000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v[v[:, 1] > -0.3] * radius


def _claim_stats(res, labels: np.ndarray) -> tuple[float, float]:
    """Claimed share of the cover length, and the share of claimed pieces whose cluster's example is the one
    the piece was cut from (examples of one database overlap in shape, so this is a lower bound)."""
    same = n = 0
    for c in res.clusters:
        same += int((labels[res.parent[c.strands]] == c.example).sum())
        n += c.strands.size
    return res.claimed_fraction(), same / max(n, 1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cover", type=int, default=5860)
    ap.add_argument("--no-unpruned", action="store_true", help="skip the (slow) run without pruning")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    db, cached = load_or_simulate(DatabaseParams(curvature=0.03, stiffness=1.0, n_phi=7, n_lengths=16))
    t_db = time.perf_counter() - t0
    cover, labels = cover_from_examples(db.strands, args.cover, rng)
    scalp = scalp_samples(db.params.radius, rng)
    t0 = time.perf_counter()
    fit_votes(cover.select(slice(0, 5)), db.strands.select(slice(0, 3)), scalp)  # compile (or load) outside the timing
    print(f"database: {len(db)} examples ({'cache' if cached else 'simulated'}) {t_db:.1f} s; "
          f"kernels ready in {time.perf_counter() - t0:.1f} s", flush=True)
    runs = [("pruned", FitConfig())] + ([] if args.no_unpruned else [("unpruned", FitConfig(early_exit=()))])
    results = {}
    for label, cfg in runs:
        t0 = time.perf_counter()
        res = fit_votes(cover, db.strands, scalp, config=cfg)
        secs = time.perf_counter() - t0
        results[label] = (secs, res)
        claimed, same = _claim_stats(res, labels)
        stages = ", ".join(f"{k} {v:.1f} s" for k, v in res.timings.items())
        sub = ", ".join(f"{k} {v:.1f} s" for k, v in res.stats.items() if k.endswith("_s"))
        print(f"fitting {label}: {cover.n_strands} cover strands ({res.strands.n_strands} pieces) x {len(db)} examples x "
              f"{cfg.roots_per_strand} roots = {res.n_fits:,} ICP fits ({res.stats['icp_iterations_per_fit']:.1f} "
              f"iterations per fit), {res.n_votes:,} votes, {len(res.clusters)} clusters, {claimed:.1%} of the cover "
              f"length claimed, {same:.1%} by the example it came from", flush=True)
        print(f"  {secs:.1f} s ({stages}; clustering: {sub}); paper 10-40 min: {PAPER_S / secs:.0f}-"
              f"{4 * PAPER_S / secs:.0f}x faster (ratio {secs / PAPER_S:.3f} of 10 min)", flush=True)
    t0 = time.perf_counter()
    pruned = results["pruned"][1]
    hair, wisps = synthesize(pruned.clusters, db.strands, pruned.strands, scalp, config=SynthesisConfig(n_strands=47_000),
                             own=pruned.best)
    t_syn = time.perf_counter() - t0
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    if "unpruned" in results:
        a, b = pruned, results["unpruned"][1]
        print(f"pruning: votes kept {a.n_votes / max(b.n_votes, 1):.1%}, claimed {a.claimed_fraction():.1%} vs "
              f"{b.claimed_fraction():.1%} unpruned, speed-up {results['unpruned'][0] / results['pruned'][0]:.1f}x "
              "(its F1 cost: benchmarks/bench_hairstyle.py --compare-pruning)")
    print(f"synthesis: {len(wisps)} wisps -> {hair.n_strands} strands in {t_syn:.1f} s")
    print(f"peak memory {peak_gb:.2f} GB (target < 4 GB)")


if __name__ == "__main__":
    main()
