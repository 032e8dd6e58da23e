"""Benchmark: every synthetic style at outlier fractions 0, 0.3 and 0.5 through grow → fit → eval, voting
against the direct-fitting baseline (Fig. 11), F1 at (2 mm, 20°) / (3 mm, 30°) / (4 mm, 40°) side by side.

Targets (issue 5): F1@3mm/30° ≥ 0.75 on clean input for straight and wavy styles, falling by ≤ 0.05 from
0 to 50 % outliers; voting above the baseline everywhere. The figures are printed, never asserted.

Run: .venv/bin/python benchmarks/bench_hairstyle.py [--styles wavy long_straight] [--outliers 0 0.5]
     [--truth-strands 20000] [--points 150000] [--strands 20000] [--methods voting ransac]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from hairfit.metrics import evaluate
from hwmocks.studio.cloud_sampler import sample_cloud
from hwmocks.studio.head import default_head
from hwmocks.studio.styles import generate_style, style_names
from recon.hairstyle import HairstyleConfig, reconstruct_hairstyle

KEYS = ("f1@2mm/20deg", "f1@3mm/30deg", "f1@4mm/40deg")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--styles", nargs="+", default=list(style_names()))
    ap.add_argument("--outliers", nargs="+", type=float, default=[0.0, 0.3, 0.5])
    ap.add_argument("--methods", nargs="+", default=["voting", "ransac"])
    ap.add_argument("--truth-strands", type=int, default=20_000)
    ap.add_argument("--points", type=int, default=150_000)
    ap.add_argument("--strands", type=int, default=20_000)
    ap.add_argument("--databases", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    head = default_head()
    print(f"{'style':<15} {'outliers':>8} {'method':>7} " + " ".join(f"{k:>14}" for k in KEYS) + f" {'seconds':>8}")
    for style in args.styles:
        truth = generate_style(style, n_strands=args.truth_strands, seed=args.seed)
        for frac in args.outliers:
            cloud = sample_cloud(truth, head, n_points=args.points, outliers=frac, rng=args.seed).cloud
            cover = None
            for method in args.methods:
                base = HairstyleConfig()
                cfg = replace(base, method=method, max_databases=args.databases,
                              synthesis=replace(base.synthesis, n_strands=args.strands))
                t0 = time.perf_counter()
                res = reconstruct_hairstyle(cloud, cover=cover, config=cfg)
                secs = time.perf_counter() - t0
                cover = res.cover  # both methods fit the same cover strands
                m = evaluate(res.strands, truth)
                print(f"{style:<15} {frac:>8.1f} {method:>7} " + " ".join(f"{m[k]:>14.3f}" for k in KEYS)
                      + f" {secs:>8.1f}", flush=True)


if __name__ == "__main__":
    main()
