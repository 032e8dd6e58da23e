"""``hairbooth synth <action>``: the synthetic studio (a subject with known hair).

Actions: ``styles`` (list hairstyles), ``hair`` (write a ground-truth hairstyle), ``cloud`` (write an
oriented point cloud of its visible outer layer with noise and outliers), ``head`` (write the head mesh
with its scalp label). ``shoot`` and ``preview`` come from :mod:`ui.commands.synth_shoot` when present.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ui.commands import synth_shoot

if TYPE_CHECKING:
    from hairfit.strands import StrandSet

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "synth",
        help="synthetic studio: ground-truth hairstyles, clouds, head mesh",
        description="The synthetic subject with known hair (mm, +y up, +z toward the face).",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True

    a = actions.add_parser("styles", help="list the procedural hairstyles", description="List the procedural hairstyles.")
    a.set_defaults(func=styles)

    a = actions.add_parser(
        "hair",
        help="write a ground-truth hairstyle",
        description="Grow a ground-truth hairstyle and write it (format by extension: .hair .data .ply .usda .usdc).",
    )
    _hair_args(a)
    a.add_argument("--out", type=Path, required=True, help="output hair file")
    a.add_argument("--preview", type=Path, default=None, help="also write a 3-view PNG preview here")
    a.set_defaults(func=hair)

    a = actions.add_parser(
        "cloud",
        help="write an oriented cloud of a hairstyle's visible layer",
        description="Grow a hairstyle, sample what stereo would see of it (visible outer layer, noise, outliers) "
        "and write an oriented-cloud PLY (x y z nx ny nz).",
    )
    _hair_args(a)
    a.add_argument(
        "--outliers", type=float, default=0.1, help="outlier fraction F = outliers/(inliers+outliers) in [0, 1) (default 0.1)"
    )
    a.add_argument(
        "--outlier-kind",
        choices=("random", "floaters", "stray", "skin", "structured"),
        default="random",
        help="what the outliers are. random (default): random orientations, half uniform in the box around head "
        "and hair, half on the visible face/neck/shoulders; floaters: straight 20-80 mm segments 5-30 mm outside "
        "the hair, oriented along themselves (stereo's depth bleeding of background edges at the silhouette); "
        "stray: long thin flyaway curves leaving the hair, oriented along themselves; skin: points on the visible "
        "face/neck/shoulders oriented by a smooth tangent texture field (brows, creases, clothing); "
        "structured: a third each of floaters, stray and skin",
    )
    a.add_argument("--points", type=int, default=100_000, help="total points (default 100000)")
    a.add_argument("--noise", type=float, default=0.5, help="position noise sigma per axis, mm (default 0.5)")
    a.add_argument("--orientation-noise", type=float, default=5.0, help="orientation noise, degrees (default 5)")
    a.add_argument("--out", type=Path, required=True, help="output cloud .ply")
    a.add_argument("--truth", type=Path, default=None, help="also write the ground-truth hairstyle here")
    a.add_argument("--head", type=Path, default=None, help="also write the head mesh here (.ply or .obj)")
    a.add_argument("--outlier-mask", type=Path, default=None, help="also write the per-point outlier flags (.npy, bool)")
    a.set_defaults(func=cloud)

    a = actions.add_parser(
        "head",
        help="write the head-and-shoulders mesh",
        description="Write the synthetic head mesh (.ply carries a per-vertex 'scalp' property, 1 on the scalp; .obj drops it).",
    )
    a.add_argument("--out", type=Path, required=True, help="output mesh (.ply or .obj)")
    a.add_argument("--resolution", type=float, default=4.0, help="polygonization cell size, mm, 1..20 (default 4)")
    a.set_defaults(func=head)

    synth_shoot.add_actions(actions)  # shoot, preview, calibration-target: the virtual rig's actions


def _hair_args(a: argparse.ArgumentParser) -> None:
    a.add_argument("--style", required=True, help="hairstyle name (see 'hairbooth synth styles')")
    a.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    a.add_argument("--strands", type=int, default=25_000, help="number of strands (default 25000)")


def styles(args: argparse.Namespace) -> int:
    from studio.styles import describe_styles

    rows = describe_styles()
    width = max(len(n) for n, _ in rows)
    for name, text in rows:
        print(f"{name:<{width}}  {text}")
    return 0


def _grow(args: argparse.Namespace) -> StrandSet:
    from studio.styles import generate_style

    t0 = time.perf_counter()
    strands = generate_style(args.style, n_strands=args.strands, seed=args.seed)
    log.info("grew %s in %.1f s", args.style, time.perf_counter() - t0)
    return strands


def hair(args: argparse.Namespace) -> int:
    from hairfit.formats import format_of, write_strands

    format_of(args.out)  # fail on a bad extension before growing
    strands = _grow(args)
    write_strands(args.out, strands)
    if args.preview is not None:
        from studio.styles import preview_style_png

        preview_style_png(strands, None, args.preview, title=f"{args.style} seed {args.seed}")
    lengths = strands.lengths()
    print(
        f"{args.out}: {args.style!r} seed {args.seed}: {strands.n_strands} strands, {strands.n_points} points, "
        f"lengths {lengths.min():.0f}-{lengths.max():.0f} mm ({format_of(args.out)})"
    )
    return 0


def cloud(args: argparse.Namespace) -> int:
    import numpy as np

    from hairfit.cloud import write_cloud
    from hairfit.formats import format_of, write_strands
    from hairfit.mesh import write_mesh
    from studio.cloud_sampler import FLOATER, SKIN_FIELD, STRAY, outlier_kind_config, sample_cloud
    from studio.errors import StudioError
    from studio.head import default_head

    if args.out.suffix.lower() != ".ply":
        raise StudioError(f"{args.out}: the cloud is written as PLY; use a .ply name")
    if args.truth is not None:
        format_of(args.truth)
    if args.head is not None and args.head.suffix.lower() not in (".ply", ".obj"):
        raise StudioError(f"{args.head}: the head mesh is written as .ply or .obj")
    # validate the sampler's ranges before the (slower) growth
    if not 0 <= args.outliers < 1:
        raise StudioError(f"outlier fraction must be in [0, 1), got {args.outliers}")
    strands = _grow(args)
    sample = sample_cloud(
        strands,
        default_head(),
        n_points=args.points,
        position_noise_mm=args.noise,
        orientation_noise_deg=args.orientation_noise,
        outliers=args.outliers,
        rng=args.seed,
        config=outlier_kind_config(args.outlier_kind),
    )
    write_cloud(args.out, sample.cloud)
    if args.truth is not None:
        write_strands(args.truth, strands)
    if args.head is not None:
        write_mesh(args.head, default_head().mesh())
    if args.outlier_mask is not None:
        np.save(args.outlier_mask, sample.is_outlier)
    n_out = int(sample.is_outlier.sum())
    counts = np.bincount(sample.kind, minlength=SKIN_FIELD + 1)
    oriented = ", ".join(
        f"{counts[c]} {name}" for c, name in ((FLOATER, "floater"), (STRAY, "stray"), (SKIN_FIELD, "skin field")) if counts[c]
    )
    print(
        f"{args.out}: {len(sample.cloud)} points ({n_out} outliers, F={n_out / max(len(sample.cloud), 1):.3f}"
        f"{'; ' + oriented if oriented else ''}) of {args.style!r} seed {args.seed}"
    )
    return 0


def head(args: argparse.Namespace) -> int:
    from hairfit.mesh import write_mesh
    from studio.errors import StudioError
    from studio.head import default_head

    if args.out.suffix.lower() not in (".ply", ".obj"):
        raise StudioError(f"{args.out}: the head mesh is written as .ply or .obj")
    mesh = default_head().mesh(resolution_mm=args.resolution)
    write_mesh(args.out, mesh)
    n_scalp = int(mesh.vertex_labels["scalp"].sum())
    print(f"{args.out}: {mesh.vertices.shape[0]} vertices, {mesh.faces.shape[0]} faces, {n_scalp} scalp vertices")
    return 0
