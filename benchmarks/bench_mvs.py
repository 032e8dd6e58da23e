"""Benchmark: hair stereo, fusion and 3D orientation on a 66-view synthetic shoot, against the issue-6 targets.

Targets: stereo + fusion <= 240 s on this 2-core machine with peak memory <= 8 GB; median distance of the
cloud's points to the truth strands <= 1.5 mm; >= 80 % of the *visible* truth hair within 3 mm of the
cloud; median orientation error <= 12 deg. Prints each figure with its ratio to the target (no assertions).

* The shoot is ``hairbooth synth shoot --style STYLE --seed SEED`` (864x1296, 30k strands), made once in a
  separate process and cached under ``$HAIRBOOTH_CACHE/bench_mvs`` (default ``~/.cache/hairbooth/bench_mvs``),
  or ``--shoot DIR``. ``--cameras N`` renders it from a rig of N cameras instead of 66 (the five rings
  keep their proportions: a cheaper run on a shared machine); ``--texture textured`` renders the textured
  booth (:class:`studio.render.StudioTextures`: patterned wall, clothes, brows), what the automatic
  segmentation and orientation (``--estimated``) meet in a real booth.
* Inputs: the shoot's ground-truth hair masks and 2D orientation maps (confidence 1), or with ``--estimated``
  the automatic ones (:func:`recon.segment.segment_hairs` with the clean plates, then
  :func:`recon.orient2d.orientation_maps`), timed separately.
* Distance: exact point-to-polyline distance to the truth strands; orientation error: the sign-free angle
  between a point's direction and the tangent of its nearest truth segment.
* Visible truth: truth strand samples (1 mm apart) that lie within 2 mm of the rendered depth (hair and
  head mesh, :class:`studio.render.HairRenderer`) on a hair-mask pixel of at least two views —
  the hair any camera pair could reconstruct. The renders are cached next to the shoot.
* Outside the hair (:func:`recon.cloud_check.outside_mask_share`, against the shoot's truth masks): the
  share of cloud points that project outside the hair mask in some view that sees them — the recon's own
  floaters, which must fall without losing coverage. Printed three ways: every view the point projects into
  judges it; views whose stereo depth map holds a surface more than 5 mm in front of the point leave it
  alone (hair hidden by nearer hair); the same with the rendered truth surface (hair and head mesh), which
  also leaves hair hidden by the head to the views that see it — the figure to compare; and that one again
  with a 2 px margin around the masks, which forgives points that miss thin hair at the silhouette by a
  sub-pixel error and leaves the floaters.
* The machine is shared: the load average is printed at the start and the end, and CPU seconds (all
  threads of this process) beside each wall time. Peak memory is the process's maximum resident size at
  the end of the stage (before the evaluation renders anything).

    .venv/bin/python benchmarks/bench_mvs.py [--shoot DIR] [--style wavy] [--seed 1] [--cameras 66]
        [--texture plain|textured] [--estimated]
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from hairfit.formats import read_strands
from hairfit.mesh import read_mesh
from hairfit.strands import StrandSet
from recon.cloud_check import outside_mask_share
from recon.colmap_model import Camera, Image
from recon.fusion import fuse_depth_maps
from recon.mvs import MVSConfig, compute_depth_maps, views_from_shoot
from recon.orient3d import orient_points
from recon.shoot import Shoot, load_shoot

TARGETS = {"stereo_fusion_s": 240.0, "peak_gb": 8.0, "median_mm": 1.5, "coverage": 0.80, "angle_deg": 12.0}


def cache_root() -> Path:
    root = os.environ.get("HAIRBOOTH_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "hairbooth") / "bench_mvs"


def ensure_shoot(args: argparse.Namespace) -> Path:
    if args.shoot is not None:
        return args.shoot
    name = f"{args.style}-seed{args.seed}"  # the default shoot keeps its old cache name
    if args.cameras != 66:
        name += f"-{args.cameras}cam"
    if args.texture != "plain":
        name += f"-{args.texture}"
    out = cache_root() / name
    if not (out / "manifest.json").exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        print(f"making the shoot {out} (once) ...", flush=True)
        cli = Path(sys.executable).with_name("hairbooth")
        subprocess.run([str(cli), "synth", "shoot", "--style", args.style, "--seed", str(args.seed), "--out", str(out),
                        "--cameras", str(args.cameras), "--texture", args.texture, "--force"], check=True)  # fmt: skip
    return out


def timed(fn, *a, **kw):
    t, c = time.perf_counter(), time.process_time()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t, time.process_time() - c


def polyline_distance(points: np.ndarray, strands: StrandSet, spacing: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance (mm) from each point to the nearest strand polyline, and that segment's unit tangent."""
    fine = strands.resample(spacing=spacing)
    p = fine.points.astype(np.float64)
    sid = fine.strand_index
    _, idx = cKDTree(p).query(points, workers=-1)
    best = np.full(len(points), np.inf)
    tangent = np.zeros((len(points), 3))
    q = points.astype(np.float64)
    for k in (-1, 0):  # the segments before and after the nearest sample
        a = np.clip(idx + k, 0, len(p) - 2)
        ok = sid[a] == sid[a + 1]
        seg = p[a + 1] - p[a]
        ln2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12)
        t = np.clip(np.einsum("ij,ij->i", q - p[a], seg) / ln2, 0.0, 1.0)
        d = np.linalg.norm(q - (p[a] + t[:, None] * seg), axis=1)
        d = np.where(ok, d, np.inf)
        better = d < best
        best[better] = d[better]
        tangent[better] = seg[better] / np.sqrt(ln2[better])[:, None]
    return best, tangent


