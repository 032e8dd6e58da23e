"""Benchmark: the time of each part of the hairstyle stage (:func:`hairfit.hairstyle.reconstruct_hairstyle`),
this code tree against a baseline tree measured in the same run, with the F1 of both.

Each run is a fresh process (``PYTHONPATH`` = the tree) that runs the stage once to compile or load the
numba kernels and once timed, and evaluates the output (:func:`hairfit.metrics.evaluate`). The trees
alternate over ``--repeats`` so that both see the same machine load; the table gives the fastest run of
each part per tree and the ratio baseline / this tree (on a shared machine, compare the ratios).

The input is a cloud on disk (``--cloud PLY --truth HAIR [--scalp PLY]``, e.g. a shoot's
``recon/cloud.ply`` and its subject's truth) or a synthetic style (``--style wavy --points 30000``).

Run: .venv/bin/python benchmarks/bench_hairstyle_speed.py --baseline /path/to/main --cloud C.ply --truth T.hair
         [--scalp H.ply] [--repeats 1] [--strands 40000]
     .venv/bin/python benchmarks/bench_hairstyle_speed.py --baseline /path/to/main --style wavy --points 30000
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()
#: The report's parts, in pipeline order (``fit_*`` are parts of ``fitting_s``).
PARTS = ("thin_s", "head_s", "cover_s", "examples_s", "selection_s", "fitting_s", "fit_roots_s", "fit_icp_s",
         "fit_clustering_s", "support_s", "synthesis_s")
METRICS = ("f1@3mm/30deg", "f1@2mm/20deg", "flyaway_share", "length_mean_result_mm", "length_emd_mm",
           "roots_on_scalp@5mm")


def _worker(args: argparse.Namespace) -> None:
    """Run in the tree on ``PYTHONPATH``: one warm-up run, one timed run, the report and metrics as JSON."""
    from dataclasses import replace

    import numpy as np

    from hairfit.hairstyle import HairstyleConfig, reconstruct_hairstyle
    from hairfit.metrics import evaluate

    if args.cloud:
        from hairfit.cloud import read_cloud
        from hairfit.formats import read_strands
        from hairfit.mesh import read_mesh

        cloud, truth = read_cloud(args.cloud), read_strands(args.truth)
        scalp = read_mesh(args.scalp) if args.scalp else None
    else:
        from studio.cloud_sampler import outlier_kind_config, sample_cloud
        from studio.head import default_head
        from studio.styles import generate_style

        head = default_head()
        scalp = head.mesh()
        truth = generate_style(args.style, n_strands=args.truth_strands, seed=args.seed)
        cloud = sample_cloud(truth, head, n_points=args.points, outliers=args.outliers, rng=args.seed,
                             config=outlier_kind_config(args.outlier_kind)).cloud
    cfg = HairstyleConfig()
    if args.strands:
        cfg = replace(cfg, synthesis=replace(cfg.synthesis, n_strands=args.strands))
    if not args.no_warmup:  # compile or load the kernels; the stage's own caches (databases) fill here too
        reconstruct_hairstyle(cloud, config=cfg)
    wall, cpu = time.perf_counter(), time.process_time()
    res = reconstruct_hairstyle(cloud, config=cfg)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    m = evaluate(res.strands, truth, scalp=scalp)
    out = {"wall_s": wall, "cpu_s": cpu, "timings": res.report["timings_s"],
           "metrics": {k: float(m[k]) for k in METRICS if k in m},
           "counts": {k: res.report[k] for k in ("cover_strands", "cover_pieces", "fits", "votes", "clusters", "wisps",
                                                 "output_strands")},
           "checksum": float(np.abs(res.strands.points).astype(np.float64).sum())}
    print("RESULT " + json.dumps(out), flush=True)


def _run(tree: Path, argv: list[str]) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, str(HERE), "--worker", *argv], env=env, cwd=tree, capture_output=True,
                          text=True, check=False)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise SystemExit(f"the run in {tree} failed:\n{proc.stderr[-3000:]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", type=Path, help="the code tree to compare against (a checkout holding hairfit/)")
    ap.add_argument("--cloud", help="oriented cloud PLY (with --truth)")
    ap.add_argument("--truth", help="ground-truth strands of --cloud")
    ap.add_argument("--scalp", help="the subject's head mesh PLY, for roots_on_scalp (optional)")
    ap.add_argument("--style", default="wavy", help="synthetic style when no --cloud is given")
    ap.add_argument("--points", type=int, default=30_000)
    ap.add_argument("--truth-strands", type=int, default=5000)
    ap.add_argument("--outliers", type=float, default=0.0)
    ap.add_argument("--outlier-kind", default="structured")
    ap.add_argument("--strands", type=int, default=0, help="output strands (0: the config's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--no-warmup", action="store_true", help="time the first run (compilation included)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        _worker(args)
        return
    if args.cloud and not args.truth:
        ap.error("--cloud needs --truth")
    argv = [a for a in sys.argv[1:] if not a.startswith("--baseline") and a != str(args.baseline)]
    trees = [("this", HERE.parents[1])] + ([("baseline", args.baseline.resolve())] if args.baseline else [])
    runs: dict[str, list[dict]] = {name: [] for name, _ in trees}
    for _ in range(args.repeats):
        for name, tree in trees[::-1]:  # the baseline first: any machine warm-up favours this tree less
            runs[name].append(_run(tree, argv))
    best = {name: {k: min(r["timings"].get(k, 0.0) for r in rs) for k in PARTS} | {
        "total (wall)": min(r["wall_s"] for r in rs), "total (cpu)": min(r["cpu_s"] for r in rs)}
        for name, rs in runs.items()}
    names = [n for n, _ in trees]
    print(f"{'part':<18}" + "".join(f"{n + ' s':>12}" for n in names) + ("   ratio" if len(names) > 1 else ""))
    for k in (*PARTS, "total (wall)", "total (cpu)"):
        row = f"{k:<18}" + "".join(f"{best[n][k]:>12.2f}" for n in names)
        if len(names) > 1 and best["this"][k] > 0:
            row += f"  {best['baseline'][k] / best['this'][k]:>6.2f}x"
        print(row)
    for n in names:
        m = runs[n][-1]["metrics"]
        print(f"{n:<9} " + "  ".join(f"{k} {v:.4f}" for k, v in m.items()) + "  " +
              " ".join(f"{k} {v}" for k, v in runs[n][-1]["counts"].items()))


if __name__ == "__main__":
    main()
