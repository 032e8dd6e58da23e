"""Benchmark: user-sketched examples (paper §7, Fig. 9) on constrained styles, F1 with and without strokes.

For each style (ponytail and braid by default) and seed, a 30 %-outlier cloud is sampled as in
``bench_hairstyle.py``, and strokes are drawn from the truth the way a user would draw them along the
hair no camera sees: strands of the hidden inside of the bundles (the truth strands with the fewest cloud
points per mm, among the longer half), chosen by the seed, each taken as a polyline with a point every
``--stroke-step`` mm (root first, 3D world mm, as in a stroke file). Counts are nested (the first 4 of
the 8, the first 8 of the 16). Every count fits the same cloud and the same cover strands; the first row
(0 strokes) is the plain fit. F1 at (2 mm, 20°) / (3 mm, 30°) / (4 mm, 40°) with the delta of F1@3mm/30°
against 0 strokes; ``clusters`` of user examples in brackets.

Done-when of issue 24: 8 strokes raise F1@3mm/30° by ≥ 0.02 on the 30 %-outlier ponytail. Printed,
never asserted.

Run: PYTHONPATH=. .venv/bin/python benchmarks/bench_sketch.py [--styles ponytail braid] [--strokes 0 4 8 16]
     [--seeds 0 1] [--points 50000] [--truth-strands 10000] [--strands 10000] [--outliers 0.3]
     [--sketch KEY=VALUE ...]   (SketchConfig overrides, e.g. vote_weight=1 wisp_share=0)
     [--write-strokes DIR]      (also writes each seed's strokes as a stroke file)
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.bench_hairstyle import KEYS, _with
from hairfit.hairstyle import HairstyleConfig, reconstruct_hairstyle
from hairfit.metrics import evaluate
from hairfit.sketch import SKETCH_VERSION
from hairfit.strands import StrandSet
from studio.cloud_sampler import CloudSample, sample_cloud
from studio.head import default_head
from studio.styles import generate_style


def hidden_strokes(truth: StrandSet, sample: CloudSample, count: int, *, seed: int, step: float = 10.0) -> list[np.ndarray]:
    """``count`` truth strands of the hidden inside as stroke polylines (a point every ``step`` mm, root first):
    among the longer half of the strands, the fifth with the fewest inlier cloud points per mm, chosen by ``seed``."""
    lengths = truth.lengths()
    hits = np.bincount(sample.strand[sample.strand >= 0], minlength=truth.n_strands)
    density = hits / np.maximum(lengths, 1e-6)
    longer = np.flatnonzero(lengths >= np.median(lengths))
    hidden = longer[density[longer] <= np.quantile(density[longer], 0.2)]
    pick = np.random.default_rng([seed, 24]).permutation(hidden)[:count]
    out = []
    for i in pick:
        pts = truth.strand(int(i)).astype(np.float64)
        every = max(1, round(step * (len(pts) - 1) / max(float(lengths[i]), 1e-6)))
        out.append(np.concatenate([pts[:-1:every], pts[-1:]]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--styles", nargs="+", default=["ponytail", "braid"])
    ap.add_argument("--strokes", nargs="+", type=int, default=[0, 4, 8, 16])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--outliers", type=float, default=0.3)
    ap.add_argument("--points", type=int, default=50_000)
    ap.add_argument("--truth-strands", type=int, default=10_000)
    ap.add_argument("--strands", type=int, default=10_000)
    ap.add_argument("--stroke-step", type=float, default=10.0, help="mm between a stroke's points")
    ap.add_argument("--mirror", action="store_true", help="mirror the strokes x -> -x as well")
    ap.add_argument("--sketch", nargs="+", default=[], metavar="KEY=VALUE", help="SketchConfig overrides")
    ap.add_argument("--write-strokes", type=Path, help="write each (style, seed)'s largest stroke set here as JSON")
    args = ap.parse_args()
    head = default_head()
    scalp = head.mesh()
    base = HairstyleConfig(max_databases=2)
    cfg = replace(base, synthesis=replace(base.synthesis, n_strands=args.strands),
                  sketch=_with(base.sketch, args.sketch, "sketch", ap))
    if args.sketch:
        print("overrides:", " ".join(f"sketch.{p}" for p in args.sketch))
    print(f"{'style':<10} {'seed':>4} {'strokes':>7} " + " ".join(f"{k:>12}" for k in KEYS)
          + f" {'delta@3mm':>9} {'seconds':>7}  clusters (of user examples)", flush=True)
    deltas: dict[tuple[str, int], list[float]] = {}
    for style in args.styles:
        for seed in args.seeds:
            truth = generate_style(style, n_strands=args.truth_strands, seed=seed)
            sample = sample_cloud(truth, head, n_points=args.points, outliers=args.outliers, rng=seed)
            strokes = hidden_strokes(truth, sample, max(args.strokes), seed=seed, step=args.stroke_step)
            if args.write_strokes:
                args.write_strokes.mkdir(parents=True, exist_ok=True)
                path = args.write_strokes / f"{style}-seed{seed}-{len(strokes)}.json"
                path.write_text(json.dumps({"version": SKETCH_VERSION, "mirror": args.mirror,
                                            "strokes": [{"points": s.round(2).tolist()} for s in strokes]}) + "\n")
            cover = None
            plain = float("nan")
            for n in args.strokes:
                t0 = time.perf_counter()
                res = reconstruct_hairstyle(sample.cloud, cover=cover, config=cfg, strokes=strokes[:n] or None,
                                            mirror_strokes=args.mirror)
                secs = time.perf_counter() - t0
                cover = res.cover
                m = evaluate(res.strands, truth, scalp=scalp)
                f1 = float(m["f1@3mm/30deg"])
                if n == 0:
                    plain = f1
                delta = f1 - plain
                deltas.setdefault((style, n), []).append(delta)
                user = res.report.get("sketch", {}).get("clusters_of_user_examples", 0)
                print(f"{style:<10} {seed:>4} {n:>7} " + " ".join(f"{float(m[k]):>12.3f}" for k in KEYS)
                      + f" {delta:>+9.3f} {secs:>7.1f}  {res.report['clusters']} ({user})", flush=True)
    print("mean delta of F1@3mm/30deg over the seeds:")
    for (style, n), d in deltas.items():
        if n:
            print(f"  {style:<10} {n:>3} strokes: {np.mean(d):+.3f} (min {np.min(d):+.3f}, {len(d)} seeds)")


if __name__ == "__main__":
    main()
