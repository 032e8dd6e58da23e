"""Benchmark: render 66 views of a 30k-strand style with the GL renderer (issue target: <= 60 s on 2 cores).

Measures (1) the bare renderer — upload once, then 66 draws with read-back of the photo, mask, orientation
and depth — and (2) the whole synthetic shoot (renders + clean plates + noise + JPEG + truth PNGs + checksums
+ manifest), and prints each figure with its ratio to the 60 s budget. Style growth and head meshing are
timed separately (not part of the budget). Prints figures only (no assertions).

    .venv/bin/python benchmarks/bench_render.py [--style wavy] [--strands 30000] [--cameras 66] [--msaa 0]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from hwmocks.studio.head import default_head
from hwmocks.studio.render import HairRenderer
from hwmocks.studio.rig import IMAGE_HEIGHT, IMAGE_WIDTH, make_rig
from hwmocks.studio.shoot import write_synthetic_shoot
from hwmocks.studio.styles import generate_style

BUDGET_S = 60.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--style", default="wavy")
    ap.add_argument("--strands", type=int, default=30000)
    ap.add_argument("--cameras", type=int, default=66)
    ap.add_argument("--msaa", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-shoot", action="store_true", help="only time the bare renderer")
    args = ap.parse_args()

    t = time.perf_counter()
    strands = generate_style(args.style, n_strands=args.strands, seed=args.seed)
    mesh = default_head().mesh(resolution_mm=6.0)
    t_prep = time.perf_counter() - t
    print(
        f"scene: {args.style!r}, {strands.n_strands} strands, {strands.n_points} points, mesh {mesh.faces.shape[0]} faces "
        f"(prepared in {t_prep:.1f} s, not counted)"
    )
    rig = make_rig(seed=args.seed, n_cameras=args.cameras)

    t = time.perf_counter()
    with HairRenderer(strands, mesh, width=IMAGE_WIDTH, height=IMAGE_HEIGHT, samples=args.msaa, seed=args.seed) as r:
        t_setup = time.perf_counter() - t
        t = time.perf_counter()
        hair_px = 0
        for cam in rig.cameras:
            hair_px += int(r.render(cam.camera, cam.image).mask.sum())
        t_views = time.perf_counter() - t
        segs = r.n_hair_segments
    total = t_setup + t_views
    print(
        f"renderer ({r.samples} MSAA samples, {segs} line segments after simplification): setup {t_setup:.2f} s, "
        f"{len(rig)} views {t_views:.2f} s ({t_views / len(rig):.3f} s/view, mean {hair_px / len(rig):.0f} hair px/view)"
    )
    print(f"  bare renderer total {total:.1f} s  ratio to {BUDGET_S:.0f} s budget: {total / BUDGET_S:.2f}")
    if args.skip_shoot:
        return
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        write_synthetic_shoot(Path(tmp) / "shoot", strands, mesh, seed=args.seed, n_cameras=args.cameras, samples=args.msaa)
        t_shoot = time.perf_counter() - t
        size = sum(p.stat().st_size for p in (Path(tmp) / "shoot").rglob("*") if p.is_file())
    print(
        f"full synthetic shoot ({len(rig)} views + plates + truth, {size / 1e6:.0f} MB): {t_shoot:.1f} s "
        f"({t_shoot / len(rig):.3f} s/view)  ratio to {BUDGET_S:.0f} s budget: {t_shoot / BUDGET_S:.2f}"
    )


if __name__ == "__main__":
    main()
