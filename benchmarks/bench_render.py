"""Benchmark: render 66 views of a 30k-strand style (issue target: <= 60 s on the 2-core machine).

Measures (0) where a view's time goes — CPU ms per view of each stage, on one thread, over a few views:
mesh pass (GL draw + read-back, with the backdrop), hair (projection, culling, shading, binning, scan
conversion), clean plate, develop (blur, noise, sRGB), JPEG, truth PNGs (mask, orientation), checksum; (1) the
bare renderer — set-up once, then 66 views of anti-aliased strands over the mesh with the read-back of the
photo, mask, orientation and depth, drawn as the shoot draws them (one view per core at a time) — and (2) the
whole synthetic shoot write (renders + clean plates + noise + JPEG + truth PNGs + checksums + manifest), the
figure the target is about. (1) and (2) are printed as wall time, with its ratio to the 60 s budget, and as
the CPU time of the process (all its threads): the machine is shared, so the wall time depends on the load
(the load average is printed with it), the CPU time much less. Style growth, head meshing and the one-time
numba compilation (cached on disk after the first run) are timed separately and not counted. Prints figures
only (no assertions).

``--texture textured`` renders the textured booth (:class:`studio.render.StudioTextures`) instead of the plain one.

    .venv/bin/python benchmarks/bench_render.py [--style wavy] [--strands 30000] [--cameras 66] [--msaa 0] [--stages 6]
        [--texture plain|textured]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numba
import numpy as np

from hairfit.strands import StrandSet
from recon.shoot import encode_orientation
from studio.camera import develop, encode_jpeg
from studio.head import default_head
from studio.render import HairRenderer, StudioLook, StudioTextures
from studio.rig import IMAGE_HEIGHT, IMAGE_WIDTH, make_rig
from studio.shoot import write_synthetic_shoot
from studio.styles import generate_style

BUDGET_S = 60.0


class Clock:
    """Wall and process CPU time since construction."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def read(self) -> tuple[float, float]:
        return time.perf_counter() - self.wall, time.process_time() - self.cpu


def load() -> str:
    return "load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())


def warm_up(mesh, rig, msaa: int) -> float:
    """Compile (or load from the on-disk cache) every numba kernel on a tiny scene; returns the wall seconds."""
    clock = Clock()
    pts = np.random.default_rng(0).normal(size=(40, 3)).astype(np.float32) * 60
    cam = rig.cameras[0]
    with HairRenderer(StrandSet.from_counts(pts, [10] * 4), mesh, width=IMAGE_WIDTH, height=IMAGE_HEIGHT, samples=msaa) as r:
        develop(r.render(cam.camera, cam.image).linear, rng=np.random.default_rng(0))
    return clock.read()[0]


def stages(renderer: HairRenderer, cams: list, seed: int) -> dict[str, float]:
    """CPU seconds per view of each stage of a shoot's view, on one thread (the shoot runs one view per core)."""
    studio = renderer.studio
    total: dict[str, float] = {}
    last = [time.process_time()]

    def lap(name: str) -> None:
        now = time.process_time()
        total[name] = total.get(name, 0.0) + now - last[0]
        last[0] = now

    renderer.render(cams[0].camera, cams[0].image, threads=1)  # first use: buffers, GL shader compilation
    for cam in cams:
        c, i = cam.camera, cam.image
        last[0] = time.process_time()
        renderer.render(c, i, hair=False, threads=1)
        lap("mesh pass + backdrop")
        view = renderer.render(c, i, threads=1)
        lap("full render (mesh + hair)")
        plate = renderer.render_plate(c, i, threads=1)
        lap("clean plate")
        photo = develop(view.linear, rng=np.random.default_rng([seed, cam.position]), studio=studio)
        lap("develop photo")
        jpg = encode_jpeg(photo, quality=studio.jpeg_quality)
        lap("JPEG photo")
        encode_jpeg(
            develop(plate, rng=np.random.default_rng([seed, cam.position, 1]), studio=studio), quality=studio.jpeg_quality
        )
        lap("develop + JPEG plate")
        cv2.imencode(".png", np.where(view.mask, 255, 0).astype(np.uint8))
        lap("mask PNG")
        cv2.imencode(".png", encode_orientation(view.angle, view.valid))
        lap("orientation PNG")
        hashlib.sha256(jpg).hexdigest()
        lap("sha256")
    per_view = {k: v / len(cams) for k, v in total.items()}
    # the shoot renders each view once: the full render stands for mesh pass + hair
    per_view["one shoot view, all stages"] = sum(v for k, v in per_view.items() if k != "mesh pass + backdrop")
    per_view["hair (full render - mesh pass)"] = per_view["full render (mesh + hair)"] - per_view["mesh pass + backdrop"]
    return per_view


