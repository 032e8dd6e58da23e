"""``hairbooth fit CLOUD.ply --out hair.hair``: oriented cloud → cover strands → voting fitting → synthesis.

Writes the hairstyle, a JSON report (clusters, chosen databases, timings per stage) next to it
(``--report``, default ``OUT.report.json``) and a preview PNG (cover strands, top clusters, result;
``--preview``, default ``OUT.preview.png``). Progress goes to stderr; ``--json`` prints what was written,
the counts and the timings as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from hairfit.cloud import read_cloud
from hairfit.drawing import draw_views, write_png
from hairfit.examples import load_database
from hairfit.formats import format_of, read_strands, write_strands
from hairfit.hairstyle import HairstyleConfig, HairstyleResult, reconstruct_hairstyle
from hairfit.mesh import read_mesh
from hairfit.strands import StrandSet
from ui.commands import Outcome, add_json_option
from ui.progress import ProgressDisplay


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit", help="fit a full hairstyle to an oriented hair cloud (voting fitting + synthesis)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    add_json_option(p, "the files written, the counts and the timings")
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("cloud", type=Path, help="oriented cloud PLY (x y z, orientation in nx ny nz, optional confidence)")
    p.add_argument("--out", type=Path, required=True, help="output hairstyle (.hair, .data, .ply, .usda/.usdc/.usd)")
    p.add_argument("--cover", type=Path, help="use these cover strands instead of growing them")
    p.add_argument("--db", type=Path, action="append", default=[], help="example database file (repeatable); "
                   "default: the paper's 18-database grid, simulated and cached")
    p.add_argument("--scalp", type=Path, help="scalp mesh (.ply/.obj) instead of fitting the head to the cloud")
    p.add_argument("--strands", type=int, default=40_000, help="output strands (default 40000)")
    p.add_argument("--method", choices=("voting", "ransac"), default="voting", help="voting (§5) or the direct baseline")
    p.add_argument("--head-model", choices=("ellipsoid", "template"), default=HairstyleConfig().head_model,
                   help="the scalp the output is rooted on: the envelope ellipsoid inset by the hair-layer depth, or a "
                        "template head-and-neck fitted to the inner hair envelope (default %(default)s)")
    p.add_argument("--threshold", type=float, default=10.0, help="T_E of Eq. 4, mm² mean squared distance (default 10)")
    p.add_argument("--databases", type=int, default=3, help="keep at most this many databases (default 3)")
    p.add_argument("--examples", type=int, nargs=2, metavar=("PHI", "LENGTHS"), default=(8, 8),
                   help="examples per simulated database: phi samples x length samples (default 8 8)")
    p.add_argument("--hair-lengths", type=float, nargs=2, metavar=("SHORTEST", "LONGEST"), default=(100.0, 400.0),
                   help="hair lengths from the root the examples can express, mm (default 100 400, the paper's; "
                        "raise LONGEST for hair past the shoulder blades)")
    p.add_argument("--no-fill", dest="fill", action="store_false",
                   help="keep the output strands about the captured surface: do not spread them into the hidden "
                        "inside of hair bundles such as a ponytail's tail")
    p.add_argument("--keep-unexplained", dest="support", action="store_false",
                   help="keep clusters and strand ends no captured hair explains (by default a cluster reached from "
                        "the scalp across empty space, or lying on lone curves of the cloud, is dropped, and strands "
                        "are cut where they leave the captured hair)")
    p.add_argument("--report", type=Path, help="JSON report path (default OUT.report.json)")
    p.add_argument("--preview", type=Path, help="preview PNG path (default OUT.preview.png)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fitting and the synthesis (default 0)")
    p.add_argument("--sketch", type=Path, metavar="STROKES.json",
                   help="user-sketched strands (paper §7; a stroke file: 3D polylines in the world frame, mm, root "
                        "first, or 2D polylines on named views, lifted with --calibration): examples fitted first, "
                        "and strands along them through the hidden inside of bundles (ponytails, braids)")
    p.add_argument("--calibration", type=Path, help="calibration folder (COLMAP model) the 2D strokes of --sketch "
                   "are drawn in; view names are its image names")


def preview(result: HairstyleResult, path: Path, *, top: int = 12) -> Path:
    """Three panels side by side: cover strands; the top clusters' examples over their strands; the result."""
    palette = [(40, 40, 200), (40, 160, 40), (200, 80, 40), (160, 40, 160), (40, 160, 200), (200, 160, 40)]
    cover_img = draw_views([(result.cover, (90, 60, 30))], title=f"cover strands ({result.cover.n_strands})")
    layers: list[tuple[StrandSet, tuple[int, int, int]]] = [(result.cover, (215, 215, 215))]
    centre = np.asarray(result.head.center, dtype=np.float64)
    # cluster strands index the fitted pieces (head-centred frame), not the cover strands
    pieces = result.fit.strands.transform(translation=centre)
    for i, c in enumerate(sorted(result.clusters, key=lambda c: -c.strands.size)[:top]):
        colour = palette[i % len(palette)]
        layers.append((pieces.select(c.strands), colour))
        layers.append((StrandSet.from_list([c.transformed(result.examples) + centre]), (0, 0, 0)))
    cluster_img = draw_views(layers, title=f"top {min(top, len(result.clusters))} of {len(result.clusters)} clusters "
                                           "(examples in black)")
    hair_img = draw_views([(result.strands, (30, 50, 90))], title=f"result ({result.strands.n_strands} strands)")
    return write_png(path, np.concatenate([cover_img, cluster_img, hair_img], axis=0))


