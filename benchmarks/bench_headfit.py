"""Benchmark: the fitted head itself against the truth head, without a whole hairstyle run.

Per style × outlier fraction, the hairstyle pipeline's own head (``ellipsoid``: :func:`hairfit.head.fit_head`
inset by the cover strands' waviness, :func:`hairfit.head.hair_layer_depth`, cover strands grown as
:func:`hairfit.hairstyle.reconstruct_hairstyle` grows them) and the template head
(:func:`hairfit.headfit.fit_template_head`) from the hair cloud alone (``template``) and with a skin cloud
(``template+skin``: :func:`studio.cloud_sampler.sample_skin`, the visible face/ears/neck/shoulders, 1 mm
noise, 10 % scattered outliers; a simulation of a stereo pass over the skin, which the recon does not make
today).

Figures, all against the truth head mesh (:meth:`studio.head.Head.mesh`, the surface the hairstyle
benchmark measures roots against):

* ``roots5``: every truth strand's root is moved to its closest point on the fitted scalp (where the output
  roots a strand there would land); the share of those within 5 mm of the truth head surface;
* ``mean`` / ``p90``: mean and 90th percentile of that distance, mm;
* ``signed``: median signed distance (> 0: the fitted scalp lies outside the truth), mm;
* ``cover``: the share of truth roots within 10 mm of the fitted scalp region (a scalp region too small
  leaves hair without roots near it).

Run: PYTHONPATH=. .venv/bin/python benchmarks/bench_headfit.py [--styles wavy curly] [--outliers 0 0.5]
     [--points 30000] [--truth-strands 5000] [--skin-points 20000] [--heads ellipsoid template template+skin]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from hairfit.cover import grow_cover_passes, thin_cloud
from hairfit.hairstyle import HairstyleConfig, adapt_cover_config
from hairfit.head import closest_points, fit_head, hair_layer_depth, inset_head
from hairfit.headfit import TemplateFitConfig, fit_template_head
from studio.cloud_sampler import outlier_kind_config, sample_cloud, sample_skin
from studio.head import default_head
from studio.styles import generate_style, style_names

HEADS = ("ellipsoid", "template", "template+skin")


def _ellipsoid(cloud, cfg: HairstyleConfig):
    thin = cfg.thinning
    work, _ = thin_cloud(cloud, max_points=thin.max_points, min_voxel=thin.min_voxel, max_voxel=thin.max_voxel)
    envelope = fit_head(work.points, initial_center=np.zeros(3), orientations=work.orientations)
    provisional = inset_head(envelope, cfg.hair_depth)
    passes = cfg.cover_passes
    cover_cfg = adapt_cover_config(work, cfg.cover, max_radius=passes.max_radius)
    cover = grow_cover_passes(work, config=cover_cfg, scales=passes.scales, max_radius=passes.max_radius,
                              head_center=provisional.center, scalp=provisional.scalp).strands
    depth = hair_layer_depth(cover, envelope, config=cfg.layer_depth)
    return inset_head(envelope, depth), envelope, f"depth {depth:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--styles", nargs="+", default=list(style_names()))
    ap.add_argument("--outliers", nargs="+", type=float, default=[0.0, 0.5])
    ap.add_argument("--outlier-kind", default="random")
    ap.add_argument("--points", type=int, default=30_000)
    ap.add_argument("--truth-strands", type=int, default=5000)
    ap.add_argument("--skin-points", type=int, default=20_000)
    ap.add_argument("--heads", nargs="+", choices=HEADS, default=list(HEADS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--template", nargs="+", default=[], metavar="KEY=VALUE",
                    help="TemplateFitConfig overrides, e.g. inside_share=0.02 skin_weight=0.5")
    args = ap.parse_args()
    tcfg = TemplateFitConfig()
    for pair in args.template:
        key, _, text = pair.partition("=")
        if not hasattr(tcfg, key):
            ap.error(f"--template: no setting {key!r}")
        tcfg = replace(tcfg, **{key: type(getattr(tcfg, key))(text)})
    head = default_head()
    cfg = HairstyleConfig()
    print(f"{'style':<15} {'outliers':>8} {'head':>14} {'roots5':>7} {'mean':>6} {'p90':>6} {'signed':>7} {'cover':>6} "
          f"{'seconds':>7}  notes")
    for style in args.styles:
        truth = generate_style(style, n_strands=args.truth_strands, seed=args.seed)
        roots = truth.roots.astype(np.float64)
        for frac in args.outliers:
            cloud = sample_cloud(truth, head, n_points=args.points, outliers=frac, rng=args.seed,
                                 config=outlier_kind_config(args.outlier_kind)).cloud
            skin = sample_skin(truth, head, n_points=args.skin_points, rng=args.seed + 1)
            envelope = None
            for name in args.heads:
                t0 = time.perf_counter()
                if name == "ellipsoid":
                    fitted, envelope, note = _ellipsoid(cloud, cfg)
                else:
                    fitted = fit_template_head(cloud.points, orientations=cloud.orientations,
                                               skin_points=skin if name == "template+skin" else None, initial=envelope,
                                               config=tcfg)
                    r = fitted.report
                    modes = [round(v) for v in r["modes_mm"].values()]
                    note = (f"scale {r['scale']} modes {modes} inside {r['envelope_inside_share']}"
                            + (f" skin |d| {r['skin_median_abs_mm']}" if "skin_median_abs_mm" in r else ""))
                secs = time.perf_counter() - t0
                landed, _ = closest_points(fitted.scalp, roots)
                d = head.sdf(landed)
                gap = np.linalg.norm(landed - roots, axis=1)
                print(f"{style:<15} {frac:>8.1f} {name:>14} {np.mean(np.abs(d) <= 5):>7.1%} {np.abs(d).mean():>6.1f} "
                      f"{np.percentile(np.abs(d), 90):>6.1f} {np.median(d):>7.1f} {np.mean(gap <= 10):>6.1%} {secs:>7.1f}"
                      f"  {note}", flush=True)


if __name__ == "__main__":
    main()
