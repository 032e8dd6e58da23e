"""Benchmark: does the self-grade (:mod:`recon.quality`) track the true F1@3mm/30°? And where do its bands lie?

A small but real grid: styles × outlier levels × camera counts. Per style the hair is rendered from a virtual
rig (``--cameras`` cameras of the 66-camera rig, every other one for the smaller count), and the photos are
read the way the pipeline reads them (``segment`` and ``orient`` of :mod:`recon`, with the clean plates;
``--evidence truth`` takes the renderer's masks and orientations instead). Per cell an oriented cloud of
the visible hair is sampled with that many stereo cameras and that share of outliers
(:func:`studio.cloud_sampler.sample_cloud`), the hairstyle stage turns it into strands, and the strands are
both graded against the cell's views (no ground truth used) and scored against the truth (F1@3mm/30°,
:func:`hairfit.metrics.evaluate`). Printed: one row per cell, the Spearman rank correlation of the grade with
F1 over the grid (target ≥ 0.8) and of each part (mask, orientation), and the grades at which a least-squares
line through (grade, F1) reaches F1 0.75 and 0.6: the booth's "good" / "check" band edges
(:data:`recon.quality.BANDS`).

Run: .venv/bin/python benchmarks/bench_quality.py [--styles short_straight wavy curly] [--outliers 0 0.5]
     [--cameras 12 6] [--truth-strands 3000] [--points 20000] [--strands 3000] [--evidence estimate|truth]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hairfit.hairstyle import HairstyleConfig, reconstruct_hairstyle
from hairfit.metrics import evaluate
from recon.quality import QualityView, grade
from recon.shoot import load_shoot
from studio.cloud_sampler import CloudSamplerConfig, sample_cloud
from studio.head import default_head
from studio.rig import VirtualRig, make_rig
from studio.shoot import write_synthetic_shoot
from studio.styles import generate_style


def _views(shoot_dir: Path, evidence: str) -> list[QualityView]:
    from recon.orient2d import orientation_map
    from recon.segment import segment_hair

    shoot = load_shoot(shoot_dir, verify_checksums=False)
    out = []
    for cam in shoot.cameras:
        im = shoot.colmap_image(cam)
        K = shoot.calibration.camera_of(im).K
        if evidence == "truth":
            mask = shoot.read_mask(cam) > 0
            angle, valid = shoot.read_orientation(cam)
            conf = valid.astype(np.float32)
        else:
            img = shoot.read_image(cam)
            mask = segment_hair(img, plate=shoot.read_plate(cam))
            om = orientation_map(img, mask=mask)
            angle, conf = om.angle, om.confidence
        out.append(QualityView(cam.name, K, im.rotation, im.tvec, mask, angle, conf))
    return out


def _spearman(x: list[float], y: list[float]) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(x, y).statistic)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--styles", nargs="+", default=["short_straight", "wavy", "curly"])
    ap.add_argument("--outliers", nargs="+", type=float, default=[0.0, 0.5])
    ap.add_argument("--cameras", nargs="+", type=int, default=[12, 6], help="camera counts (the first is rendered)")
    ap.add_argument("--truth-strands", type=int, default=3000)
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--strands", type=int, default=3000)
    ap.add_argument("--evidence", choices=("estimate", "truth"), default="estimate")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    head = default_head()
    mesh = head.mesh(resolution_mm=6.0)
    base = HairstyleConfig()
    cfg = replace(base, synthesis=replace(base.synthesis, n_strands=args.strands),
                  cover_passes=replace(base.cover_passes, max_length=30000.0))
    full = make_rig(seed=args.seed)
    most = max(args.cameras)
    step = 66 / most
    rig_cams = tuple(full.cameras[int(i * step)] for i in range(most))
    rows: list[tuple[str, float, int, float, dict]] = []
    print(f"{'style':<15} {'outliers':>8} {'cameras':>7} {'F1@3/30':>8} {'grade':>6} {'band':>6} {'mask':>6} {'orient':>6} "
          f"{'s':>6}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for style in args.styles:
            truth = generate_style(style, n_strands=args.truth_strands, seed=args.seed)
            shoot = Path(tmp) / style
            write_synthetic_shoot(shoot, truth, mesh, seed=args.seed, rig=VirtualRig(full.rig_id, rig_cams))
            all_views = _views(shoot, args.evidence)
            for count in args.cameras:
                views = all_views[:: max(1, most // count)][:count]
                for frac in args.outliers:
                    t0 = time.perf_counter()
                    cloud = sample_cloud(truth, head, n_points=args.points, outliers=frac, rng=args.seed,
                                         config=CloudSamplerConfig(n_views=count)).cloud
                    strands = reconstruct_hairstyle(cloud, config=cfg).strands
                    f1 = float(evaluate(strands, truth)["f1@3mm/30deg"])
                    q = grade(strands, views)
                    rows.append((style, frac, count, f1, q))
                    print(f"{style:<15} {frac:>8.1f} {count:>7} {f1:>8.3f} {q['total']:>6.3f} {q['band']:>6} "
                          f"{q['mask_iou']:>6.3f} "
                          f"{q['orientation'] or float('nan'):>6.3f} {time.perf_counter() - t0:>6.1f}", flush=True)
    f1s = [r[3] for r in rows]
    for key in ("total", "mask_iou", "orientation"):
        vals = [float(r[4][key] or np.nan) for r in rows]
        print(f"Spearman({key} vs F1@3mm/30deg) over {len(rows)} cells: {_spearman(vals, f1s):.3f}")
    if len(rows) < 3:
        return
    totals = np.array([r[4]["total"] for r in rows], float)
    slope, icpt = np.polyfit(totals, np.array(f1s), 1)
    if slope > 0:
        print(f"F1 ≈ {slope:.3f} × grade + {icpt:.3f}: F1 0.75 at grade {(0.75 - icpt) / slope:.3f} (good from there), "
              f"F1 0.6 at grade {(0.6 - icpt) / slope:.3f} (check from there, retake below)")


if __name__ == "__main__":
    main()
