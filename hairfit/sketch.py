"""User-sketched example strands (Hu et al. 2014, §7, Fig. 9): a few strokes drawn by the user become
examples for constrained styles (a ponytail, a braid) whose inside no camera sees and which the simulated
Super-Helix databases cannot express.

**The stroke file** (JSON, ``"version": 1``)::

    {"version": 1, "mirror": false,
     "strokes": [{"points": [[x, y, z], ...]},                   # 3D, world frame, mm, root first
                 {"view": "cam03.jpg", "points": [[u, v], ...]}]}  # 2D, pixels on a named view, root first

A 2D stroke is lifted onto the captured cloud (:func:`lift_stroke`): at each stroke point the cloud points
projecting within a few pixels of it are taken, the front ones (within ``front_mm`` of the nearest) stand
for the visible surface, and the point is their median; points with no cloud under them are interpolated
along the stroke. The lifted polyline is then smoothed by Eq. 7's smoothness term with a positional term
(§7: "smooth the strands using Equation 7 with an additional positional term"), minimizing
``β Σ |p_i − p̃_i|² + α Σ |p_{i−1} − 2 p_i + p_{i+1}|²`` (``p̃`` the lifted stroke).

**User examples** (:func:`user_examples`): every stroke, 3D or lifted, is resampled at ``spacing`` mm, and
its root attached to the scalp: a stroke starting off the scalp is extended straight to its nearest scalp
sample (one starting farther than ``max_root_gap`` mm is refused). With ``mirror`` each stroke also gives
its mirror image ``x → −x`` (the style's left-right symmetry). The examples join the simulated ones in the
voting fitting with priority: a mode of a user example scores ``vote_weight`` × its density when the
clusters are extracted (:func:`hairfit.fitting.fit_votes`, ``example_weight``), and its ICP starts from the
stroke where it was drawn (no turn). In synthesis each user example also becomes a wisp of its own
(``wisp_share`` of the output strands in all, spread over ``wisp_radius`` mm about the stroke), which puts
strands along the hidden inside of the bundles the strokes run through.

Errors are one line naming the stroke and what is wrong (:class:`SketchError`).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from hairfit.errors import HairfitError
from hairfit.strands import StrandSet

__all__ = [
    "SKETCH_VERSION",
    "Projector",
    "SketchConfig",
    "SketchError",
    "Stroke",
    "StrokeFile",
    "lift_stroke",
    "parse_strokes",
    "read_strokes",
    "smooth_polyline",
    "strokes_to_world",
    "user_examples",
]

#: The stroke-file schema this module reads and writes.
SKETCH_VERSION = 1
#: Strokes reaching farther than this from the head centre (mm) are outside the head's reach.
HEAD_REACH_MM = 900.0

#: ``project(points (N, 3) world mm) -> (pixels (N, 2), depth (N,) mm)``, pixels NaN behind the camera.
Projector = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class SketchError(HairfitError, ValueError):
    """A stroke file or one of its strokes cannot be used; the message names which and why."""


@dataclass(frozen=True)
class SketchConfig:
    """How user strokes become examples and how much they weigh.

    Attributes:
        spacing: mm, the user examples' sample step (the simulated examples' is ``FitConfig.example_spacing``).
        max_root_gap: mm; a stroke's root this far or farther from the scalp is refused (it is extended to the
            scalp when nearer).
        vote_weight: factor on the density ``ρ`` of a user example's modes when the clusters are extracted
            (§5's greedy order): above 1 a user example explains the cover strands it fits before a simulated one.
        wisp_share: share of the output strands given to the user examples' own wisps (0: none).
        wisp_radius: mm, the radius of the disc about a user example its own wisp's strands are spread over.
        alpha: α of Eq. 7's smoothness term for lifted 2D strokes (paper: 5).
        position: β, weight of the positional term that holds a lifted stroke near where it was drawn (against
            ``alpha``: the smoothing reaches over about ``(alpha / position)^¼`` samples, 6 mm here).
        pick_px: pixels; cloud points projecting this near a 2D stroke point lift it (twice as far if none).
        front_mm: mm; of those, the ones within this depth of the nearest are the visible surface.
        median_px: pixels, the running median along a lifted stroke before the smoothing.
    """

    spacing: float = 2.0
    max_root_gap: float = 60.0
    vote_weight: float = 3.0
    wisp_share: float = 0.1
    wisp_radius: float = 8.0
    alpha: float = 5.0
    position: float = 0.05
    pick_px: float = 3.0
    front_mm: float = 15.0
    median_px: int = 15

    def __post_init__(self) -> None:
        if int(self.median_px) < 0:
            raise SketchError(f"sketch.median_px must be >= 0, got {self.median_px}")
        for name in ("spacing", "max_root_gap", "vote_weight", "wisp_radius", "position", "pick_px", "front_mm"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise SketchError(f"sketch.{name} must be a positive number, got {v}")
        if not (0.0 <= self.wisp_share < 1.0):
            raise SketchError(f"sketch.wisp_share must be in [0, 1), got {self.wisp_share}")
        if not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise SketchError(f"sketch.alpha must be a non-negative number, got {self.alpha}")


@dataclass(frozen=True)
class Stroke:
    """One stroke: ``points (n, 3)`` world mm (``view`` None) or ``(n, 2)`` pixels on ``view``, root first."""

    points: np.ndarray
    view: str | None = None


@dataclass(frozen=True)
class StrokeFile:
    """A parsed stroke file: its strokes, whether to mirror them, and the digest of its content."""

    strokes: tuple[Stroke, ...]
    mirror: bool
    digest: str

    def to_dict(self) -> dict[str, Any]:
        return {"version": SKETCH_VERSION, "mirror": self.mirror,
                "strokes": [{**({"view": s.view} if s.view is not None else {}), "points": s.points.tolist()}
                            for s in self.strokes]}


def _digest(data: dict[str, Any]) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def parse_strokes(data: object, *, source: str = "strokes") -> StrokeFile:
    """Check a decoded stroke file (see the module docstring); every problem is one :class:`SketchError` line."""
    if not isinstance(data, dict):
        raise SketchError(f"{source}: a stroke file is a JSON object with 'version' and 'strokes'")
    version = data.get("version")
    if version != SKETCH_VERSION:
        raise SketchError(f"{source}: stroke file version {version!r} is not supported (this reads version {SKETCH_VERSION})")
    raw = data.get("strokes")
    if not isinstance(raw, list) or not raw:
        raise SketchError(f"{source}: 'strokes' must be a non-empty list")
    mirror = data.get("mirror", False)
    if not isinstance(mirror, bool):
        raise SketchError(f"{source}: 'mirror' must be true or false, got {mirror!r}")
    strokes = []
    for i, item in enumerate(raw, 1):
        if not isinstance(item, dict) or not isinstance(item.get("points"), list):
            raise SketchError(f"{source}: stroke {i} must be an object with a 'points' list")
        view = item.get("view")
        if view is not None and (not isinstance(view, str) or not view):
            raise SketchError(f"{source}: stroke {i}: 'view' must be a view name")
        dim = 3 if view is None else 2
        try:
            pts = np.asarray(item["points"], dtype=np.float64)
        except (TypeError, ValueError):
            pts = np.zeros((0,))
        if pts.ndim != 2 or pts.shape[1] != dim:
            raise SketchError(f"{source}: stroke {i}: points must be [{', '.join('xyz'[:dim] if dim == 3 else 'uv')}] "
                              f"lists ({'3D world mm' if dim == 3 else f'pixels on view {view}'})")
        if not np.isfinite(pts).all():
            raise SketchError(f"{source}: stroke {i}: points must be finite numbers")
        if len(pts) < 2:
            raise SketchError(f"{source}: stroke {i}: too few points ({len(pts)}; at least 2, root first)")
        if float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) <= 0:
            raise SketchError(f"{source}: stroke {i}: its points all coincide")
        strokes.append(Stroke(pts, view))
    out = StrokeFile(tuple(strokes), mirror, "")
    return StrokeFile(out.strokes, mirror, _digest(out.to_dict()))  # of the content, whatever the file's layout


def read_strokes(path: str | Path) -> StrokeFile:
    """Read and check a stroke file (see the module docstring)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SketchError(f"{p}: no such stroke file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SketchError(f"{p}: cannot read the stroke file ({exc.__class__.__name__})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SketchError(f"{p}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    return parse_strokes(data, source=str(p))


def smooth_polyline(points: np.ndarray, *, alpha: float, position: float) -> np.ndarray:
    """``points (n, 3)`` smoothed: minimizes ``position Σ |p_i − p̃_i|² + alpha Σ |p_{i−1} − 2 p_i + p_{i+1}|²``;
    the first point (the root) is held."""
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n < 3 or alpha <= 0:
        return p.copy()
    d2 = np.zeros((n - 2, n))
    idx = np.arange(n - 2)
    d2[idx, idx], d2[idx, idx + 1], d2[idx, idx + 2] = 1.0, -2.0, 1.0
    a = position * np.eye(n) + alpha * d2.T @ d2
    a[0] = 0.0
    a[0, 0] = 1.0
    b = position * p
    b[0] = p[0]
    return np.asarray(np.linalg.solve(a, b))


def _resample(points: np.ndarray, spacing: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, math.ceil(s[-1] / spacing) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, c]) for c in range(3)], axis=1)


