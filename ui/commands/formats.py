"""``hairbooth convert IN OUT`` and ``hairbooth info FILE``: hair files in any known format."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from hairfit.formats import FORMATS, bind_groom, default_frame, format_of, read_strands, write_groom
from hairfit.formats.groom import UNITS, UPS
from hairfit.mesh import read_mesh
from ui.commands import Outcome, add_json_option


def register(sub: argparse._SubParsersAction) -> None:
    known = ", ".join(FORMATS)
    p = sub.add_parser("convert", help="convert a hair file to another format (by extension)",
                       description=f"Convert between hair formats, chosen by extension ({known}).")
    p.add_argument("input", type=Path, help="input hair file")
    p.add_argument("output", type=Path, help="output hair file")
    p.add_argument("--scalp", type=Path, metavar="MESH",
                   help="the scalp or head mesh (.ply/.obj, mm) the strands grow from: USD and Alembic carry it, "
                        "with each strand's root UV and position on it")
    p.add_argument("--units", choices=list(UNITS), help="units of the file written (default: m for .abc, else mm; cm for Unreal)")
    p.add_argument("--up", choices=list(UPS), help="up axis of the file written (default y; z for Blender/Unreal frames)")
    add_json_option(p, "the file written, its counts and the timings")
    p.set_defaults(func=convert)

    p = sub.add_parser("info", help="summarize a hair file", description=f"Summarize a hair file ({known}).")
    p.add_argument("file", type=Path, help="hair file")
    add_json_option(p, "the summary")
    p.set_defaults(func=info)


def convert(args: argparse.Namespace) -> Outcome:
    format_of(args.output)  # fail on a bad output extension before reading a large input
    t0 = time.perf_counter()
    strands = read_strands(args.input)
    scalp = read_mesh(args.scalp) if args.scalp is not None else None
    t1 = time.perf_counter()
    groom = bind_groom(strands, scalp)
    write_groom(args.output, groom, units=args.units, up=args.up)
    t2 = time.perf_counter()
    base = default_frame(args.output)
    units, up = args.units or base.units, args.up or base.up
    print(f"{args.output}: {strands.n_strands} strands, {strands.n_points} points ({format_of(args.output)}, {units}, "
          f"+{up} up" + (f", rooted on {args.scalp.name}" if scalp is not None else "") + ")")
    return Outcome({"input": str(args.input), "output": str(args.output), "format": format_of(args.output),
                    "strands": strands.n_strands, "points": strands.n_points, "units": units, "up": up,
                    "scalp": str(args.scalp) if scalp is not None else None,
                    "guides": 0 if groom.guides is None else len(groom.guides), "bytes": args.output.stat().st_size,
                    "seconds": {"read": round(t1 - t0, 3), "write": round(t2 - t1, 3)}})


def summary(path: Path) -> dict[str, Any]:
    strands = read_strands(path)
    lengths = strands.lengths()
    counts = strands.counts
    out: dict[str, Any] = {
        "file": str(path), "format": format_of(path), "strands": strands.n_strands, "points": strands.n_points,
        "attributes": [n for n in ("thickness", "transparency", "color") if getattr(strands, n) is not None],
    }  # fmt: skip
    if strands.n_strands:
        lo, hi = strands.bounds()
        out.update({
            "points_per_strand": {"min": int(counts.min()), "median": float(np.median(counts)), "max": int(counts.max())},
            "length_mm": {"min": float(lengths.min()), "median": float(np.median(lengths)), "max": float(lengths.max()),
                          "total": float(lengths.sum())},
            "bounds_mm": {"min": [round(float(v), 3) for v in lo], "max": [round(float(v), 3) for v in hi]},
        })  # fmt: skip
    return out


def info(args: argparse.Namespace) -> Outcome:
    s = summary(args.file)
    if args.json:
        return Outcome(s)
    print(f"{s['file']}: {s['format']}")
    print(f"  strands {s['strands']}, points {s['points']}, attributes: {', '.join(s['attributes']) or 'none'}")
    if s["strands"]:
        pps, ln, bb = s["points_per_strand"], s["length_mm"], s["bounds_mm"]
        print(f"  points per strand: min {pps['min']}, median {pps['median']:g}, max {pps['max']}")
        print(f"  length mm: min {ln['min']:.1f}, median {ln['median']:.1f}, max {ln['max']:.1f}, total {ln['total']:.0f}")
        print(f"  bounds mm: {bb['min']} .. {bb['max']}")
    return Outcome(s)
