"""Benchmark: the export stage's colour sampling (``recon.colour.sample_strand_colours``).

Without ``--shoot``: 40,000 strands of 100 points on a 90 mm head, 66 views of 864×1296 on three rings, every
sample counted (a full mask, no depth maps: the most pixels a median can get). With ``--shoot DIR``: a shoot the
pipeline has run through ``stereo`` and ``hairstyle`` (its photos, hair depth maps and ``hair/hair.hair``), and
the hair-colour summary it gives. Prints figures only (no assertions).

    .venv/bin/python benchmarks/bench_colour.py [--shoot DIR] [--strands 40000] [--views 66]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from hairfit.formats import read_strands
from hairfit.strands import StrandSet
from recon.colmap_model import Camera, Image, rotmat_to_qvec
from recon.colour import ColourView, sample_strand_colours


def _look_at(centre: np.ndarray) -> np.ndarray:
    z = -centre / np.linalg.norm(centre)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def synthetic(n_strands: int, n_views: int) -> tuple[StrandSet, list[ColourView]]:
    rng = np.random.default_rng(0)
    u = rng.normal(size=(n_strands, 3))
    u[:, 1] = np.abs(u[:, 1])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    t = np.linspace(0.0, 250.0, 100)
    pts = u[:, None, :] * (90.0 + 0.05 * t[None, :, None]) - np.array([0.0, 1.0, 0.0]) * t[None, :, None]
    strands = StrandSet.from_counts(pts.reshape(-1, 3), [len(t)] * n_strands)
    w, h = 864, 1296
    views = []
    for i in range(n_views):
        az, el = 2 * np.pi * i / n_views, np.radians((-20.0, 10.0, 40.0)[i % 3])
        c = 1200.0 * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        r = _look_at(c)
        cam = Camera(i + 1, "PINHOLE", w, h, np.array([2200.0, 2200.0, w / 2, h / 2]))
        im = Image(i + 1, rotmat_to_qvec(r), -r @ c, i + 1, f"v{i:02d}.jpg")
        bgr = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        views.append(ColourView(im.name, cam, im, bgr, mask=np.ones((h, w), bool)))
    return strands, views


def from_shoot(root: Path) -> tuple[StrandSet, list[ColourView]]:
    from recon.dataset import load_dataset, read_bgr
    from recon.mvs_files import read_depth_map

    ds = load_dataset(root)
    views = []
    for v in ds.views:
        d = root / "recon" / "views" / f"{v.stem}.depth.npz"
        views.append(ColourView(v.name, v.camera, v.image, read_bgr(v.image_path, size=v.size), None,
                                read_depth_map(d) if d.is_file() else None))
    return read_strands(root / "hair" / "hair.hair"), views


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shoot", type=Path)
    ap.add_argument("--strands", type=int, default=40000)
    ap.add_argument("--views", type=int, default=66)
    a = ap.parse_args()
    t0 = time.perf_counter()
    strands, views = from_shoot(a.shoot) if a.shoot else synthetic(a.strands, a.views)
    t1 = time.perf_counter()
    got = sample_strand_colours(strands, views)
    t2 = time.perf_counter()
    print(f"{strands.n_strands} strands, {len(views)} views: load {t1 - t0:.1f} s, sample {t2 - t1:.1f} s "
          f"({(t2 - t1) / len(views) * 1000:.0f} ms per view)")
    print(json.dumps(got.report))


if __name__ == "__main__":
    main()