@dataclass(frozen=True, eq=False)
class TruthSurface:
    """One view's rendered truth: ``depth`` ``(H, W)`` float32 mm of the nearest hair or head (0 on the
    backdrop) and the ``hair`` ``(H, W)`` bool label, at the view's ``camera`` and pose ``image``."""

    name: str
    camera: Camera
    image: Image
    depth: np.ndarray
    hair: np.ndarray


def truth_surfaces(shoot: Shoot, strands: StrandSet) -> dict[str, TruthSurface]:
    """Every view's rendered truth surface (hair and head mesh, :class:`studio.render.HairRenderer`), by name."""
    from studio.render import HairRenderer

    mesh = read_mesh(shoot.truth_path("head"))
    first = shoot.colmap_image(shoot.cameras[0])
    cam0 = shoot.calibration.camera_of(first)
    out = {}
    with HairRenderer(strands, mesh, width=cam0.width, height=cam0.height) as r:
        for c in shoot.cameras:
            im = shoot.colmap_image(c)
            cam = shoot.calibration.camera_of(im)
            v = r.render(cam, im)
            out[c.name] = TruthSurface(c.name, cam, im, v.depth, v.mask)
    return out


def visible_truth(shoot: Shoot, strands: StrandSet, surfaces: dict[str, TruthSurface], *, tol: float = 2.0,
                  min_views: int = 2) -> np.ndarray:
    """``(M, 3)`` truth samples (1 mm apart) on the rendered visible hair of at least ``min_views`` views (cached)."""
    digest = hashlib.sha256((shoot.root / "manifest.json").read_bytes()).hexdigest()[:16]
    cache = shoot.root.parent / f".{shoot.root.name}.visible-{digest}.npy"
    fine = strands.resample(spacing=1.0)
    pts = fine.points.astype(np.float64)
    if cache.exists():
        keep = np.load(cache)
        if keep.shape == (len(pts),):
            return pts[keep]
    count = np.zeros(len(pts), np.int32)
    for c in shoot.cameras:
        v = surfaces[c.name]
        im, cam = v.image, v.camera
        depth = np.where(v.hair, v.depth, 0.0)
        uv, z = im.project(cam, pts)
        ok = np.isfinite(uv).all(axis=1) & (z > 0)
        u = np.floor(np.where(ok, uv[:, 0], -1)).astype(np.int64)
        w = np.floor(np.where(ok, uv[:, 1], -1)).astype(np.int64)
        ok &= (u >= 0) & (w >= 0) & (u < cam.width) & (w < cam.height)
        d = np.zeros(len(pts))
        d[ok] = depth[w[ok], u[ok]]
        count += (d > 0) & (np.abs(z - d) < tol)
    keep = count >= min_views
    np.save(cache, keep)
    return pts[keep]


