"""``hairbooth simulate``: example-strand databases from Super-Helix statics (Hu et al. 2014, §4).

Examples::

    hairbooth simulate --curvature 0.03 --stiffness 1.0 --twist 0 --phi 16 --lengths 16 --out db.hair
    hairbooth simulate --curvature 0.05 --out db.hair --preview db.png
    hairbooth simulate --grid --out DIR [--preview DIR]      # the paper's 18 databases

A hair-file ``--out`` gets a ``.json`` sidecar with the parameters and per-example data; ``--out x.npz``
writes the single-file cache format instead. Databases are cached by a hash of their parameters
(``--cache-dir``, default ``$HAIRBOOTH_CACHE/examples`` or ``~/.cache/hairbooth/examples``). Progress goes
to stderr; ``--json`` prints each database's figures and the files written as one JSON object.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from hairfit.errors import ParameterError
from hairfit.examples import DatabaseParams, ExampleDatabase, grid_params, load_or_simulate, save_database
from ui.commands import Outcome, add_json_option
from ui.progress import ProgressDisplay

#: the paper's reported time for one 256-example database, seconds (≈ 5 min)
PAPER_SECONDS = 300.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate example-strand databases (Super-Helix statics)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--curvature", type=float, default=None, help="natural curvature kappa1^0, 1/mm (default 0.03)")
    p.add_argument("--stiffness", type=float, default=None, help="stiffness k (default 1.0)")
    p.add_argument("--twist", type=float, default=0.0, help="natural twist tau^0, 1/mm (default 0)")
    p.add_argument("--phi", type=int, default=16, help="samples of the frame rotation phi in [0, 2pi) (default 16)")
    p.add_argument("--lengths", type=int, default=16, help="samples of the strand length (default 16)")
    p.add_argument("--length-min", type=float, default=100.0, help="shortest strand, mm (default 100)")
    p.add_argument("--length-max", type=float, default=400.0, help="longest strand, mm (default 400)")
    p.add_argument("--radius", type=float, default=95.0, help="head sphere radius, mm (default 95)")
    p.add_argument("--elements", type=int, default=10, help="helical elements per strand (default 10)")
    p.add_argument(
        "--boundary",
        choices=("auto", "sphere", "cylinder"),
        default="auto",
        help="collision body: auto = sphere for short strands, extruded cylinder for long ones",
    )
    p.add_argument("--grid", action="store_true", help="all 18 databases (curvature 0.01..0.06 x stiffness 1.0/1.5/2.0)")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output database (.hair/.data/.ply/.usda/.usdc + .json sidecar, or .npz); with --grid a directory",
    )
    p.add_argument("--format", default=".hair", help="with --grid: extension of the files in --out (default .hair)")
    p.add_argument("--preview", type=Path, default=None, help="contact-sheet PNG; with --grid a directory of PNGs")
    p.add_argument("--tile", type=int, default=96, help="preview tile size in pixels (default 96)")
    p.add_argument("--cache-dir", type=Path, default=None, help="cache directory (default $HAIRBOOTH_CACHE/examples)")
    p.add_argument("--no-cache", action="store_true", help="always simulate; neither read nor write the cache")
    add_json_option(p, "each database's figures and the files written")
    p.set_defaults(func=simulate)


def _params(args: argparse.Namespace, **override: float) -> dict[str, Any]:
    """The :class:`DatabaseParams` fields these options set (floats, ints and the boundary name), plus ``override``."""
    return {
        "twist": args.twist,
        "n_phi": args.phi,
        "n_lengths": args.lengths,
        "length_min": args.length_min,
        "length_max": args.length_max,
        "radius": args.radius,
        "n_elements": args.elements,
        "boundary": args.boundary,
        **override,
    }


def _figures(db: ExampleDatabase, cached: bool, seconds: float, written: list[Path]) -> dict[str, object]:
    """One database's figures for ``--json``."""
    return {"name": db.params.name(), "examples": len(db), "from_cache": cached,
            "simulation_s": None if cached else round(db.seconds, 3),
            "max_penetration_mm": float(db.penetration.max(initial=0.0)), "total_s": round(seconds, 3),
            "written": [str(p) for p in written]}


