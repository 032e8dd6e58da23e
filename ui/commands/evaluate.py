"""``hairbooth eval RESULT [--truth TRUTH] [--shoot DIR] [--scalp MESH] [--flyaway-png PNG] [--json]``: strand
accuracy metrics against a truth, and the self-grade against the photos (``quality``, :mod:`recon.quality`).

With ``--shoot`` (a pipeline folder: the shoot with its ``recon/views``) the result is reprojected into every
view and compared with what the photos show (hair mask, 2D orientation, stereo depth): the ``quality`` section,
with no truth needed. RESULT may then be omitted (the folder's ``hair/hair.hair``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from hairfit.errors import ParameterError
from hairfit.formats import read_strands
from hairfit.mesh import read_mesh
from hairfit.metrics import EvalConfig, evaluate_flagged, format_report
from hairfit.strands import StrandSet
from ui.commands import Outcome, add_json_option


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="precision/recall/F1 of a hairstyle against ground truth",
                       description="Strand-level precision, recall and F1 at (2 mm, 20°), (3 mm, 30°), (4 mm, 40°), "
                                   "cloud accuracy/completeness, strand-length distance, roots on the scalp and the "
                                   "flyaway share (strand length more than 10 mm outside the truth's hair).")
    p.add_argument("result", type=Path, nargs="?", help="reconstructed hair file (default with --shoot: its hair/hair.hair)")
    p.add_argument("--truth", type=Path, help="ground-truth hair file")
    p.add_argument("--shoot", type=Path, help="the pipeline folder the result came from: grade it against its photos")
    p.add_argument("--scalp", type=Path, help="scalp (or head) mesh, .ply/.obj, for the roots-on-scalp share")
    p.add_argument("--spacing", type=float, default=1.0, help="resampling step, mm (default 1)")
    p.add_argument("--max-queries", type=int, default=300_000, help="query samples per direction before subsampling")
    p.add_argument("--flyaway-png", type=Path, default=None,
                   help="also draw the result (front and side) with its parts more than 10 mm outside the truth's "
                        "hair in red over the rest in grey, as a PNG here")
    add_json_option(p, "the metrics")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Outcome:
    if args.truth is None and args.shoot is None:
        raise ParameterError("eval needs --truth (accuracy against a ground truth) or --shoot (the self-grade against "
                             "the photos), or both")
    if args.result is None:
        if args.shoot is None:
            raise ParameterError("eval needs the result's hair file (or --shoot with a pipeline folder)")
        args.result = args.shoot / "hair" / "hair.hair"
    if args.truth is None:
        return _quality_only(args)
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
    out: dict = dict(metrics)
    if args.shoot is not None:
        out["quality"] = _grade(args.shoot, result)
    if not args.json:
        print(format_report(metrics))
        if args.shoot is not None:
            print(format_quality(out["quality"]))
    return Outcome(out)


def _grade(shoot: Path, strands: StrandSet) -> dict:
    from recon.quality import grade_dataset

    return grade_dataset(shoot, strands)


def _quality_only(args: argparse.Namespace) -> Outcome:
    q = _grade(args.shoot, read_strands(args.result))
    if not args.json:
        print(format_quality(q))
    return Outcome({"quality": q})


def format_quality(q: dict) -> str:
    """The self-grade in a few lines: total and band, each agreement, the weakest views."""
    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    lines = [f"quality {f(q['total'])} ({q['band']}): mask IoU {f(q['mask_iou'])}, orientation {f(q['orientation'])}, "
             f"depth {f(q['depth'])} over {len(q['views'])} views"]
    worst = sorted(q["views"].items(), key=lambda kv: kv[1]["score"])[:3]
    lines += [f"  weakest: {name} {f(v['score'])} (mask {f(v['mask_iou'])}, orientation {f(v['orientation'])}, "
              f"depth {f(v['depth'])})" for name, v in worst]
    return "\n".join(lines)