def lift_stroke(pixels: np.ndarray, project: Projector, cloud_points: np.ndarray, *, config: SketchConfig,
                label: str = "stroke") -> np.ndarray:
    """A 2D stroke ``pixels (n, 2)`` lifted onto the cloud's visible surface in the view ``project`` sees it
    from, ``(n', 3)`` world mm, smoothed (see the module docstring). Raises :class:`SketchError` where no
    cloud point lies under the stroke."""
    pts = np.asarray(cloud_points, dtype=np.float64)
    uv, depth = project(pts)
    ok = np.isfinite(uv).all(axis=1) & (depth > 0)
    if not ok.any():
        raise SketchError(f"{label}: no cloud point is in front of its view")
    pts, uv, depth = pts[ok], uv[ok], depth[ok]
    tree = cKDTree(uv)
    # a dense stroke: about one point per pixel, so short gaps between drawn points are lifted too
    px = np.asarray(pixels, dtype=np.float64)
    dense = _resample(np.column_stack([px, np.zeros(len(px))]), 1.0)[:, :2]
    lifted = np.full((len(dense), 3), np.nan)
    for radius in (config.pick_px, 2.0 * config.pick_px):
        todo = np.flatnonzero(np.isnan(lifted[:, 0]))
        if not todo.size:
            break
        for i, near in zip(todo, tree.query_ball_point(dense[todo], r=radius), strict=True):
            if not near:
                continue
            d = depth[near]
            front = np.asarray(near)[d <= d.min() + config.front_mm]
            lifted[i] = np.median(pts[front], axis=0)
    have = np.flatnonzero(~np.isnan(lifted[:, 0]))
    if have.size < 2:
        raise SketchError(f"{label}: no cloud point lies under it (draw it over the hair)")
    k = np.arange(len(dense))
    lifted = np.stack([np.interp(k, have, lifted[have, c]) for c in range(3)], axis=1)[have[0] : have[-1] + 1]
    # a running median over ``median_px`` pixels first: where the stroke crosses from one layer of hair to
    # another the surface jumps, and a least-squares smoothing alone would keep the jumps as wiggles
    half = max(0, int(config.median_px) // 2)
    if half and len(lifted) > 2 * half + 1:
        pad = np.concatenate([np.repeat(lifted[:1], half, 0), lifted, np.repeat(lifted[-1:], half, 0)])
        win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1, axis=0)
        lifted = np.median(win, axis=2)
    return smooth_polyline(_resample(lifted, config.spacing), alpha=config.alpha, position=config.position)


