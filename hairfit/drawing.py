"""Orthographic line drawings of strand sets (previews for reports, like the paper's Fig. 15).

Views use the project frame (mm, +y up, +z toward the face, +x toward the subject's left), seen as a person
standing there would see them: ``front`` from +z (the subject's left on the image's right), ``side`` from
the subject's right (−x, the face on the image's right), ``back`` from −z, ``top`` from +y (the face at the
bottom of the image).

Each view has a depth cue, without which front and back would be mirror images: strands are drawn far to
near, and farther strands fade toward the background (``depth_fade``), so the layer nearest the viewer
reads on top, as in a photograph.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from hairfit.errors import ParameterError
from hairfit.strands import StrandSet

__all__ = ["VIEWS", "draw_flagged", "draw_views", "flagged_runs", "with_title", "write_png"]

#: view name -> (image right, image up, toward the viewer) as signed world axes; each triple is right-handed
#: (right × up = toward the viewer), so no view is mirrored
VIEWS: dict[str, tuple[tuple[int, float], tuple[int, float], tuple[int, float]]] = {
    "front": ((0, 1.0), (1, 1.0), (2, 1.0)),
    "side": ((2, 1.0), (1, 1.0), (0, -1.0)),
    "back": ((0, -1.0), (1, 1.0), (2, -1.0)),
    "top": ((0, 1.0), (2, -1.0), (1, 1.0)),
}

#: depth bins per layer (one polyline call each)
_DEPTH_BINS = 8
_BACKGROUND = 250


def draw_views(layers: Sequence[tuple[StrandSet, tuple[int, int, int]]], *, views: Sequence[str] = ("front", "side", "back"),
               size: int = 400, extent: float = 330.0, max_strands: int = 6000, title: str | None = None,
               seed: int = 0, depth_fade: float = 0.6, by_depth: bool = False) -> np.ndarray:
    """A BGR image with one panel per view; each layer drawn in its colour, later layers on top — or, with
    ``by_depth``, all layers together far to near, so a near strand of an early layer hides a far one of a
    later layer (at the resolution of the depth bins).

    Each panel fits the bounding box of all layers (at least ``extent`` mm wide, so a small set is not
    blown up); at most ``max_strands`` strands per layer are drawn (a seeded subset) to keep it fast.
    Within a layer, strands are drawn far to near (by their mean depth in 8 bins); the farthest are mixed
    ``depth_fade`` of the way toward the background (0: no depth cue).
    """
    if not 0.0 <= depth_fade < 1.0:
        raise ParameterError(f"depth_fade must be in [0, 1), got {depth_fade}")
    unknown = [v for v in views if v not in VIEWS]
    if unknown:
        raise ParameterError(f"unknown view(s) {', '.join(unknown)} (views: {', '.join(VIEWS)})")
    rng = np.random.default_rng(seed)
    panels = []
    nonempty = [s for s, _ in layers if s.n_points]
    lo = np.min([s.points.min(axis=0) for s in nonempty], axis=0) if nonempty else np.full(3, -extent / 2)
    hi = np.max([s.points.max(axis=0) for s in nonempty], axis=0) if nonempty else np.full(3, extent / 2)
    mid = (lo + hi) / 2
    span = max(float((hi - lo).max()) * 1.08, extent)
    scale = size / span
    subsets = [s.select(np.sort(rng.choice(s.n_strands, max_strands, replace=False))) if s.n_strands > max_strands else s
               for s, _ in layers]
    for view in views:
        (ha, hs), (va, vs), (da, ds) = VIEWS[view]
        img = np.full((size, size, 3), _BACKGROUND, np.uint8)
        drawn: list[tuple[int, int, list[np.ndarray], tuple[int, int, int]]] = []  # (bin, layer, lines, shade)
        for li, (sel, (_, colour)) in enumerate(zip(subsets, layers, strict=True)):
            if sel.n_strands == 0:
                continue
            u = (sel.points[:, ha] - mid[ha]) * hs * scale + size / 2
            v = size / 2 - (sel.points[:, va] - mid[va]) * vs * scale
            pix = np.round(np.stack([u, v], axis=1) * 4).astype(np.int32)  # 2 fractional bits
            lines = np.split(pix, sel.offsets[1:-1])
            # nearness in [0, 1] of each strand's mean depth over the whole drawing's depth range
            depth = np.add.reduceat(sel.points[:, da].astype(np.float64) * ds, sel.offsets[:-1]) / sel.counts
            near_lo, near_hi = sorted((lo[da] * ds, hi[da] * ds))
            nearness = np.clip((depth - near_lo) / max(near_hi - near_lo, 1e-9), 0.0, 1.0)
            bins = np.minimum((nearness * _DEPTH_BINS).astype(np.int64), _DEPTH_BINS - 1)
            for b in range(_DEPTH_BINS):  # far to near
                which = np.flatnonzero(bins == b)
                if which.size == 0:
                    continue
                fade = depth_fade * (1.0 - (b + 0.5) / _DEPTH_BINS)
                shade = (round(colour[0] + (_BACKGROUND - colour[0]) * fade),
                         round(colour[1] + (_BACKGROUND - colour[1]) * fade),
                         round(colour[2] + (_BACKGROUND - colour[2]) * fade))
                drawn.append((b, li, [lines[i] for i in which], shade))
        if by_depth:
            drawn.sort(key=lambda d: (d[0], d[1]))  # stable: far to near, later layers on top within a bin
        for _, _, polylines, shade in drawn:
            cv2.polylines(img, polylines, False, shade, 1, cv2.LINE_AA, shift=2)
        cv2.putText(img, view, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (60, 60, 60), 1, cv2.LINE_AA)
        panels.append(img)
    out = np.concatenate(panels, axis=1)
    return with_title(out, title) if title else out


#: BGR colours of :func:`draw_flagged`
FLAG_GREY = (165, 165, 165)
FLAG_RED = (30, 30, 220)


def flagged_runs(strands: StrandSet, flags: np.ndarray) -> StrandSet:
    """The runs of consecutive flagged points of each strand (``flags`` ``(P,)`` bool), as strands of their own.

    A run of a single point has no length and is left out.
    """
    flags = np.asarray(flags, dtype=bool)
    if flags.shape != (strands.n_points,):
        raise ParameterError(f"need one flag per point ({strands.n_points}), got shape {flags.shape}")
    if not flags.any():
        return StrandSet.from_counts(np.zeros((0, 3), np.float32), np.zeros(0, np.int64))
    sid = strands.strand_index
    start = flags.copy()
    start[1:] &= ~(flags[:-1] & (sid[1:] == sid[:-1]))  # a flagged point that does not continue a run
    run = np.cumsum(start) - 1
    counts = np.bincount(run[flags])
    keep = np.flatnonzero(flags)[counts[run[flags]] >= 2]
    return StrandSet.from_counts(strands.points[keep], counts[counts >= 2])


def draw_flagged(strands: StrandSet, flags: np.ndarray, *, views: Sequence[str] = ("front", "side"), size: int = 500,
                 title: str | None = None, max_strands: int = 6000, seed: int = 0,
                 depth_fade: float = 0.3) -> np.ndarray:
    """``strands`` in grey with the runs of their flagged points (``flags`` ``(P,)`` bool) in red, one panel
    per view (e.g. the parts of a result lying outside the truth's hair). Both are drawn together far to
    near (``by_depth``), so red behind the head or behind nearer hair stays hidden as it would in a photo;
    the depth cue is lighter than :func:`draw_views`' default so that far red parts still read red."""
    flags = np.asarray(flags, dtype=bool)
    # grey and red are the two complementary sets of runs: a strand's own grey never covers its own red
    red, grey = flagged_runs(strands, flags), flagged_runs(strands, ~flags)
    return draw_views([(grey, FLAG_GREY), (red, FLAG_RED)], views=views, size=size, title=title,
                      max_strands=max_strands, seed=seed, depth_fade=depth_fade, by_depth=True)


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
