"""Benchmark: automatic hair segmentation vs the synthetic ground-truth masks, every style, with and without plates.

For each style a small synthetic shoot (``--cameras`` views, 30k strands) is rendered once and cached (in
``--shoots``, default ``$HAIRBOOTH_CACHE/bench-shoots`` or ``~/.cache/hairbooth/bench-shoots``); every view is
segmented with its clean plate and without, on ``--workers`` threads. Prints per style the pooled IoU
(sum of intersections / sum of unions over the views), the per-view IoUs and the worst view, then the
segmentation speed (s/view with both cores, and what a 66-view shoot would take). ``--texture textured``
renders the textured booth (:class:`studio.render.StudioTextures`: patterned wall panels and strips, a striped
shirt, brows) instead of the plain one; ``backdrop`` textures the booth only (the subject plain), ``subject``
the clothes and skin only (before the plain booth), to tell which part the segmentation meets badly;
``--backdrop-contrast`` sets the wall's and floor's texture amplitude (``StudioTextures.backdrop_contrast``).
Figures only, no assertions.

    .venv/bin/python benchmarks/bench_segment.py [--styles wavy,curly] [--cameras 6] [--seed 2] [--shoots DIR]
        [--texture plain|textured|backdrop|subject] [--backdrop-contrast 0.35]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from recon.segment import mask_iou, segment_hairs
from recon.shoot import Shoot, load_shoot

STYLES = ("short_straight", "long_straight", "wavy", "curly", "layered", "ponytail")
#: --texture: the booth's StudioTextures settings by name (the booth and the subject textured, or one of them)
TEXTURES = {
    "plain": {"kind": "plain"},
    "textured": {"kind": "textured"},
    "backdrop": {"kind": "textured", "clothes_contrast": 0.0, "skin_contrast": 0.0, "brows": 0.0},
    "subject": {"kind": "textured", "backdrop_contrast": 0.0, "backdrop_strips": 0},
}


def default_cache() -> Path:
    root = os.environ.get("HAIRBOOTH_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "hairbooth") / "bench-shoots"


def ensure_shoot(cache: Path, style: str, *, cameras: int, seed: int, strands: int = 30000, texture: str = "plain",
                 contrast: float | None = None) -> Shoot:  # fmt: skip
    """The cached synthetic shoot of ``style`` (rendered on first use: about 3 s a view on 2 cores)."""
    from studio.head import default_head
    from studio.render import StudioLook, StudioTextures
    from studio.shoot import write_synthetic_shoot
    from studio.styles import generate_style

    settings = dict(TEXTURES[texture])
    name = f"{style}-{cameras}cam-seed{seed}-{strands}" + ("" if texture == "plain" else f"-{texture}")
    if contrast is not None and texture != "plain":
        settings["backdrop_contrast"] = contrast
        name += f"-contrast{contrast:g}"
    out = cache / name
    if not (out / "manifest.json").is_file():
        t = time.perf_counter()
        hair = generate_style(style, n_strands=strands, seed=seed)
        look = StudioLook(texture=StudioTextures(seed=seed, **settings))
        write_synthetic_shoot(out, hair, default_head().mesh(resolution_mm=6.0), seed=seed, n_cameras=cameras, studio=look,
                              exist_ok=True)  # fmt: skip
        print(f"  (rendered {out.name} in {time.perf_counter() - t:.0f} s)")
    return load_shoot(out, verify_checksums=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--styles", default=",".join(STYLES))
    ap.add_argument("--cameras", type=int, default=6)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--shoots", type=Path, default=None, help="shoot cache folder")
    ap.add_argument("--texture", choices=tuple(TEXTURES), default="plain", help="booth texture (default plain)")
    ap.add_argument("--backdrop-contrast", type=float, default=None, help="the textured backdrop's amplitude (default 0.35)")
    args = ap.parse_args()
    cache = args.shoots or default_cache()
    cache.mkdir(parents=True, exist_ok=True)

    print(f"segmentation IoU vs ground truth ({args.cameras} views per style, seed {args.seed}, {args.texture} booth); "
          "pooled = Σ∩ / Σ∪")  # fmt: skip
    n_views = 0
    seconds = {"plate": 0.0, "none": 0.0}
    cpu = {"plate": 0.0, "none": 0.0}
    pooled_all: dict[str, list[float]] = {"plate": [], "none": []}
    for style in args.styles.split(","):
        shoot = ensure_shoot(cache, style, cameras=args.cameras, seed=args.seed, texture=args.texture,
                             contrast=args.backdrop_contrast)  # fmt: skip
        images = [shoot.read_image(c) for c in shoot.cameras]
        plates = [shoot.read_plate(c) for c in shoot.cameras]
        truths = [shoot.read_mask(c) for c in shoot.cameras]
        n_views += len(images)
        for key, pl in (("plate", plates), ("none", None)):
            t, c = time.perf_counter(), time.process_time()
            masks = segment_hairs(images, pl, workers=args.workers)
            seconds[key] += time.perf_counter() - t
            cpu[key] += time.process_time() - c
            ious = [mask_iou(m, g) for m, g in zip(masks, truths, strict=True)]
            inter = sum(int(np.count_nonzero(m & g)) for m, g in zip(masks, truths, strict=True))
            union = sum(int(np.count_nonzero(m | g)) for m, g in zip(masks, truths, strict=True))
            pooled_all[key].append(inter / union)
            label = "with plates   " if key == "plate" else "without plates"
            print(
                f"  {style:15s} {label} pooled IoU {inter / union:.3f}  worst view {min(ious):.3f}  "
                f"views {' '.join(f'{v:.2f}' for v in ious)}"
            )
    for key, label in (("plate", "with plates"), ("none", "without plates")):
        print(f"  all styles {label}: mean of pooled IoU {np.mean(pooled_all[key]):.3f}, lowest style {min(pooled_all[key]):.3f}")
    for key, label in (("plate", "with plates"), ("none", "without plates")):
        per = seconds[key] / n_views
        print(
            f"segmentation speed {label}: {per:.2f} s/view on {args.workers} threads -> {66 * per:.0f} s for a 66-view shoot; "
            f"CPU {cpu[key] / n_views:.2f} s/view ({66 * cpu[key] / n_views / args.workers:.0f} s a shoot on idle cores)"
        )
    print(f"(load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
