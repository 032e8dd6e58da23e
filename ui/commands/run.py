"""``hairbooth run SHOOT_DIR``: the whole pipeline, photos → oriented hair cloud → strands → exports.

The recon stages of ``hairbooth recon`` (segment, orient, stereo, cloud), then grow → fit → synthesis
(``hairfit.hairstyle.reconstruct_hairstyle``) and the exports, all in ``SHOOT_DIR/hair/``: ``hair.hair``,
``hair.usdc`` (``--usda``: text USD), ``hair.ply``, ``hair.data``, ``cover.hair``, ``preview.png`` and
``report.json`` (timings and figures per stage). Finished stages whose inputs and options did not change are
skipped; ``--force STAGE`` redoes one. The capture daemon runs the same with the defaults
(``recon.pipeline.run_shoot``). ``--scheduler``/``--scheduler-file``: the work on a Dask cluster
(``hairbooth batch`` runs several shoots there at once).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from ui.commands import Outcome
from ui.commands.recon import add_recon_arguments, open_cluster, print_stages, recon_config
from ui.progress import ProgressDisplay


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="the whole pipeline on a shoot: hair cloud, strands and exports in SHOOT_DIR/hair/",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_recon_arguments(p)
    p.add_argument("--strands", type=int, default=None, help="output strands (default 40000)")
    p.add_argument("--method", choices=("voting", "ransac"), default=None, help="voting fitting (default) or the direct baseline")
    p.add_argument("--databases", type=int, default=None, help="keep at most this many example databases (default 3)")
    p.add_argument("--examples", type=int, nargs=2, metavar=("PHI", "LENGTHS"), default=None,
                   help="examples per simulated database: phi samples x length samples (default 8 8)")
    p.add_argument("--hair-lengths", type=float, nargs=2, metavar=("SHORTEST", "LONGEST"), default=None,
                   help="hair lengths from the root the examples can express, mm (default 100 400)")
    p.add_argument("--seed", type=int, default=None, help="seed of the fitting and synthesis (default 0)")
    p.add_argument("--usda", action="store_true", help="export text USD (hair.usda) instead of hair.usdc")
    p.add_argument("--sketch", type=Path, metavar="STROKES.json",
                   help="user-sketched strands (paper §7; 3D world polylines in mm, or 2D polylines on the shoot's "
                        "named views): only the hairstyle and export stages rerun for a new sketch")
    p.set_defaults(func=run)


def hairstyle_config(args: argparse.Namespace):
    """The :class:`hairfit.hairstyle.HairstyleConfig` of these options; unset options keep its defaults."""
    from hairfit.hairstyle import HairstyleConfig

    cfg = HairstyleConfig()
    if args.method is not None:
        cfg = replace(cfg, method=args.method)
    if args.databases is not None:
        cfg = replace(cfg, max_databases=args.databases)
    if args.examples is not None:
        cfg = replace(cfg, n_phi=args.examples[0], n_lengths=args.examples[1])
    if args.hair_lengths is not None:
        cfg = replace(cfg, hair_lengths=tuple(args.hair_lengths))
    if args.strands is not None:
        cfg = replace(cfg, synthesis=replace(cfg.synthesis, n_strands=args.strands))
    if args.seed is not None:
        cfg = replace(cfg, fit=replace(cfg.fit, seed=args.seed), synthesis=replace(cfg.synthesis, seed=args.seed))
    return cfg


def run(args: argparse.Namespace) -> Outcome:
    from recon.pipeline import STAGES, run_pipeline

    config = recon_config(args, hairstyle=hairstyle_config(args), usd=".usda" if args.usda else ".usdc")
    if args.sketch is not None:
        from hairfit.sketch import read_strokes

        read_strokes(args.sketch)  # a bad stroke file is named before any stage runs
        config = replace(config, sketch=str(args.sketch))
    with open_cluster(args) as cluster, ProgressDisplay() as show:
        report = run_pipeline(args.shoot_dir, stages=STAGES, config=config, force=tuple(args.force), progress=show,
                              cluster=cluster)
    if args.json:
        return Outcome(report)
    hs = report["stages"]["hairstyle"]["info"]
    points = report["stages"]["cloud"]["info"].get("points", 0)
    print(f"{report['dataset']}: {report['views']} views -> {points} hair points -> {hs.get('cover_strands', 0)} cover strands "
          f"-> {hs.get('clusters', 0)} clusters -> {hs.get('strands', 0)} strands in {report['total_s']:.1f} s")
    print_stages(report)
    print(f"report {report['report']}; exports {' '.join(report['outputs']['exports'])}")
    print(report["outputs"]["hair"])
    return Outcome(report)
