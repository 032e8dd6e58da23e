"""``hairbooth synth shoot`` and ``hairbooth synth preview``: render a synthetic 66-camera shoot, draw a contact sheet.

The ``synth`` command module calls :func:`add_actions` with its actions sub-parsers.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from ui.progress import ProgressDisplay

log = logging.getLogger(__name__)


def add_actions(actions: argparse._SubParsersAction) -> None:
    """Add the ``shoot`` and ``preview`` actions to the ``synth`` sub-subparser."""
    p = actions.add_parser(
        "shoot",
        help="render a synthetic shoot of a procedural hairstyle from the virtual rig",
        description="Grow a hairstyle on the synthetic head, render it from the virtual 66-camera rig (864x1296 portrait, "
        "30 mm on APS-C) and write a shoot folder: images/, calibration/ (COLMAP), plates/, truth/, manifest.json.",
    )
    p.add_argument("--style", required=True, help="style name (see the synth style list)")
    p.add_argument("--seed", type=int, default=0, help="seed of the hair, rig jitter and sensor noise (default 0)")
    p.add_argument("--out", type=Path, required=True, help="shoot folder to create")
    p.add_argument("--cameras", type=int, default=66, help="number of cameras (default 66)")
    p.add_argument("--strands", type=int, default=30000, help="number of strands (default 30000)")
    p.add_argument(
        "--msaa",
        type=int,
        default=0,
        choices=(0, 4),
        help="multisample anti-aliasing of the head/body mesh silhouettes (default 0: fastest; 4 costs ~0.13 CPU-s "
        "per view); strands are always anti-aliased",
    )
    p.add_argument(
        "--texture",
        default="plain",
        choices=("plain", "textured"),
        help="booth photos: plain (flat backdrop, clothes and skin; the default) or textured (wall panels of fabric, "
        "wood grain and brushed stripes crossed by high-contrast strips, a striped shirt with a ribbed collar, brows "
        "and pores: the oriented texture a real booth photo holds); seeded by --seed, the clean plates match",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing shoot folder's manifest")
    p.set_defaults(func=shoot)

    p = actions.add_parser(
        "preview",
        help="draw a contact sheet of every view of a shoot",
        description="Validate a shoot folder and draw all its views into one PNG grid; prints the PNG path.",
    )
    p.add_argument("shoot_dir", type=Path, help="shoot folder")
    p.add_argument("--out", type=Path, default=None, help="PNG path (default: SHOOT_DIR/contact_sheet.png)")
    p.add_argument("--columns", type=int, default=11, help="thumbnails per row (default 11)")
    p.set_defaults(func=preview)


def shoot(args: argparse.Namespace) -> int:
    from studio.head import default_head
    from studio.render import StudioLook, StudioTextures
    from studio.shoot import write_synthetic_shoot
    from studio.styles import generate_style

    look = StudioLook(texture=StudioTextures(kind=args.texture, seed=args.seed))

    with ProgressDisplay() as show:
        t0 = time.perf_counter()
        show("hair", 0.0, f"{args.style!r}, {args.strands} strands")
        strands = generate_style(args.style, n_strands=args.strands, seed=args.seed)
        mesh = default_head().mesh(resolution_mm=6.0)
        t1 = time.perf_counter()
        show("hair", 1.0)
        show("render", 0.0, f"{args.cameras} views")
        out = write_synthetic_shoot(
            args.out,
            strands,
            mesh,
            seed=args.seed,
            n_cameras=args.cameras,
            samples=args.msaa,
            studio=look,
            exist_ok=args.force,
            shoot_id=f"synthetic-{args.style}-seed{args.seed}",
        )
        t2 = time.perf_counter()
        show("render", 1.0)
    print(
        f"{out}: {args.cameras} views of {args.style!r} ({strands.n_strands} strands, {args.texture} booth); "
        f"hair {t1 - t0:.1f} s, render {t2 - t1:.1f} s"
    )
    return 0


def preview(args: argparse.Namespace) -> int:
    from studio.shoot import contact_sheet

    png = args.out or (args.shoot_dir / "contact_sheet.png")
    print(contact_sheet(args.shoot_dir, png, columns=args.columns))
    return 0
