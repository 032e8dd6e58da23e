"""Contact-sheet pictures of example-strand databases (like Fig. 5d of Hu et al. 2014), drawn with OpenCV.

Each tile shows one example in the front view (x right, y up; world mm) over the boundary outline: the head
circle, plus the cylinder's sides below the equator where that example used the cylinder. Strand colour
encodes depth ``z`` (blue: toward the back, red: toward the face). Tiles are laid out one row per ``φ``
sample and one column per length sample, in database order.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hairfit.errors import HairFormatError, ParameterError
from hairfit.examples import ExampleDatabase

__all__ = ["render_contact_sheet", "save_preview"]

log = logging.getLogger(__name__)

_BG = (255, 255, 255)
_HEAD = (200, 200, 200)
_TEXT = (40, 40, 40)


def render_contact_sheet(
    db: ExampleDatabase, *, tile: int = 96, columns: int | None = None, title: str | None = None
) -> np.ndarray:
    """A ``(H, W, 3)`` uint8 BGR contact sheet of every example of ``db``.

    Args:
        db: the database. tile: tile edge in pixels (≥ 32). columns: tiles per row (default ``n_lengths``).
        title: text of the header line (default: the database's parameters).
    """
    if isinstance(tile, bool) or not isinstance(tile, int) or tile < 32:
        raise ParameterError(f"tile must be an integer >= 32 pixels, got {tile!r}")
    n = len(db)
    cols = columns if columns is not None else db.params.n_lengths
    if isinstance(cols, bool) or not isinstance(cols, int) or cols < 1:
        raise ParameterError(f"columns must be a positive integer, got {columns!r}")
    rows = max(1, -(-n // cols))
    header = 22
    img = np.full((header + rows * tile, cols * tile, 3), _BG, np.uint8)
    p = db.params
    text = (
        title
        if title is not None
        else (
            f"k={p.stiffness:g} kappa1={p.curvature:g}/mm tau={p.twist:g}/mm  {p.n_phi} phi x {p.n_lengths} L "
            f"({p.length_min:g}-{p.length_max:g} mm)  R={p.radius:g} mm"
        )
    )
    cv2.putText(img, text, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _TEXT, 1, cv2.LINE_AA)
    if n == 0:
        return img
    pts = db.strands.points.astype(np.float64)
    r = float(p.radius)
    # one common view box for all tiles: strands and the head circle, square, with a margin
    lo = np.minimum(pts[:, :2].min(axis=0), [-r, -r])
    hi = np.maximum(pts[:, :2].max(axis=0), [r, r])
    centre = (lo + hi) / 2.0
    half = 0.5 * float((hi - lo).max()) * 1.06
    scale = (tile - 4) / (2.0 * half)
    zmax = max(float(np.abs(pts[:, 2]).max()), 1e-6)

    def to_px(xy: np.ndarray, ox: int, oy: int) -> np.ndarray:
        u = (xy[..., 0] - centre[0]) * scale + ox + tile / 2.0
        v = -(xy[..., 1] - centre[1]) * scale + oy + tile / 2.0
        return np.round(np.stack([u, v], axis=-1) * 16).astype(np.int32)  # 4 fractional bits

    offsets = db.strands.offsets
    for e in range(n):
        oy, ox = header + (e // cols) * tile, (e % cols) * tile
        c = to_px(np.zeros(2), ox, oy)
        cv2.circle(img, (int(c[0]), int(c[1])), round(r * scale * 16), _HEAD, 1, cv2.LINE_AA, shift=4)
        if db.cylinder[e]:
            for sx in (-r, r):
                a = to_px(np.array([sx, 0.0]), ox, oy)
                b = to_px(np.array([sx, centre[1] - half]), ox, oy)
                cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), _HEAD, 1, cv2.LINE_AA, shift=4)
        strand = pts[offsets[e] : offsets[e + 1]]
        px = to_px(strand[:, :2], ox, oy)
        depth = np.clip(0.5 + 0.5 * strand[:, 2] / zmax, 0.0, 1.0)
        # colour per segment, drawn as a few polylines of equal colour (no per-point Python loop)
        bins = np.minimum((depth[:-1] + depth[1:]) * 0.5 * 8, 7).astype(int)
        change = np.flatnonzero(np.diff(bins)) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [bins.size]])
        for s0, s1 in zip(starts, ends, strict=True):
            t = (bins[s0] + 0.5) / 8.0
            colour = (int(255 * (1 - t)), 60, int(255 * t))
            cv2.polylines(img, [px[s0 : s1 + 1].reshape(-1, 1, 2)], False, colour, 1, cv2.LINE_AA, shift=4)
        root = px[0]
        cv2.circle(img, (int(root[0]), int(root[1])), 2 * 16, (0, 0, 0), -1, cv2.LINE_AA, shift=4)
        cv2.rectangle(img, (ox, oy), (ox + tile - 1, oy + tile - 1), (235, 235, 235), 1)
    return img


def save_preview(path: str | Path, db: ExampleDatabase, **options: Any) -> Path:
    """Render :func:`render_contact_sheet` and write it as an image (PNG by extension)."""
    path = Path(path)
    if path.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise HairFormatError(path, f"preview must be a .png or .jpg file, got {path.suffix or '(no extension)'!r}")
    img = render_contact_sheet(db, **options)
    if path.parent and not path.parent.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path.parent))
    if not cv2.imwrite(str(path), img):
        raise HairFormatError(path, "OpenCV could not write the image")
    log.info("wrote preview %s (%dx%d)", path, img.shape[1], img.shape[0])
    return path
