"""Benchmark: every synthetic style at outlier fractions 0, 0.3 and 0.5 through grow → fit → eval, voting
against the direct-fitting baseline (Fig. 11), F1 at (2 mm, 20°) / (3 mm, 30°) / (4 mm, 40°) side by side,
the share of output roots within 5 mm of the true head surface, the strand-length plausibility (``lenEMD``:
earth mover's distance between the output's and the truth's strand-length distributions, mm; Fig. 11's
point: direct fitting leaves strands of implausible length), the output's mean strand length (``meanLen``,
mm, truth's in brackets), the ``flyaway`` share (output strand length more than 10 mm outside the truth's
hair, :func:`hairfit.metrics.evaluate`), the curvature power of the output over the truth's at wave lengths
of 8–16 and 16–32 mm (``waves``; 1: the truth's waviness kept, below: smoothed), and the time of each stage.
``--hair-lengths 100:243 100:400`` runs each cell once per span of hair lengths the examples express.

``--outlier-kinds`` picks what the outliers are (``studio.cloud_sampler.OUTLIER_KINDS``): ``random``
(random orientations, the default), ``floaters``, ``stray``, ``skin`` (oriented kinds as stereo makes
them) or ``structured`` (a third of each); each kind is its own row. A clean cloud (fraction 0) is the
same for every kind and is run once, as kind ``-``.

Targets (issue 5): F1@3mm/30° ≥ 0.75 on clean input for straight and wavy styles, falling by ≤ 0.05 from
0 to 50 % outliers; voting above the baseline everywhere. The figures are printed, never asserted.

``--cloud PLY --truth HAIR`` evaluates one given cloud instead (e.g. a 600k-point one from
``hairbooth synth cloud``); ``--compare-pruning`` adds a voting run without the ICP early exit, to show
what the pruning costs in F1.

Run: .venv/bin/python benchmarks/bench_hairstyle.py [--styles wavy long_straight] [--outliers 0 0.5]
     [--truth-strands 20000] [--points 150000] [--strands 20000] [--methods voting ransac] [--compare-pruning]
     [--synthesis KEY=VALUE ...] [--fit KEY=VALUE ...]   (SynthesisConfig / FitConfig overrides)
     [--outlier-kinds random structured] [--head-models ellipsoid template] [--skin-points 20000]
     [--cover-length MM]   (the full six-style grid at the issue's cloud size in ~30 min: --points 150000
     --truth-strands 20000 --strands 20000 --cover-length 100000; without --cover-length every grown cover
     strand is fitted, up to the pipeline's own budget, in ~70 min; --points 50000 --truth-strands 10000
     --strands 10000 for a quicker one)
     .venv/bin/python benchmarks/bench_hairstyle.py --cloud /tmp/c.ply --truth /tmp/gt.hair
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import time
from dataclasses import replace

from hairfit.cloud import OrientedCloud, read_cloud
from hairfit.formats import read_strands
from hairfit.hairstyle import HairstyleConfig, reconstruct_hairstyle
from hairfit.metrics import evaluate
from hairfit.strands import StrandSet
from studio.cloud_sampler import OUTLIER_KINDS, outlier_kind_config, sample_cloud, sample_skin
from studio.head import default_head
from studio.styles import generate_style, style_names

KEYS = ("f1@2mm/20deg", "f1@3mm/30deg", "f1@4mm/40deg")
STAGES = ("thin_s", "head_s", "cover_s", "selection_s", "fitting_s", "synthesis_s")


def _ratio(metrics: dict, band: str) -> float:
    return float(metrics.get(f"curvature_power_ratio@{band}mm", float("nan")))


def _row(style: str, frac: float | str, kind: str, method: str, cloud: OrientedCloud, truth: StrandSet,
         cfg: HairstyleConfig, cover: StrandSet | None, scalp, skin=None) -> StrandSet:
    t0 = time.perf_counter()
    res = reconstruct_hairstyle(cloud, cover=cover, config=cfg, skin_points=skin)
    secs = time.perf_counter() - t0
    m = evaluate(res.strands, truth, scalp=scalp)
    t = res.report["timings_s"]
    frac_s = f"{frac:>8.1f}" if isinstance(frac, float) else f"{frac:>8}"
    kept = ",".join(d["name"] for d in res.report["databases"] if d["kept"])
    mean_len = f"{m['length_mean_result_mm']:.0f} ({m['length_mean_truth_mm']:.0f})"
    head = cfg.head_model + ("+skin" if skin is not None and cfg.head_model == "template" else "")
    print(f"{style:<15} {frac_s} {kind:>10} {method:>13} {head:>13} " + " ".join(f"{m[k]:>12.3f}" for k in KEYS)
          + f" {m['flyaway_share']:>7.2%} {m['roots_on_scalp@5mm']:>7.1%} {m['length_emd_mm']:>7.1f} {mean_len:>11}"
          + f" {_ratio(m, '8-16'):>5.2f}/{_ratio(m, '16-32'):<5.2f}"
          + f" {secs:>7.1f}"
          + f"  depth {res.report['head']['hair_depth_mm']:.1f}  "
          + " ".join(f"{k[:-2]} {t.get(k, 0.0):.1f}" for k in STAGES)
          + f" (fit: icp {t.get('fit_icp_s', 0.0):.1f} clustering {t.get('fit_clustering_s', 0.0):.1f})"
          + f"  ({res.report['cover_strands']} cover, {res.report['cover_pieces']} pieces, {res.report['examples']} examples, "
          f"{res.report['clusters']} clusters; databases {kept})", flush=True)
    return res.cover


def _fields(config, prefix: str = "") -> dict[str, object]:
    """Every settable leaf of a frozen dataclass, by dotted name (``roots.spread``), with its current value."""
    out: dict[str, object] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out.update(_fields(value, f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = value
    return out


def _replace(config, key: str, value: object):
    """``config`` with the (dotted) field ``key`` set to ``value``."""
    head, _, rest = key.partition(".")
    if rest:
        return dataclasses.replace(config, **{head: _replace(getattr(config, head), rest, value)})
    return dataclasses.replace(config, **{head: value})


def _with(config, pairs: list[str], what: str, ap: argparse.ArgumentParser):
    """``config`` (a frozen dataclass) with ``KEY=VALUE`` pairs applied (``KEY`` dotted into its groups, e.g.
    ``roots.spread``), each parsed as the field's current type."""
    if not pairs:
        return config
    leaves = _fields(config)
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or key not in leaves:
            ap.error(f"--{what} takes KEY=VALUE with KEY one of: {', '.join(leaves)} (got {pair!r})")
        kind = type(leaves[key])
        try:
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError(text)
                value: object = text.lower() in ("true", "1", "yes")
            elif kind in (int, float, str):
                value = kind(text)
            else:
                ap.error(f"--{what} {key}: a {kind.__name__} cannot be given on the command line")
        except ValueError:
            ap.error(f"--{what} {key}: {text!r} is not a {kind.__name__}")
        try:
            config = _replace(config, key, value)
        except (ValueError, TypeError) as exc:  # the config's own checks (ParameterError is a ValueError)
            ap.error(f"--{what}: {exc}")
    return config


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--styles", nargs="+", default=list(style_names()))
    ap.add_argument("--outliers", nargs="+", type=float, default=[0.0, 0.3, 0.5])
    ap.add_argument("--outlier-kinds", nargs="+", choices=list(OUTLIER_KINDS), default=["random"],
                    help="what the outliers are: random (random orientations, in the box and on the skin), floaters "
                         "(oriented segments just outside the hair), stray (flyaway curves off the hair), skin "
                         "(oriented texture field on face/neck/shoulders), structured (a third of each oriented kind)")
    ap.add_argument("--methods", nargs="+", default=["voting", "ransac"])
    ap.add_argument("--truth-strands", type=int, default=20_000)
    ap.add_argument("--points", type=int, default=150_000)
    ap.add_argument("--strands", type=int, default=20_000)
    ap.add_argument("--databases", type=int, default=2)
    ap.add_argument("--cover-length", type=float, default=None,
                    help="cap the cover strands passed to fitting at this total length, mm (fitting time is linear in it)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compare-pruning", action="store_true", help="also run voting without the ICP early exit")
    ap.add_argument("--cloud", help="evaluate this oriented cloud PLY (with --truth) instead of the synthetic grid")
    ap.add_argument("--truth", help="ground-truth hairstyle of --cloud")
    ap.add_argument("--synthesis", nargs="+", default=[], metavar="KEY=VALUE",
                    help="SynthesisConfig overrides for every run, e.g. roots.spread=0 fill_bundles=false")
    ap.add_argument("--fit", nargs="+", default=[], metavar="KEY=VALUE", help="FitConfig overrides, e.g. threshold=20")
    ap.add_argument("--support", nargs="+", default=[], metavar="KEY=VALUE",
                    help="SupportConfig overrides (hairfit.support), e.g. enabled=false max_gap=20")
    ap.add_argument("--head-models", nargs="+", choices=["ellipsoid", "template"], default=None,
                    help="the scalp the output is rooted on (HairstyleConfig.head_model); several: one row each, on "
                         "the same cloud and cover strands (default: the config's)")
    ap.add_argument("--skin-points", type=int, default=0,
                    help="give the template head fit this many skin points (studio.cloud_sampler.sample_skin: the "
                         "visible face, ears, neck and shoulders, 1 mm noise, 10 %% outliers; a simulated stereo of the "
                         "skin, which the recon does not make today); 0: none")
    ap.add_argument("--hair-lengths", nargs="+", default=None, metavar="SHORTEST:LONGEST",
                    help="HairstyleConfig.hair_lengths, mm (the examples are simulated that long plus the quarter "
                         "arc of the head); several: one row each, on the same cloud and cover strands (the method "
                         "column shows LONGEST)")
    args = ap.parse_args()
    try:
        lengths = [tuple(float(v) for v in item.split(":")) for item in args.hair_lengths or []]
        if any(len(pair) != 2 for pair in lengths):
            raise ValueError
    except ValueError:
        ap.error(f"--hair-lengths takes SHORTEST:LONGEST pairs in mm, got {args.hair_lengths}")
    head = default_head()
    scalp = head.mesh()
    base = HairstyleConfig()
    if args.cover_length is not None:
        base = replace(base, cover_passes=replace(base.cover_passes, max_length=args.cover_length))
    base = replace(base, synthesis=_with(base.synthesis, args.synthesis, "synthesis", ap),
                   fit=_with(base.fit, args.fit, "fit", ap), support=_with(base.support, args.support, "support", ap))
    models = args.head_models or [base.head_model]
    spans = lengths or [base.hair_lengths]
    methods = [(m if len(spans) == 1 else f"{m}/{span[1]:g}",
                replace(base, method=m, max_databases=args.databases, head_model=h, hair_lengths=span,
                        synthesis=replace(base.synthesis, n_strands=args.strands)))
               for m in args.methods for h in models for span in spans]
    if args.compare_pruning:
        methods.append(("unpruned", replace(methods[0][1], method="voting", fit=replace(base.fit, early_exit=()))))
    if args.synthesis or args.fit or args.support:
        print("overrides:", " ".join([f"synthesis.{p}" for p in args.synthesis] + [f"fit.{p}" for p in args.fit]
                                     + [f"support.{p}" for p in args.support]))
    print(f"{'style':<15} {'outliers':>8} {'kind':>10} {'method':>13} {'head':>13} " + " ".join(f"{k:>12}" for k in KEYS)
          + f" {'flyaway':>7} {'roots5mm':>7} {'lenEMD':>7} {'meanLen':>11} {'waves':>11} {'seconds':>7}  stages (s)")
    if args.cloud:
        if not args.truth:
            ap.error("--cloud needs --truth")
        cloud, truth = read_cloud(args.cloud), read_strands(args.truth)
        cover = None
        for name, cfg in methods:
            cover = _row(f"{len(cloud)} pts", "given", "given", name, cloud, truth, cfg, cover, scalp)
    else:
        for style in args.styles:
            truth = generate_style(style, n_strands=args.truth_strands, seed=args.seed)
            for frac in args.outliers:
                for kind in args.outlier_kinds if frac > 0 else ["-"]:  # a clean cloud is the same for every kind
                    sampler = outlier_kind_config("random" if kind == "-" else kind)
                    cloud = sample_cloud(truth, head, n_points=args.points, outliers=frac, rng=args.seed,
                                         config=sampler).cloud
                    skin = (sample_skin(truth, head, n_points=args.skin_points, rng=args.seed + 1)
                            if args.skin_points > 0 else None)
                    cover = None  # every method fits the same cover strands
                    for name, cfg in methods:
                        cover = _row(style, frac, kind, name, cloud, truth, cfg, cover, scalp, skin)
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    print(f"peak memory {peak_gb:.2f} GB")


if __name__ == "__main__":
    main()
