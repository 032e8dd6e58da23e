"""Orthographic line drawings of strand sets (previews for reports, like the paper's Fig. 15).

Views use the project frame (mm, +y up, +z toward the face): ``front`` looks along −z at the face,
``side`` along −x (the subject's left side), ``back`` along +z, ``top`` down along −y.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from hairfit.strands import StrandSet

__all__ = ["VIEWS", "draw_views", "with_title", "write_png"]

#: view name -> (horizontal axis, vertical axis) as signed world axes
VIEWS: dict[str, tuple[tuple[int, float], tuple[int, float]]] = {
    "front": ((0, -1.0), (1, 1.0)),
    "side": ((2, 1.0), (1, 1.0)),
    "back": ((0, 1.0), (1, 1.0)),
    "top": ((0, -1.0), (2, -1.0)),
}


def draw_views(layers: Sequence[tuple[StrandSet, tuple[int, int, int]]], *, views: Sequence[str] = ("front", "side", "back"),
               size: int = 400, extent: float = 330.0, max_strands: int = 6000, title: str | None = None,
               seed: int = 0) -> np.ndarray:
    """A BGR image with one panel per view; each layer drawn in its colour, later layers on top.

    Each panel fits the bounding box of all layers (at least ``extent`` mm wide, so a small set is not
    blown up); at most ``max_strands`` strands per layer are drawn (a seeded subset) to keep it fast.
    """
    rng = np.random.default_rng(seed)
    panels = []
    nonempty = [s for s, _ in layers if s.n_points]
    lo = np.min([s.points.min(axis=0) for s in nonempty], axis=0) if nonempty else np.full(3, -extent / 2)
    hi = np.max([s.points.max(axis=0) for s in nonempty], axis=0) if nonempty else np.full(3, extent / 2)
    mid = (lo + hi) / 2
    span = max(float((hi - lo).max()) * 1.08, extent)
    scale = size / span
    for view in views:
        (ha, hs), (va, vs) = VIEWS[view]
        img = np.full((size, size, 3), 250, np.uint8)
        for strands, colour in layers:
            if strands.n_strands == 0:
                continue
            sel = strands
            if strands.n_strands > max_strands:
                sel = strands.select(np.sort(rng.choice(strands.n_strands, max_strands, replace=False)))
            u = (sel.points[:, ha] - mid[ha]) * hs * scale + size / 2
            v = size / 2 - (sel.points[:, va] - mid[va]) * vs * scale
            pix = np.round(np.stack([u, v], axis=1) * 4).astype(np.int32)  # 2 fractional bits
            lines = np.split(pix, sel.offsets[1:-1])
            cv2.polylines(img, lines, False, colour, 1, cv2.LINE_AA, shift=2)
        cv2.putText(img, view, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (60, 60, 60), 1, cv2.LINE_AA)
        panels.append(img)
    out = np.concatenate(panels, axis=1)
    return with_title(out, title) if title else out


def with_title(image: np.ndarray, title: str) -> np.ndarray:
    """``image`` with a white 28-pixel bar on top holding ``title``."""
    bar = np.full((28, image.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, title, (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, image], axis=0)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(5, "could not write PNG", str(path))
    return path