def line(name: str, value: float, unit: str, target: float, *, higher_is_better: bool = False) -> None:
    ratio = value / target
    verdict = ("ok" if value >= target else "MISSED") if higher_is_better else ("ok" if value <= target else "MISSED")
    print(f"  {name:<44} {value:10.3f} {unit:<5} target {'>=' if higher_is_better else '<='} {target:g}  "
          f"ratio {ratio:.2f}  {verdict}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shoot", type=Path, default=None, help="an existing synthetic shoot (default: make/cache one)")
    ap.add_argument("--style", default="wavy")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cameras", type=int, default=66, help="cameras of the rendered shoot (default 66)")
    ap.add_argument("--texture", choices=("plain", "textured"), default="plain",
                    help="booth texture of the rendered shoot (default plain; see hairbooth synth shoot --texture)")
    ap.add_argument("--estimated", action="store_true", help="automatic masks and orientation maps instead of the truth")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(asctime)s %(name)s %(message)s")

    print(f"load average at start: {' '.join(f'{x:.1f}' for x in os.getloadavg())} ({os.cpu_count()} CPUs)")
    root = ensure_shoot(args)
    shoot = load_shoot(root, verify_checksums=False)
    config = MVSConfig()
    masks = orientations = None
    if args.estimated:
        from recon.orient2d import orientation_maps
        from recon.segment import segment_hairs

        images = [shoot.read_image(c) for c in shoot.cameras]
        plates = [shoot.read_plate(c) if shoot.manifest.plates else None for c in shoot.cameras]
        mlist, t_seg, _ = timed(segment_hairs, images, plates)
        olist, t_ori, _ = timed(orientation_maps, images, mlist)
        masks = {c.name: m for c, m in zip(shoot.cameras, mlist, strict=True)}
        orientations = {c.name: o for c, o in zip(shoot.cameras, olist, strict=True)}
        del images, plates
        print(f"automatic inputs: segmentation {t_seg:.1f} s, 2D orientation {t_ori:.1f} s (not counted below)")
        truth = [shoot.read_mask(c) for c in shoot.cameras]
        inter = sum(int(np.count_nonzero(m & g)) for m, g in zip(mlist, truth, strict=True))
        union = sum(int(np.count_nonzero(m | g)) for m, g in zip(mlist, truth, strict=True))
        print(f"segmentation vs the truth masks: pooled IoU {inter / max(union, 1):.3f}")
        del truth
    views, t_load, _ = timed(views_from_shoot, shoot, masks=masks, orientations=orientations,
                            ground_truth=not args.estimated)
    h, w = views[0].gray.shape
    print(f"shoot {root}: {len(views)} views {w}x{h}, inputs: {'automatic' if args.estimated else 'ground truth'}; "
          f"working resolution {config.scale:g} (coarse {config.coarse_scale:g}); views loaded in {t_load:.1f} s")
    depths, t_st, c_st = timed(compute_depth_maps, views, config=config)
    (points, support), t_fu, c_fu = timed(fuse_depth_maps, views, depths, config=config.fusion)
    if len(points) == 0:
        n_px = sum(int(d.valid.sum()) for d in depths.values())
        print(f"stereo {t_st:.1f} s ({n_px} hair pixels with depth), fusion {t_fu:.1f} s: no points; figures: no cloud "
              "(visible truth within 3 mm 0.000)")  # fmt: skip
        return
    (dirs, conf), t_or, c_or = timed(orient_points, points, views, config=config.orientation, depths=depths)
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    keep = conf >= config.orientation.min_confidence
    points, dirs = points[keep], dirs[keep]
    n_px = sum(int(d.valid.sum()) for d in depths.values())
    print(f"stereo   {t_st:7.1f} s wall {c_st:7.1f} s CPU  ({t_st / len(views):.2f} s/view, {n_px} hair pixels with depth)")
    print(f"fusion   {t_fu:7.1f} s wall {c_fu:7.1f} s CPU  ({len(support)} points, median support {int(np.median(support))})")
    print(f"3D orientation {t_or:5.1f} s wall {c_or:7.1f} s CPU  ({int(keep.sum())} points kept with an orientation)")
    print(f"load average after the stage: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")

    strands = read_strands(shoot.truth_path("strands"))
    dist, tangent = polyline_distance(points, strands)
    angle = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", dirs.astype(np.float64), tangent)), 0.0, 1.0)))
    surfaces, t_ren, _ = timed(truth_surfaces, shoot, strands)
    visible, t_vis, _ = timed(visible_truth, shoot, strands, surfaces)
    cover, _ = cKDTree(points).query(visible, workers=-1)
    print(f"evaluation: truth surfaces rendered in {t_ren:.1f} s, {len(visible)} visible truth samples ({t_vis:.1f} s)")
    truth_masks = {c.name: shoot.read_mask(c) for c in shoot.cameras}
    checks = {"no occlusion": {}, "stereo depth hides": {"depth_maps": depths},
              "truth surface hides": {"depth_maps": surfaces}, "truth hides, 2 px margin": {"depth_maps": surfaces,
                                                                                            "margin_px": 2.0}}
    outside, t_out, _ = timed(lambda: {k: outside_mask_share(points, views, truth_masks, **kw) for k, kw in checks.items()})
    print(f"outside the hair: {len(points)} points against the truth masks ({t_out:.1f} s for the {len(checks)})")
    print("figures:")
    line("stereo + fusion (wall)", t_st + t_fu, "s", TARGETS["stereo_fusion_s"])
    line("peak memory", peak_gb, "GB", TARGETS["peak_gb"])
    line("median distance to the truth strands", float(np.median(dist)), "mm", TARGETS["median_mm"])
    line("visible truth within 3 mm of the cloud", float(np.mean(cover < 3.0)), "", TARGETS["coverage"], higher_is_better=True)
    line("median orientation error", float(np.median(angle)), "deg", TARGETS["angle_deg"])
    for name, r in outside.items():
        print(f"  {'outside the hair, ' + name:<44} {r.share:10.3f}       lower is better, at equal coverage "
              f"(views judging a point: median {int(np.median(r.views))}, none {np.mean(r.views == 0):.3f})")
    print(f"  (90th percentiles: distance {np.percentile(dist, 90):.2f} mm, orientation {np.percentile(angle, 90):.1f} deg; "
          f"visible truth within 2 mm: {np.mean(cover < 2.0):.3f})")  # fmt: skip


if __name__ == "__main__":
    main()
