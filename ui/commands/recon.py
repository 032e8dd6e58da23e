"""``hairbooth recon SHOOT_DIR``: photos → hair masks → 2D orientation → stereo → oriented hair cloud.

Writes ``SHOOT_DIR/recon/cloud.ply`` (x y z, orientation in nx ny nz, confidence), the per-view maps in
``SHOOT_DIR/recon/views/`` (``<view>.mask.png``, ``.orient.png`` + ``.orient.conf.png``, ``.depth.npz``), a
preview ``recon/cloud.png`` coloured by orientation and the report ``recon/report.json`` (timings per stage).
SHOOT_DIR is a shoot folder or a plain dataset folder (``images/`` + a COLMAP model in ``calibration/`` or
``sparse/0/``). Finished stages whose inputs and options did not change are skipped; ``--force STAGE`` redoes
one. Progress goes to stderr: a bar per stage on a terminal, plain lines otherwise. ``--json`` prints the
report as one JSON object. ``--scheduler tcp://HOST:PORT`` or ``--scheduler-file F`` runs the stages' work on
a Dask cluster (every worker must see SHOOT_DIR at the same path); by default it runs in this process.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ui.commands import Outcome, add_json_option
from ui.progress import ProgressDisplay

if TYPE_CHECKING:
    from hairfit.hairstyle import HairstyleConfig
    from recon.cluster import Cluster
    from recon.pipeline import PipelineConfig

__all__ = ["add_recon_arguments", "add_scheduler_arguments", "open_cluster", "print_stages", "recon_config", "register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recon", help="reconstruct the oriented hair cloud of a shoot (or a plain multi-view folder)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_recon_arguments(p)
    p.set_defaults(func=run)


def add_recon_arguments(p: argparse.ArgumentParser) -> None:
    """The options ``recon`` and ``run`` share: the dataset, resuming and the recon stages' settings."""
    from recon.pipeline import STAGES

    p.add_argument("shoot_dir", type=Path, help="shoot folder, or a folder with images/ and calibration/ or sparse/0/")
    p.add_argument("--force", action="append", default=[], choices=STAGES, metavar="STAGE",
                   help=f"redo this stage even if it is up to date (repeatable; one of {', '.join(STAGES)})")
    p.add_argument("--masks", choices=("segment", "truth"), default="segment",
                   help="hair masks: automatic segmentation (default) or a synthetic shoot's ground truth")
    p.add_argument("--orientations", choices=("estimate", "truth"), default="estimate",
                   help="2D orientation: estimated by the filter bank (default) or a synthetic shoot's ground truth")
    p.add_argument("--stereo-scale", type=float, default=None,
                   help="depth-map resolution as a fraction of the image size (default 0.5)")
    p.add_argument("--workers", type=int, default=0, help="threads for the per-view stages (default: one per core)")
    add_scheduler_arguments(p)
    add_json_option(p, "the report")


def add_scheduler_arguments(p: argparse.ArgumentParser) -> None:
    """``--scheduler ADDRESS`` | ``--scheduler-file F`` and ``--scheduler-timeout S``: the Dask cluster to use."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run the work on the Dask cluster of this scheduler, tcp://HOST:PORT (default: in this process)")
    where.add_argument("--scheduler-file", type=Path, metavar="F", default=None,
                       help="the same, the scheduler named by the file `dask scheduler --scheduler-file F` writes")
    p.add_argument("--scheduler-timeout", type=float, default=10.0, metavar="S",
                   help="give up connecting to the scheduler after S seconds (default 10)")


@contextlib.contextmanager
def open_cluster(args: argparse.Namespace) -> Iterator[Cluster | None]:
    """The cluster ``--scheduler``/``--scheduler-file`` name, connected for the block (None: neither given);
    an unreachable scheduler is a :class:`recon.cluster.ClusterError` (one line)."""
    if args.scheduler is None and args.scheduler_file is None:
        yield None
        return
    from recon.cluster import SchedulerSpec, connect

    with connect(SchedulerSpec(args.scheduler, args.scheduler_file, args.scheduler_timeout)) as cluster:
        yield cluster


def recon_config(args: argparse.Namespace, *, hairstyle: HairstyleConfig | None = None,
                 usd: str | None = None) -> PipelineConfig:
    """The :class:`recon.pipeline.PipelineConfig` these options ask for (defaults: the pipeline's own).

    ``hairstyle`` and ``usd`` (``run``'s later stages) replace the defaults when given.
    """
    from dataclasses import replace

    from recon.pipeline import PipelineConfig

    base = PipelineConfig()
    mvs = base.mvs
    if args.stereo_scale is not None:
        coarse = mvs.coarse_scale
        if coarse is not None and coarse >= args.stereo_scale:
            coarse = None
        mvs = replace(mvs, scale=args.stereo_scale, coarse_scale=coarse)
    return replace(base, masks=args.masks, orientations=args.orientations, mvs=mvs, workers=args.workers,
                   hairstyle=base.hairstyle if hairstyle is None else hairstyle, usd=base.usd if usd is None else usd)


def print_stages(report: dict[str, Any]) -> None:
    """One line per stage (status, time), then the outputs."""
    for name, st in report["stages"].items():
        took = f"{st['seconds']:.1f} s" if st["status"] != "skipped" else "up to date"
        print(f"  {name:<10} {st['status']:<8} {took:>12}   peak {st['peak_rss_mb'] / 1024:.2f} GB")
    if report.get("left_out"):
        print(f"  left out: {'; '.join(report['left_out'])}")


def run(args: argparse.Namespace) -> Outcome:
    from recon.pipeline import run_recon

    with open_cluster(args) as cluster, ProgressDisplay() as show:
        report = run_recon(args.shoot_dir, config=recon_config(args), force=tuple(args.force), progress=show,
                           cluster=cluster)
    if args.json:
        return Outcome(report)
    cloud = report["stages"]["cloud"]["info"]
    print(f"{report['dataset']}: {report['views']} views -> {cloud.get('points', 0)} oriented hair points "
          f"in {report['total_s']:.1f} s")
    print_stages(report)
    print(f"report {report['report']}; preview {report['outputs']['cloud_preview']}")
    print(report["outputs"]["cloud"])
    return Outcome(report)