def _report(db: ExampleDatabase, cached: bool, seconds: float) -> str:
    how = (
        "from cache"
        if cached
        else f"simulated in {db.seconds:.2f} s ({PAPER_SECONDS / max(db.seconds, 1e-9):.0f}x faster than the paper's ~300 s)"
    )
    pen = float(db.penetration.max(initial=0.0))
    return f"{db.params.name()}: {len(db)} examples {how}; max penetration {pen:.3f} mm; {seconds:.2f} s total"


def simulate(args: argparse.Namespace) -> Outcome:
    if args.tile < 32:
        raise ParameterError(f"--tile must be at least 32 pixels, got {args.tile}")
    cache = {"cache_dir": args.cache_dir, "use_cache": not args.no_cache}
    if args.grid:
        if args.curvature is not None or args.stiffness is not None:
            raise ParameterError("--grid sets curvature and stiffness itself; drop --curvature/--stiffness")
        if args.out is not None and args.out.suffix:
            raise ParameterError(f"with --grid, --out names a directory, got {args.out}")
        ext = args.format if args.format.startswith(".") else f".{args.format}"
        if ext.lower() != ".npz":
            from hairfit.formats import format_of

            format_of(f"x{ext}")
        plist = grid_params(**_params(args))
        for d in (args.out, args.preview):
            if d is not None:
                d.mkdir(parents=True, exist_ok=True)
        t_all = time.perf_counter()
        simulated = 0.0
        databases = []
        with ProgressDisplay() as show:
            for i, params in enumerate(plist):
                show("grid", i / len(plist), params.name())
                t0 = time.perf_counter()
                db, cached = load_or_simulate(params, **cache)
                simulated += 0.0 if cached else db.seconds
                written: list[Path] = []
                if args.out is not None:
                    written += save_database(db, args.out / f"{params.name()}{ext}")
                if args.preview is not None:
                    from hairfit.simpreview import save_preview

                    written.append(save_preview(args.preview / f"{params.name()}.png", db, tile=args.tile))
                print(_report(db, cached, time.perf_counter() - t0))
                databases.append(_figures(db, cached, time.perf_counter() - t0, written))
            show("grid", 1.0, f"{len(plist)} databases")
        total = time.perf_counter() - t_all
        print(
            f"grid: {len(plist)} databases in {total:.1f} s "
            f"(simulation {simulated:.1f} s; paper ~{len(plist) * PAPER_SECONDS:.0f} s)"
        )
        return Outcome({"databases": databases, "total_s": round(total, 3), "simulation_s": round(simulated, 3)})
    if args.preview is not None and args.preview.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ParameterError(f"--preview must name a .png or .jpg file, got {args.preview}")
    if args.out is not None and args.out.suffix.lower() != ".npz":
        from hairfit.formats import format_of

        format_of(args.out)  # a bad extension fails before the simulation
    params = DatabaseParams(
        **_params(
            args,
            curvature=0.03 if args.curvature is None else args.curvature,
            stiffness=1.0 if args.stiffness is None else args.stiffness,
        )
    )
    t0 = time.perf_counter()
    with ProgressDisplay() as show:
        show("simulate", 0.0, params.name())
        db, cached = load_or_simulate(params, **cache)
        show("simulate", 1.0, "from cache" if cached else f"simulated in {db.seconds:.1f} s")
    written = []
    if args.out is not None:
        written += save_database(db, args.out)
    if args.preview is not None:
        from hairfit.simpreview import save_preview

        written.append(save_preview(args.preview, db, tile=args.tile))
    print(_report(db, cached, time.perf_counter() - t0))
    for path in written:
        print(f"wrote {path}")
    return Outcome({"databases": [_figures(db, cached, time.perf_counter() - t0, written)],
                    "total_s": round(time.perf_counter() - t0, 3)})