def _projector(model: Any, name: str) -> Any:
    return lambda points: model.project(name, points)


def sketch_polylines(path: Path, cloud_points: np.ndarray, calibration: Path | None) -> tuple[list[np.ndarray], bool, str]:
    """The world polylines of the stroke file ``path`` (2D strokes lifted onto ``cloud_points`` through the
    calibration folder's views), whether to mirror them, and the file's digest."""
    from hairfit.sketch import read_strokes, strokes_to_world

    strokes = read_strokes(path)
    views = None
    if calibration is not None:
        from recon.calibrate import load_calibration

        _, model, _ = load_calibration(calibration)
        views = {name: _projector(model, name) for name in model.names()}
    return strokes_to_world(strokes, views=views, cloud_points=cloud_points, source=str(path)), strokes.mirror, strokes.digest


def run(args: argparse.Namespace) -> Outcome:
    t_start = time.perf_counter()
    format_of(args.out)
    cloud = read_cloud(args.cloud)
    strokes, mirror, sketch_digest = (sketch_polylines(args.sketch, cloud.points, args.calibration)
                                      if args.sketch else (None, False, None))
    cover = read_strands(args.cover) if args.cover else None
    scalp = read_mesh(args.scalp) if args.scalp else None
    dbs = [load_database(p) for p in args.db] or None
    base = HairstyleConfig()
    cfg = HairstyleConfig(method=args.method, n_phi=args.examples[0], n_lengths=args.examples[1], head_model=args.head_model,
                          hair_lengths=tuple(args.hair_lengths), max_databases=args.databases,
                          fit=replace(base.fit, threshold=args.threshold, seed=args.seed),
                          synthesis=replace(base.synthesis, n_strands=args.strands, seed=args.seed,
                                            fill_bundles=args.fill),
                          support=replace(base.support, enabled=args.support))
    with ProgressDisplay() as show:
        result = reconstruct_hairstyle(cloud, cover=cover, scalp=scalp, databases=dbs, config=cfg, strokes=strokes,
                                       mirror_strokes=mirror, progress=show)
    if sketch_digest is not None:
        result.report.setdefault("sketch", {})["digest"] = sketch_digest
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_strands(args.out, result.strands)
    report_path = args.report or args.out.with_name(args.out.name + ".report.json")
    report_path.write_text(json.dumps(result.report, indent=2) + "\n")
    preview_path = preview(result, args.preview or args.out.with_name(args.out.name + ".preview.png"))
    r = result.report
    print(f"{args.out}: {result.strands.n_strands} strands from {r['cover_strands']} cover strands, {r['clusters']} clusters "
          f"({r['method']}; databases: {', '.join(d['name'] for d in r['databases'] if d['kept'])})")
    print(f"report {report_path}; preview {preview_path}")
    return Outcome({
        "output": str(args.out), "report": str(report_path), "preview": str(preview_path),
        "strands": result.strands.n_strands, "points": result.strands.n_points, "cover_strands": r["cover_strands"],
        "clusters": r["clusters"], "method": r["method"],
        "databases": [d["name"] for d in r["databases"] if d["kept"]],
        "total_s": round(time.perf_counter() - t_start, 3), "hairstyle": r,
    })  # fmt: skip
