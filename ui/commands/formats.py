"""``hairbooth convert IN OUT`` and ``hairbooth info FILE``: hair files in any known format."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from hairfit.formats import FORMATS, format_of, read_strands, write_strands


def register(sub: argparse._SubParsersAction) -> None:
    known = ", ".join(FORMATS)
    p = sub.add_parser("convert", help="convert a hair file to another format (by extension)",
                       description=f"Convert between hair formats, chosen by extension ({known}).")
    p.add_argument("input", type=Path, help="input hair file")
    p.add_argument("output", type=Path, help="output hair file")
    p.set_defaults(func=convert)

    p = sub.add_parser("info", help="summarize a hair file", description=f"Summarize a hair file ({known}).")
    p.add_argument("file", type=Path)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=info)


def convert(args: argparse.Namespace) -> int:
    format_of(args.output)  # fail on a bad output extension before reading a large input
    strands = read_strands(args.input)
    write_strands(args.output, strands)
    print(f"{args.output}: {strands.n_strands} strands, {strands.n_points} points ({format_of(args.output)})")
    return 0


def summary(path: Path) -> dict[str, object]:
    strands = read_strands(path)
    lengths = strands.lengths()
    counts = strands.counts
    out: dict[str, object] = {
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


def info(args: argparse.Namespace) -> int:
    s = summary(args.file)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{s['file']}: {s['format']}")
    print(f"  strands {s['strands']}, points {s['points']}, attributes: {', '.join(s['attributes']) or 'none'}")
    if s["strands"]:
        pps, ln, bb = s["points_per_strand"], s["length_mm"], s["bounds_mm"]
        print(f"  points per strand: min {pps['min']}, median {pps['median']:g}, max {pps['max']}")
        print(f"  length mm: min {ln['min']:.1f}, median {ln['median']:.1f}, max {ln['max']:.1f}, total {ln['total']:.0f}")
        print(f"  bounds mm: {bb['min']} .. {bb['max']}")
    return 0
