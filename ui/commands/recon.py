"""``hairbooth recon SHOOT_DIR``: photos → hair masks → 2D orientation → stereo → oriented hair cloud.

Writes ``SHOOT_DIR/recon/cloud.ply`` (x y z, orientation in nx ny nz, confidence), the per-view maps in
``SHOOT_DIR/recon/views/`` (``<view>.mask.png``, ``.orient.png`` + ``.orient.conf.png``, ``.depth.npz``), a
preview ``recon/cloud.png`` coloured by orientation and the report ``recon/report.json`` (timings per stage).
SHOOT_DIR is a shoot folder or a plain dataset folder (``images/`` + a COLMAP model in ``calibration/`` or
``sparse/0/``). Finished stages whose inputs and options did not change are skipped; ``--force STAGE`` redoes
one. Progress goes to stderr: one line updated in place on a terminal, plain lines otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TextIO

__all__ = ["ProgressBar", "add_recon_arguments", "print_stages", "recon_config", "register"]


class ProgressBar:
    """Progress of staged work on a stream (stderr by default).

    On a terminal: one line, rewritten in place (at most ~10 times a second), ``stage [#####     ] 42 % message``.
    Otherwise (a log file, a pipe): one plain line when a stage starts and one when it ends, no carriage returns.
    Call it as ``bar(stage, fraction, message)`` — the pipeline's and the calibration's progress signature.
    """

    def __init__(self, stream: TextIO | None = None, *, width: int = 24, tty: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.tty = self.stream.isatty() if tty is None else tty
        self._stage: str | None = None
        self._last_draw = 0.0
        self._shown = 0
        self._ended: set[str] = set()

    def __call__(self, stage: str, fraction: float | None = None, message: str = "") -> None:
        frac = None if fraction is None else min(max(float(fraction), 0.0), 1.0)
        if self.tty:
            now = time.monotonic()
            if stage == self._stage and frac is not None and frac < 1.0 and now - self._last_draw < 0.1:
                return
            self._last_draw = now
            filled = 0 if frac is None else round(self.width * frac)
            pct = "  ?" if frac is None else f"{100 * frac:3.0f}"
            line = f"{stage:<10} [{'#' * filled}{' ' * (self.width - filled)}] {pct} % {message}"[:120]
            self.stream.write("\r" + line + " " * max(0, self._shown - len(line)))
            self._shown = len(line)
            self.stream.flush()
            self._stage = stage
            return
        if stage != self._stage:
            self._stage = stage
            self.stream.write(f"{stage}: started\n")
        if frac is not None and frac >= 1.0 and stage not in self._ended:
            self._ended.add(stage)
            self.stream.write(f"{stage}: {message or 'done'}\n")
        self.stream.flush()

    def close(self) -> None:
        """End the in-place line (a terminal) so that later output starts on a fresh line."""
        if self.tty and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = 0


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
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of a summary")


def recon_config(args: argparse.Namespace, **extra: object):
    """The :class:`recon.pipeline.PipelineConfig` these options ask for (defaults: the pipeline's own)."""
    from dataclasses import replace

    from recon.pipeline import PipelineConfig

    base = PipelineConfig()
    mvs = base.mvs
    if args.stereo_scale is not None:
        coarse = mvs.coarse_scale
        if coarse is not None and coarse >= args.stereo_scale:
            coarse = None
        mvs = replace(mvs, scale=args.stereo_scale, coarse_scale=coarse)
    return replace(base, masks=args.masks, orientations=args.orientations, mvs=mvs, workers=args.workers, **extra)


def print_stages(report: dict) -> None:
    """One line per stage (status, time), then the outputs."""
    for name, st in report["stages"].items():
        took = f"{st['seconds']:.1f} s" if st["status"] != "skipped" else "up to date"
        print(f"  {name:<10} {st['status']:<8} {took:>12}   peak {st['peak_rss_mb'] / 1024:.2f} GB")
    if report.get("left_out"):
        print(f"  left out: {'; '.join(report['left_out'])}")


def run(args: argparse.Namespace) -> int:
    from recon.pipeline import run_recon

    bar = ProgressBar()
    try:
        report = run_recon(args.shoot_dir, config=recon_config(args), force=tuple(args.force), progress=bar)
    finally:
        bar.close()
    if args.json:
        print(json.dumps(report, indent=2, default=str))
        return 0
    cloud = report["stages"]["cloud"]["info"]
    print(f"{report['dataset']}: {report['views']} views -> {cloud.get('points', 0)} oriented hair points "
          f"in {report['total_s']:.1f} s")
    print_stages(report)
    print(f"report {report['report']}; preview {report['outputs']['cloud_preview']}")
    print(report["outputs"]["cloud"])
    return 0
