"""``hairbooth eval RESULT --truth TRUTH [--scalp MESH] [--flyaway-png PNG] [--json]``: strand accuracy metrics."""

from __future__ import annotations

import argparse
from pathlib import Path

from hairfit.errors import ParameterError
from hairfit.formats import read_strands
from hairfit.mesh import read_mesh
from hairfit.metrics import EvalConfig, evaluate_flagged, format_report
from ui.commands import Outcome, add_json_option


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="precision/recall/F1 of a hairstyle against ground truth",
                       description="Strand-level precision, recall and F1 at (2 mm, 20°), (3 mm, 30°), (4 mm, 40°), "
                                   "cloud accuracy/completeness, strand-length distance, roots on the scalp and the "
                                   "flyaway share (strand length more than 10 mm outside the truth's hair).")
    p.add_argument("result", type=Path, help="reconstructed hair file")
    p.add_argument("--truth", type=Path, required=True, help="ground-truth hair file")
    p.add_argument("--scalp", type=Path, help="scalp (or head) mesh, .ply/.obj, for the roots-on-scalp share")
    p.add_argument("--spacing", type=float, default=1.0, help="resampling step, mm (default 1)")
    p.add_argument("--max-queries", type=int, default=300_000, help="query samples per direction before subsampling")
    p.add_argument("--flyaway-png", type=Path, default=None,
                   help="also draw the result (front and side) with its parts more than 10 mm outside the truth's "
                        "hair in red over the rest in grey, as a PNG here")
    add_json_option(p, "the metrics")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Outcome:
    cfg = EvalConfig(spacing=args.spacing, max_queries=args.max_queries)
    if args.flyaway_png is not None and args.flyaway_png.suffix.lower() != ".png":
        raise ParameterError(f"{args.flyaway_png}: the flyaway picture is written as PNG; use a .png name")
    result = read_strands(args.result)
    truth = read_strands(args.truth)
    scalp = read_mesh(args.scalp) if args.scalp else None
    metrics, dense, outside = evaluate_flagged(result, truth, scalp=scalp, config=cfg)
    if args.flyaway_png is not None:
        from hairfit.drawing import draw_flagged, write_png

        title = (f"{args.result.name}: flyaway {100 * float(metrics['flyaway_share']):.2f} % "
                 f"(red: > {cfg.flyaway_mm:g} mm outside the truth's hair)")
        write_png(args.flyaway_png, draw_flagged(dense, outside, title=title))
    if not args.json:
        print(format_report(metrics))
    return Outcome(metrics)
