"""A result that grades itself: the output strands reprojected into every view and compared with the photos.

Without ground truth the pipeline cannot know its F1, but it can see whether its hair explains what each
camera saw. Per view, the strands (mm, world frame) are projected through the view's pinhole camera
(``K [R | t]``, COLMAP pixel convention), densified so that no projected step exceeds a pixel, and splatted
into a z-buffer (hair in front of other hair wins):

* **mask agreement** — IoU of the splatted hair (closed by ``close_px``: the output has fewer, thicker
  strands than a head has hairs) with the view's hair mask (the ``segment`` stage's).
* **orientation agreement** — on the mask's confident pixels (the ``orient`` stage's confidence at least
  ``min_confidence``) that the strands cover: ``(1 + cos 2Δθ) / 2``, Δθ between the nearest strand's projected
  direction and the measured one (1: parallel, 0: crossing at right angles; 0.5 is what random directions give).
* **depth agreement** — where the view has a stereo depth map: the share of pixels whose nearest strand lies
  within ``depth_mm`` of the stereo depth (camera-frame z).

The view's score is the weighted mean of its agreements (``QualityConfig.weights``: mask 0.25, orientation 1,
depth 1 — measured: the orientation agreement ranks results by F1 best, the mask IoU barely, since synthesized
hair fills the hair's silhouette whether or not its strands are right; a quarter of it keeps a misplaced
result visible), the total the mean over views (each measure's mean over views is reported too).
Occlusion by the head is not modelled (no head surface is known here): strands behind the
head project onto the face and lower the mask agreement of the views that see the face, by the same amount in
every shoot of one rig, so the score ranks results but its absolute level depends on the rig.

How far the total tracks the true F1@3mm/30° is measured by ``benchmarks/bench_quality.py`` (Spearman over
styles × outlier levels × camera counts); the bands :data:`BANDS` ("good" / "check" / "retake") come from it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hairfit.strands import StrandSet

__all__ = ["BANDS", "QualityConfig", "QualityView", "band_of", "grade", "grade_dataset"]

#: ``(lowest total, band)``, best first (measured: module docstring); below the last: "retake"
BANDS: tuple[tuple[float, str], ...] = ((0.835, "good"), (0.73, "check"))


@dataclass(frozen=True)
class QualityConfig:
    """Settings of the self-grade (units: working-size pixels, mm).

    Attributes:
        close_px: closing radius turning splatted strands into a hair region.
        min_confidence: orientation confidence from which a pixel's measured direction is compared.
        depth_mm: a strand within this distance of the stereo depth agrees with it.
        weights: how much each agreement counts in a view's score (``mask_iou``, ``orientation``, ``depth``; a
            missing one is left out); the measured choice is in ``benchmarks/RESULTS.md``.
    """

    close_px: int = 4
    min_confidence: float = 0.3
    depth_mm: float = 3.0
    weights: tuple[float, float, float] = (0.25, 1.0, 1.0)


@dataclass
class QualityView:
    """What one photo shows: its camera and the pipeline's maps of it.

    Attributes:
        name: the view's image name.
        K: ``(3, 3)`` pinhole intrinsics of the maps' size (COLMAP pixel convention); R ``(3, 3)``, t ``(3,)``: world
            → camera (mm).
        mask: ``(H, W)`` bool hair mask.
        angle, confidence: ``(H, W)`` float32 orientation (rad in [0, π), from +u toward +v) and its confidence
            in [0, 1], or None.
        depth: ``(H, W)`` float32 camera-frame z of the stereo (mm, 0: none), or None.
    """

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    mask: np.ndarray
    angle: np.ndarray | None = None
    confidence: np.ndarray | None = None
    depth: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def band_of(total: float) -> str:
    """The booth's band for a total score: ``good``, ``check`` or ``retake``."""
    for lowest, name in BANDS:
        if total >= lowest:
            return name
    return "retake"


def _segments(strands: StrandSet) -> tuple[np.ndarray, np.ndarray]:
    """Start and end points ``(M, 3)`` of every segment of every strand."""
    pts = np.asarray(strands.points, dtype=np.float64)
    off = np.asarray(strands.offsets)
    if len(pts) < 2:
        return np.zeros((0, 3)), np.zeros((0, 3))
    last = np.zeros(len(pts), bool)
    last[np.maximum(off[1:] - 1, 0)] = True
    first_idx = np.nonzero(~last[:-1])[0]
    return pts[first_idx], pts[first_idx + 1]


