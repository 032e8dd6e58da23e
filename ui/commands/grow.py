"""``hairbooth grow CLOUD.ply --out cover.hair``: cover strands grown through an oriented cloud.

The head (centre and scalp) is fitted to the cloud unless ``--scalp MESH`` gives the scalp or ``--center``
a head centre; each cover strand is written with its first point at the end nearer the scalp (or the
centre). Prints the strand count, the coverage (share of cloud points within the cover radius of a
strand) and the timing.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hairfit.cloud import read_cloud
from hairfit.cover import CoverConfig, grow_cover_passes
from hairfit.formats import format_of, write_strands
from hairfit.hairstyle import HairstyleConfig
from hairfit.head import HeadModel, fit_head, head_from_mesh
from hairfit.mesh import read_mesh, write_mesh
from ui.commands import Outcome, add_json_option


def register(sub: argparse._SubParsersAction) -> None:
    d = CoverConfig()
    p = sub.add_parser(
        "grow",
        help="grow cover strands through an oriented point cloud",
        description="Grow cover strands bidirectionally through the 3D orientation field of an oriented "
        "cloud (PLY, orientation in nx ny nz), Luo et al. 2013 style. Units: mm, degrees.",
    )
    p.add_argument("cloud", type=Path, help="oriented cloud .ply")
    p.add_argument("--out", type=Path, required=True, help="output hair file (.hair, .data, .ply, .usda, ...)")
    p.add_argument("--step", type=float, default=d.step, help=f"growth step, mm (default {d.step:g})")
    p.add_argument("--radius", type=float, default=d.radius, help=f"orientation neighbourhood radius, mm (default {d.radius:g})")
    p.add_argument(
        "--min-length", type=float, default=d.min_length, help=f"drop strands shorter than this, mm (default {d.min_length:g})"
    )
    p.add_argument(
        "--max-length", type=float, default=d.max_length, help=f"longest growth per direction, mm (default {d.max_length:g})"
    )
    p.add_argument(
        "--cover-radius",
        type=float,
        default=d.cover_radius,
        help=f"points this close to a strand are covered, mm (default {d.cover_radius:g})",
    )
    p.add_argument(
        "--max-turn",
        type=float,
        default=d.max_turn_deg,
        help=f"stop where a step turns more than this, degrees (default {d.max_turn_deg:g})",
    )
    p.add_argument(
        "--min-coherence",
        type=float,
        default=d.min_coherence,
        help=f"stop where neighbour orientations agree less than this, 0..1 (default {d.min_coherence:g})",
    )
    p.add_argument(
        "--min-neighbours",
        type=int,
        default=d.min_neighbours,
        help=f"stop with fewer neighbours within the radius (default {d.min_neighbours})",
    )
    p.add_argument(
        "--scales",
        type=float,
        nargs="+",
        default=list(HairstyleConfig().cover_passes.scales),
        metavar="F",
        help="grow in passes with the radius scaled by each factor, each pass seeded only where the earlier "
        "ones left points uncovered (sparse parts of the cloud); '1' for one pass (default: "
        + " ".join(f"{f:g}" for f in HairstyleConfig().cover_passes.scales) + ")",
    )
    p.add_argument("--seed-order", choices=("confidence", "random"), default=d.seed_order, help="seed order")
    p.add_argument("--seed", type=int, default=d.seed, help="random seed (default 0)")
    head = p.add_mutually_exclusive_group()
    head.add_argument("--scalp", type=Path, help="scalp mesh .ply/.obj (instead of fitting the head)")
    head.add_argument(
        "--center",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="head centre, mm (no head fit; strands are oriented toward it)",
    )
    p.add_argument("--scalp-out", type=Path, help="write the fitted scalp mesh here (.ply/.obj)")
    add_json_option(p, "the summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Outcome:
    format_of(args.out)  # a bad output extension fails before the work
    cfg = CoverConfig(
        step=args.step,
        radius=args.radius,
        min_length=args.min_length,
        max_length=args.max_length,
        cover_radius=args.cover_radius,
        max_turn_deg=args.max_turn,
        min_coherence=args.min_coherence,
        min_neighbours=args.min_neighbours,
        seed_order=args.seed_order,
        seed=args.seed,
    )
    t0 = time.perf_counter()
    cloud = read_cloud(args.cloud)
    t_read = time.perf_counter() - t0

    t0 = time.perf_counter()
    head: HeadModel | None = None
    if args.scalp is not None:
        head, head_source = head_from_mesh(read_mesh(args.scalp)), f"from {args.scalp}"
    elif args.center is None:
        head, head_source = fit_head(cloud.points), "fitted"
    t_head = time.perf_counter() - t0
    if head is not None and args.scalp_out is not None:
        write_mesh(args.scalp_out, head.scalp)

    center = np.asarray(args.center, dtype=np.float64) if head is None else head.center
    result = grow_cover_passes(cloud, config=cfg, scales=tuple(args.scales), max_radius=HairstyleConfig().cover_passes.max_radius,
                               head_center=center, scalp=None if head is None else head.scalp)
    t0 = time.perf_counter()
    write_strands(args.out, result.strands)
    t_write = time.perf_counter() - t0

    lengths = result.strands.lengths()
    summary: dict[str, object] = {
        "output": str(args.out), "strands": result.strands.n_strands, "points": result.strands.n_points,
        "length_median_mm": float(np.median(lengths)) if lengths.size else 0.0,
        "cloud_points": len(cloud), "coverage": result.coverage, "cover_radius_mm": cfg.cover_radius,
        "seeds_tried": result.seeds_tried, "rounds": result.rounds, "scales": list(args.scales),
        "pass_strands": [n for _, n in result.passes],
        "seconds": {"read": t_read, "head": t_head, "grow": result.seconds, "write": t_write},
    }  # fmt: skip
    if head is not None:
        summary["head"] = {
            "source": head_source,
            "center_mm": [round(float(v), 2) for v in head.center],
            "radii_mm": [round(float(v), 2) for v in head.radii],
        }
    else:
        summary["head"] = {"source": "--center", "center_mm": [float(v) for v in center]}
    if args.json:
        return Outcome(summary)
    print(
        f"{args.out}: {result.strands.n_strands} cover strands, {result.strands.n_points} points "
        f"(median length {summary['length_median_mm']:.1f} mm)"
    )
    print(f"coverage {result.coverage:.1%} of {len(cloud)} cloud points (within {cfg.cover_radius:g} mm of a strand)")
    h = summary["head"]
    assert isinstance(h, dict)
    radii = f", semi-axes {h['radii_mm']} mm" if "radii_mm" in h else ""
    print(f"head ({h['source']}): centre {h['center_mm']} mm{radii}")
    print(
        f"time: read {t_read:.2f} s, head {t_head:.2f} s, grow {result.seconds:.2f} s "
        f"({result.seeds_tried} seeds, {result.rounds} rounds), write {t_write:.2f} s"
    )
    return Outcome(summary)