def bare(renderer: HairRenderer, cams: list) -> int:
    """Render every camera, one view per core at a time as the shoot does; returns the hair pixels seen."""
    with ThreadPoolExecutor(max_workers=max(1, numba.get_num_threads())) as pool:
        return sum(pool.map(lambda cam: int(renderer.render(cam.camera, cam.image, threads=1).mask.sum()), cams))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--style", default="wavy")
    ap.add_argument("--strands", type=int, default=30000)
    ap.add_argument("--cameras", type=int, default=66)
    ap.add_argument("--msaa", type=int, default=0, help="MSAA samples of the mesh pass (strands are always anti-aliased)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-shoot", action="store_true", help="only time the bare renderer")
    ap.add_argument("--skip-bare", action="store_true", help="only time the full shoot write")
    ap.add_argument("--stages", type=int, default=6, help="views to time stage by stage, on one thread (0: none)")
    ap.add_argument("--texture", choices=("plain", "textured"), default="plain", help="booth texture (default plain)")
    args = ap.parse_args()
    look = StudioLook(texture=StudioTextures(kind=args.texture, seed=args.seed))

    clock = Clock()
    strands = generate_style(args.style, n_strands=args.strands, seed=args.seed)
    mesh = default_head().mesh(resolution_mm=6.0)
    rig = make_rig(seed=args.seed, n_cameras=args.cameras)
    print(
        f"scene: {args.style!r}, {strands.n_strands} strands, {strands.n_points} points, mesh {mesh.faces.shape[0]} faces "
        f"(prepared in {clock.read()[0]:.1f} s, not counted); numba kernels ready in {warm_up(mesh, rig, args.msaa):.1f} s "
        "(one-time compile or cache load, not counted)"
    )
    if args.stages > 0:
        cams = rig.cameras[:: max(1, len(rig) // args.stages)][: args.stages]
        print(f"stages, CPU ms per view on one thread, {len(cams)} views ({load()}):")
        with HairRenderer(strands, mesh, width=IMAGE_WIDTH, height=IMAGE_HEIGHT, samples=args.msaa, seed=args.seed,
                          studio=look) as r:  # fmt: skip
            per_view = stages(r, cams, args.seed)
        for name, sec in per_view.items():
            print(f"  {name:32s} {sec * 1e3:7.1f}")
        print(f"  (x {len(rig)} views: {per_view['one shoot view, all stages'] * len(rig):.1f} CPU-s for the shoot's views)")
    if not args.skip_bare:
        print(f"bare renderer ({load()}):")
        clock = Clock()
        with HairRenderer(strands, mesh, width=IMAGE_WIDTH, height=IMAGE_HEIGHT, samples=args.msaa, seed=args.seed,
                          studio=look) as r:  # fmt: skip
            t_setup = clock.read()[0]
            hair_px = bare(r, rig.cameras)
            segs, samples = r.n_hair_segments, r.samples
        wall, cpu = clock.read()
        views = wall - t_setup
        print(
            f"  {segs} anti-aliased strand segments, mesh MSAA {samples}: setup {t_setup:.2f} s, {len(rig)} views "
            f"{views:.1f} s ({views / len(rig):.3f} s/view, mean {hair_px / len(rig):.0f} hair px/view)"
        )
        print(f"  bare total {wall:.1f} s wall, {cpu:.1f} s CPU  ratio to {BUDGET_S:.0f} s budget: {wall / BUDGET_S:.2f}")
    if args.skip_shoot:
        return
    print(f"full synthetic shoot write ({load()}):")
    with tempfile.TemporaryDirectory() as tmp:
        clock = Clock()
        write_synthetic_shoot(Path(tmp) / "shoot", strands, mesh, seed=args.seed, n_cameras=args.cameras, samples=args.msaa,
                              studio=look)  # fmt: skip
        wall, cpu = clock.read()
        size = sum(p.stat().st_size for p in (Path(tmp) / "shoot").rglob("*") if p.is_file())
    print(
        f"  {len(rig)} views + plates + truth, {size / 1e6:.0f} MB: {wall:.1f} s wall ({wall / len(rig):.3f} s/view), "
        f"{cpu:.1f} s CPU  ratio to {BUDGET_S:.0f} s budget: {wall / BUDGET_S:.2f}  ({load()})"
    )


if __name__ == "__main__":
    main()