def _render(a: np.ndarray, b: np.ndarray, view: QualityView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffer of the segments ``a→b`` in ``view``: ``(depth, angle, hit)`` maps (depth mm, angle rad, hit bool)."""
    h, w = view.mask.shape
    R, t, K = np.asarray(view.R, float), np.asarray(view.t, float), np.asarray(view.K, float)
    ca, cb = a @ R.T + t, b @ R.T + t
    ok = (ca[:, 2] > 1.0) & (cb[:, 2] > 1.0)
    ca, cb = ca[ok], cb[ok]
    pa, pb = ca @ K.T, cb @ K.T
    ua, ub = pa[:, :2] / pa[:, 2:], pb[:, :2] / pb[:, 2:]
    d = ub - ua
    angle_seg = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    n = np.clip(np.ceil(np.hypot(d[:, 0], d[:, 1])).astype(np.int64), 1, 64)
    idx = np.repeat(np.arange(len(n)), n)
    frac = (np.arange(len(idx)) - np.repeat(np.cumsum(n) - n, n) + 0.5) / np.repeat(n, n)
    uv = ua[idx] + d[idx] * frac[:, None]
    z = ca[idx, 2] + (cb[idx, 2] - ca[idx, 2]) * frac
    # COLMAP pixel (u, v) covers [u, u+1): the integer part is its column
    col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    pix, z, ang = row[inside] * w + col[inside], z[inside], angle_seg[idx[inside]]
    depth = np.full(h * w, np.inf)
    angle = np.zeros(h * w)
    if len(pix):
        order = np.lexsort((z, pix))  # by pixel, nearest first
        pix, z, ang = pix[order], z[order], ang[order]
        first = np.ones(len(pix), bool)
        first[1:] = pix[1:] != pix[:-1]
        depth[pix[first]] = z[first]
        angle[pix[first]] = ang[first]
    hit = np.isfinite(depth)
    return depth.reshape(h, w), angle.reshape(h, w), hit.reshape(h, w)


def grade(strands: StrandSet, views: Sequence[QualityView], *, config: QualityConfig = QualityConfig()) -> dict[str, Any]:
    """The self-grade of ``strands`` against ``views`` (module docstring): ``{"total", "band", "mask_iou",
    "orientation", "depth" (None without depth maps), "views": {name: {...}}}``."""
    import cv2

    a, b = _segments(strands)
    per: dict[str, dict[str, Any]] = {}
    for v in views:
        depth, angle, hit = _render(a, b, v)
        k = 2 * int(config.close_px) + 1
        region = cv2.morphologyEx(hit.astype(np.uint8), cv2.MORPH_CLOSE,
                                  cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).astype(bool)
        mask = np.asarray(v.mask, bool)
        union = int((region | mask).sum())
        iou = float((region & mask).sum() / union) if union else 0.0
        rec: dict[str, Any] = {"mask_iou": round(iou, 4), "orientation": None, "depth": None}
        if v.angle is not None and v.confidence is not None:
            sel = hit & mask & (np.asarray(v.confidence) >= config.min_confidence)
            if sel.sum() >= 50:
                dth = np.abs(angle[sel] - np.asarray(v.angle)[sel])
                rec["orientation"] = round(float(np.mean((1.0 + np.cos(2.0 * dth)) / 2.0)), 4)
        if v.depth is not None:
            sel = hit & (np.asarray(v.depth) > 0)
            if sel.sum() >= 50:
                rec["depth"] = round(float(np.mean(np.abs(depth[sel] - np.asarray(v.depth)[sel]) <= config.depth_mm)), 4)
        parts = [(x, wt) for x, wt in zip((rec["mask_iou"], rec["orientation"], rec["depth"]), config.weights, strict=True)
                 if x is not None and wt > 0]
        rec["score"] = round(sum(x * wt for x, wt in parts) / sum(wt for _, wt in parts), 4) if parts else 0.0
        per[v.name] = rec

    def mean(key: str) -> float | None:
        vals = [r[key] for r in per.values() if r[key] is not None]
        return round(float(np.mean(vals)), 4) if vals else None

    total = mean("score")
    return {"total": total, "band": band_of(total) if total is not None and not math.isnan(total) else "retake",
            "mask_iou": mean("mask_iou"), "orientation": mean("orientation"), "depth": mean("depth"),
            "views": per, "config": {"close_px": config.close_px, "min_confidence": config.min_confidence,
                                     "depth_mm": config.depth_mm, "weights": list(config.weights)}}


def grade_dataset(directory: str | Path, strands: StrandSet | None = None, *,
                  config: QualityConfig = QualityConfig()) -> dict[str, Any]:
    """:func:`grade` of a pipeline folder: its hairstyle (``hair/hair.hair``, or ``strands``) against every view's
    ``recon/views`` mask, orientation and depth map (those that exist). :class:`~recon.errors.ReconError` when
    the folder has no hairstyle or no view with a mask."""
    import cv2

    from hairfit.formats import read_strands
    from recon.dataset import load_dataset
    from recon.errors import ReconError
    from recon.imagefile import imread
    from recon.mvs_files import read_depth_map
    from recon.orient2d import load_orientation_map

    root = Path(directory)
    if strands is None:
        path = root / "hair" / "hair.hair"
        if not path.is_file():
            raise ReconError(f"{root}: no hairstyle to grade ({path} is missing; run the pipeline first)")
        strands = read_strands(path)
    dataset = load_dataset(root)
    views_dir = root / "recon" / "views"
    views = []
    for v in dataset.views:
        mask_img = imread(views_dir / f"{v.stem}.mask.png", cv2.IMREAD_GRAYSCALE)
        if mask_img is None:
            continue
        mask = mask_img > 0
        h, w = mask.shape
        K = v.camera.K.copy()
        K[0] *= w / float(v.camera.width)
        K[1] *= h / float(v.camera.height)
        angle = conf = depth = None
        orient = views_dir / f"{v.stem}.orient.png"
        if orient.is_file():
            om = load_orientation_map(orient)
            if om.angle.shape == mask.shape:
                angle, conf = om.angle, om.confidence
        dpath = views_dir / f"{v.stem}.depth.npz"
        if dpath.is_file():
            dm = read_depth_map(dpath)
            depth = cv2.resize(dm.depth, (w, h), interpolation=cv2.INTER_NEAREST) if dm.depth.shape != mask.shape else dm.depth
        views.append(QualityView(v.name, K, v.image.rotation, v.image.tvec, mask, angle, conf, depth))
    if not views:
        raise ReconError(f"{root}: no view has a hair mask in {views_dir} (run the segment stage first)")
    return grade(strands, views, config=config)