def strokes_to_world(strokes: StrokeFile, *, views: Mapping[str, Projector] | None = None,
                     cloud_points: np.ndarray | None = None, config: SketchConfig | None = None,
                     source: str = "strokes") -> list[np.ndarray]:
    """Every stroke as a world polyline ``(n, 3)`` mm, root first: 3D strokes as given, 2D ones lifted onto the
    cloud through their named ``views``."""
    cfg = config or SketchConfig()
    out = []
    for i, s in enumerate(strokes.strokes, 1):
        if s.view is None:
            out.append(s.points.astype(np.float64))
            continue
        label = f"{source}: stroke {i}"
        if views is None or cloud_points is None:
            raise SketchError(f"{label} is drawn on view {s.view!r}, but no calibration was given to lift it")
        if s.view not in views:
            known = ", ".join(sorted(views)[:8]) + (" …" if len(views) > 8 else "")
            raise SketchError(f"{label}: unknown view {s.view!r} (the calibration has {known})")
        out.append(lift_stroke(s.points, views[s.view], cloud_points, config=cfg, label=label))
    return out


def user_examples(polylines: list[np.ndarray], scalp_points: np.ndarray, head_center: np.ndarray, *,
                  mirror: bool = False, config: SketchConfig | None = None, source: str = "strokes") -> StrandSet:
    """The user examples of world polylines (root first): resampled at ``config.spacing``, rooted on the scalp
    (``scalp_points (M, 3)``, world mm; a root off the scalp is extended straight to its nearest sample),
    mirrored about the head's sagittal plane (``x → 2 c_x − x``) when ``mirror``. World frame, mm."""
    cfg = config or SketchConfig()
    centre = np.asarray(head_center, dtype=np.float64).reshape(3)
    scalp = np.asarray(scalp_points, dtype=np.float64)
    tree = cKDTree(scalp)
    out = []
    for i, line in enumerate(polylines, 1):
        p = np.asarray(line, dtype=np.float64)
        far = float(np.linalg.norm(p - centre, axis=1).max())
        if far > HEAD_REACH_MM:
            raise SketchError(f"{source}: stroke {i} reaches {far:.0f} mm from the head centre, outside the head's "
                              f"reach ({HEAD_REACH_MM:.0f} mm; are its points in mm, in the world frame?)")
        gap, j = tree.query(p[0])
        if gap >= cfg.max_root_gap:
            raise SketchError(f"{source}: stroke {i} starts {gap:.0f} mm from the scalp (at most "
                              f"{cfg.max_root_gap:.0f}; draw it from the root)")
        if gap > 0.5 * cfg.spacing:
            p = np.concatenate([scalp[j][None], p])
        else:
            p = p.copy()
            p[0] = scalp[j]
        r = _resample(p, cfg.spacing)
        if len(r) < 3:
            raise SketchError(f"{source}: stroke {i} is too short ({float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()):.1f} "
                              f"mm; at least {2 * cfg.spacing:.0f})")
        out.append(r)
        if mirror:
            m = r.copy()
            m[:, 0] = 2.0 * centre[0] - m[:, 0]
            out.append(m)
    return StrandSet.from_list(out)
