"""Benchmark: `hairbooth eval` on 50k-strand sets (issue target: well under a minute on 2 cores).

Prints the time of each part and the ratio to the 60 s budget. Run: .venv/bin/python benchmarks/bench_metrics.py
"""

from __future__ import annotations

import time

import numpy as np

from hairfit.metrics import evaluate, format_report
from hairfit.strands import StrandSet

BUDGET_S = 60.0


def hanging_hair(n_strands: int, *, seed: int) -> StrandSet:
    """Strands from a sphere of roots, falling outward and down, 100–400 mm long, 60 points each."""
    rng = np.random.default_rng(seed)
    roots = rng.normal(size=(n_strands, 3))
    roots = 100 * roots / np.linalg.norm(roots, axis=1, keepdims=True)
    t = np.linspace(0, 1, 60)
    length = rng.uniform(100, 400, n_strands)
    out = roots / 100 + [0.0, -1.5, 0.0]
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    wave = 3.0 * np.sin(t * 12)[None, :, None] * np.array([1.0, 0, 0])
    pts = roots[:, None] + (length[:, None, None] * t[None, :, None]) * out[:, None] + wave
    return StrandSet.from_counts(pts.reshape(-1, 3), np.full(n_strands, 60))


def main() -> None:
    truth = hanging_hair(50_000, seed=0)
    result = truth.transform(translation=[1.0, 0.5, 0.0])
    evaluate(truth.select(slice(0, 10)), truth.select(slice(0, 10)))  # compile the kernels outside the timing
    t0 = time.perf_counter()
    metrics = evaluate(result, truth)
    elapsed = time.perf_counter() - t0
    print(format_report(metrics))
    print(f"eval 50k vs 50k strands ({metrics['truth_samples']:,} samples a side): {elapsed:.1f} s; "
          f"ratio to the {BUDGET_S:.0f} s budget: {elapsed / BUDGET_S:.2f}")


if __name__ == "__main__":
    main()
