"""Head and scalp: a sphere fitted to the inner envelope of the hair cloud, and potential strand roots.

The hair lies *outside* the scalp, so the scalp is where the radial point density jumps from (almost)
nothing inside to a lot just outside, over the upper part of the head. :func:`fit_head` finds it in
three steps, robust to scattered outliers and to face/shoulder points:

1. **Edge search.** For a candidate centre ``c`` take the points above ``c_y + upper_cut`` (the top of
   the head, no shoulders), histogram their distances ``|p - c|`` and score every radius ``R`` by
   ``#(R <= d < R + shell) - inside_weight * #(R - shell <= d < R)``: many points just outside, few just
   inside (a one-sided criterion; scattered outliers add about equally to both windows). The best
   ``(c, R)`` is found by a coarse-to-fine grid search over ``c`` around ``initial_center`` (default the
   median of the points), ``R`` in ``radius_range``.
2. **Inner boundary points.** Around that centre the upper points are binned by direction
   (``n_directions`` Fibonacci directions); in each bin the ``boundary_quantile`` point in distance
   (ignoring points far inside ``R``) is the inner envelope there.
3. **RANSAC + least squares.** A sphere is fitted to the boundary points by RANSAC (4-point samples,
   ``inlier_tol``) and refined by geometric least squares on the inliers; the radius is then re-set by
   the edge criterion at the refined centre (the quantile sits slightly outside the true scalp).

The scalp surface is the upper part of the fitted sphere (:func:`scalp_mesh`): elevations above
``scalp_min_elevation_deg`` all round, above ``scalp_front_elevation_deg`` over the face (+z, within 60°
of azimuth). Units: mm, world frame (+y up, +z toward the face).

The potential roots of §5 are drawn from samples of this scalp by
:func:`hairfit.fitting.draw_potential_roots`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.spatial import cKDTree

from hairfit.errors import CoverError
from hairfit.mesh import TriangleMesh, closest_on_triangles
from hairfit.strands import StrandSet

__all__ = [
    "HeadConfig",
    "HeadModel",
    "LayerDepthConfig",
    "closest_points",
    "fit_ellipsoid",
    "fit_head",
    "fit_sphere",
    "hair_layer_depth",
    "hair_like",
    "head_from_mesh",
    "inset_head",
    "scalp_mesh",
    "waviness",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HeadConfig:
    """Parameters of :func:`fit_head` (lengths in mm, angles in degrees).

    Attributes:
        radius_range: admissible head (scalp) radii.
        shell: width of the windows just inside / just outside the sphere in the edge score.
        inside_weight: weight of the points just inside (penalty) against those just outside.
        upper_cut: only points with ``y > c_y + upper_cut`` take part (top of the head, no shoulders).
        max_points: the fit uses a random subset of at most this many points.
        search_half_width: the centre is searched within this distance (per axis) of the initial centre.
        n_directions: direction bins for the inner boundary points.
        min_bin_points: bins with fewer points give no boundary point.
        boundary_quantile: the boundary point of a bin is this quantile of its distances.
        ransac_iterations: sphere hypotheses tried on the boundary points.
        inlier_tol: a boundary point within this distance of a sphere is an inlier.
        seed: random seed (subsampling, RANSAC).
        scalp_min_elevation_deg: the scalp covers directions above this elevation (from the centre).
        scalp_front_elevation_deg: ... and above this one over the face (the hairline).
        scalp_resolution_deg: angular spacing of the scalp mesh vertices.
        max_axis_ratio: largest accepted ratio of the semi-axes of the ellipsoid the sphere is refined to
            (an ellipsoid is kept only if plausible and of a better edge score than the sphere).
        coherence_neighbours / min_coherence: with orientations, only points whose neighbourhood has this
            orientation coherence take part (:func:`hair_like`).
        min_hair_share: ... unless fewer than this share of the points pass (then all do).
    """

    radius_range: tuple[float, float] = (60.0, 140.0)
    shell: float = 6.0
    inside_weight: float = 2.0
    upper_cut: float = -10.0
    max_points: int = 60_000
    search_half_width: float = 60.0
    n_directions: int = 300
    min_bin_points: int = 5
    boundary_quantile: float = 0.05
    ransac_iterations: int = 500
    inlier_tol: float = 3.0
    seed: int = 0
    scalp_min_elevation_deg: float = -20.0
    scalp_front_elevation_deg: float = 25.0
    scalp_resolution_deg: float = 3.0
    max_axis_ratio: float = 1.35
    coherence_neighbours: int = 12
    min_coherence: float = 0.8
    min_hair_share: float = 0.2

    def __post_init__(self) -> None:
        lo, hi = self.radius_range
        if not 0 < lo < hi:
            raise CoverError(f"head radius_range must be 0 < min < max mm, got {self.radius_range}")
        for name in ("shell", "search_half_width", "inlier_tol", "scalp_resolution_deg"):
            if getattr(self, name) <= 0:
                raise CoverError(f"head {name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.boundary_quantile < 1:
            raise CoverError(f"head boundary_quantile must be in [0, 1), got {self.boundary_quantile}")


@dataclass(frozen=True, eq=False)
class HeadModel:
    """A fitted head: ``center`` ``(3,)`` float64 mm, axis-aligned semi-axes ``radii`` ``(3,)`` mm (x, y, z;
    all equal for a sphere) and the ``scalp`` surface.

    :attr:`radius` (the mean semi-axis) is the boundary radius of the example-strand databases.
    """

    center: np.ndarray
    radii: np.ndarray
    scalp: TriangleMesh

    @property
    def radius(self) -> float:
        """Mean semi-axis, mm."""
        return float(np.mean(self.radii))

    def translated(self, offset: np.ndarray) -> HeadModel:
        """The same head moved by ``offset`` ``(3,)`` mm (scalp included)."""
        off = np.asarray(offset, dtype=np.float64).reshape(3)
        sc = self.scalp
        return HeadModel(np.asarray(self.center, dtype=np.float64) + off, self.radii,
                         TriangleMesh(sc.vertices + off, sc.faces, sc.vertex_labels))

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Approximate signed distance to the head ellipsoid ``(N,)`` mm (< 0 inside) and its unit gradient.

        First-order ``k0 (k0 − 1) / k1`` (``k0 = |q / r|``, ``k1 = |q / r²|``): exact on the surface and
        within a few per cent in the band of a few centimetres where hair lives (used to keep
        synthesized strands out of the head).
        """
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.center
        r = np.asarray(self.radii, dtype=np.float64)
        k0 = np.linalg.norm(q / r, axis=1)
        qrr = q / r**2
        k1 = np.maximum(np.linalg.norm(qrr, axis=1), 1e-12)
        grad = qrr / k1[:, None]
        centre = k0 < 1e-9
        grad[centre] = (0.0, 1.0, 0.0)
        return k0 * (k0 - 1.0) / k1, grad


# ---------------------------------------------------------------------------------------------- fitting
def fit_sphere(points: np.ndarray, *, iterations: int = 10) -> tuple[np.ndarray, float]:
    """Least-squares sphere (algebraic start, then Gauss-Newton on the geometric distance); mm."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 4:
        raise CoverError(f"a sphere needs at least 4 points, got {len(p)}")
    a = np.column_stack([2 * p, np.ones(len(p))])
    sol = np.linalg.lstsq(a, (p**2).sum(axis=1), rcond=None)[0]
    c = sol[:3]
    r = float(np.sqrt(max(sol[3] + c @ c, 1e-12)))
    for _ in range(iterations):
        diff = p - c
        d = np.linalg.norm(diff, axis=1)
        d = np.maximum(d, 1e-12)
        res = d - r
        jac = np.column_stack([-diff / d[:, None], -np.ones(len(p))])
        step = np.linalg.lstsq(jac, -res, rcond=None)[0]
        c, r = c + step[:3], r + float(step[3])
        if np.abs(step).max() < 1e-6:
            break
    return c, abs(r)


def hair_like(points: np.ndarray, orientations: np.ndarray, *, neighbours: int = 12, min_coherence: float = 0.8,
              query: np.ndarray | None = None) -> np.ndarray:
    """``(Q,)`` bool: the points (``query`` rows of ``points``, default all) whose ``neighbours`` nearest
    cloud points have coherent orientations.

    Coherence is the largest eigenvalue of the mean orientation tensor ``mean(o oᵀ)`` (sign-free, in
    [1/3, 1]): about 1 inside hair, where neighbouring fibres run alike, and near 1/3 for random
    orientations — the skin of face, neck and shoulders and scattered stereo noise.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ori = np.asarray(orientations, dtype=np.float64).reshape(-1, 3)
    ori = ori / np.maximum(np.linalg.norm(ori, axis=1, keepdims=True), 1e-12)
    rows = np.arange(len(pts)) if query is None else np.asarray(query, dtype=np.int64)
    k = min(neighbours, len(pts))
    _, idx = cKDTree(pts).query(pts[rows], k=k)
    o = ori[idx.reshape(len(rows), k)]
    tensor = np.einsum("nki,nkj->nij", o, o) / k
    return np.linalg.eigvalsh(tensor)[:, -1] >= min_coherence


def hair_rows(points: np.ndarray, orientations: np.ndarray | None, *, max_points: int, neighbours: int,
              min_coherence: float, min_share: float, rng: np.random.Generator, what: str) -> np.ndarray:
    """Sorted rows of ``points (N, 3)`` a head fit uses: a seeded subset of at most ``max_points``, and of those,
    with ``orientations``, the hair-like ones (:func:`hair_like`) unless fewer than ``max(20, min_share)`` of
    the subset are (then all of it, with a warning naming ``what``)."""
    rows = np.arange(len(points))
    if len(points) > max_points:
        rows = np.sort(rng.choice(len(points), max_points, replace=False))
    if orientations is not None:
        keep = hair_like(points, orientations, neighbours=neighbours, min_coherence=min_coherence, query=rows)
        if keep.sum() >= max(20, min_share * len(rows)):
            return rows[keep]
        log.warning("%s: only %d of %d points look like hair; fitting to all", what, int(keep.sum()), len(rows))
    return rows


def fit_head(points: np.ndarray, *, config: HeadConfig | None = None, initial_center: np.ndarray | None = None,
             orientations: np.ndarray | None = None) -> HeadModel:
    """Fit the head to a hair cloud's points ``(N, 3)`` mm (outliers allowed); see the module docstring.

    With ``orientations`` (the cloud's ``(N, 3)`` sign-free orientations) only hair-like points
    (:func:`hair_like`) take part, so skin and scattered outliers cannot pull the fit.
    """
    cfg = config or HeadConfig()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 20:
        raise CoverError(f"head fitting needs at least 20 points, got {len(pts)}")
    rng = np.random.default_rng(cfg.seed)
    pts = pts[hair_rows(pts, orientations, max_points=cfg.max_points, neighbours=cfg.coherence_neighbours,
                        min_coherence=cfg.min_coherence, min_share=cfg.min_hair_share, rng=rng, what="head")]
    c0 = np.median(pts, axis=0) if initial_center is None else np.asarray(initial_center, dtype=np.float64).reshape(3)

    # 1. coarse-to-fine edge search over the centre
    center, radius, score = c0, 0.5 * sum(cfg.radius_range), -np.inf
    half = cfg.search_half_width
    coarse = max(half / 6, 1.0)
    for spacing, axis_half, n_sub in ((coarse, half, 6000), (coarse / 3, coarse * 1.5, 15000), (1.0, 3.0, 40000)):
        sub = pts if n_sub >= len(pts) else pts[rng.choice(len(pts), n_sub, replace=False)]
        axis = np.arange(-axis_half, axis_half + 1e-9, spacing)
        grid = center + np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        radii, scores = _edge_scores(sub, grid, cfg, bin_width=min(1.0, spacing / 2))
        top = int(np.argmax(scores))
        center, radius, score = grid[top], float(radii[top]), float(scores[top])
    score *= len(pts) / min(len(pts), 40000)  # comparable with full-set scores below
    log.debug("head edge search: centre %s radius %.1f score %.0f", np.round(center, 1), radius, score)

    # 2. inner boundary points by direction, 3. RANSAC + least squares
    boundary = _boundary_points(pts, center, radius, cfg)
    if len(boundary) >= 8:
        c_fit, r_fit, n_in = _ransac_sphere(boundary, cfg, rng)
        if n_in >= max(8, len(boundary) // 4) and cfg.radius_range[0] <= r_fit <= cfg.radius_range[1]:
            r_edge, s_edge = _edge_scores(pts, c_fit[None], cfg)
            log.debug(
                "head RANSAC: %d/%d inliers, centre %s radius %.1f (edge %.1f)",
                n_in,
                len(boundary),
                np.round(c_fit, 1),
                r_fit,
                r_edge[0],
            )
            if s_edge[0] >= 0.9 * score:
                center, radius = c_fit, float(r_edge[0])
    radii = np.full(3, radius)
    # refine to an ellipsoid from the sphere's centre and from the initial one (asymmetric hair, e.g. a side
    # part, can pull the sphere search sideways); keep the best edge score, the sphere's included
    best = float(_edge_scores(pts, center[None], cfg)[1][0])
    for start in (center, c0):
        cand = _refine_ellipsoid(pts, start, radius, cfg)
        if cand is not None and cand[2] > best:
            center, radii, best = cand
    log.info("head: centre %s mm, semi-axes %s mm", np.round(center, 1), np.round(radii, 1))
    return HeadModel(center, radii, scalp_mesh(center, radii, config=cfg))


def fit_ellipsoid(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares axis-aligned ellipsoid ``a x² + b y² + c z² + d x + e y + f z = 1`` → centre, semi-axes (mm)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 6:
        raise CoverError(f"an ellipsoid needs at least 6 points, got {len(p)}")
    shift = p.mean(axis=0)
    q = p - shift
    scale = np.abs(q).max() or 1.0
    q = q / scale
    sol = np.linalg.lstsq(np.column_stack([q**2, q]), np.ones(len(q)), rcond=None)[0]
    a, lin = sol[:3], sol[3:]
    if (a <= 0).any():
        raise CoverError("points do not lie on an ellipsoid")
    c = -lin / (2 * a)
    g = 1 + (a * c**2).sum()
    radii = np.sqrt(g / a)
    return shift + c * scale, radii * scale


def _refine_ellipsoid(pts: np.ndarray, center: np.ndarray, radius: float,
                      cfg: HeadConfig) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Axis-aligned ellipsoid through the inner boundary points seen from ``center``, its scale set by the
    edge criterion; returns ``(centre, semi-axes, edge score)``.

    ``None`` when the boundary points are too few or the ellipsoid is implausible (a semi-axis outside
    ``radius_range`` or an axis ratio above ``max_axis_ratio``).
    """
    c, r = center, np.full(3, radius)
    for _ in range(3):
        boundary = _boundary_points(pts, c, float(np.mean(r)), cfg, radii=r)
        if len(boundary) < 12:
            return None
        resid = np.abs(np.linalg.norm((boundary - c) / r, axis=1) - 1.0) * np.mean(r)
        inl = boundary[resid <= 2 * cfg.inlier_tol]
        if len(inl) < 12:
            return None
        try:
            c, r = fit_ellipsoid(inl)
        except (CoverError, np.linalg.LinAlgError):
            return None
        lo, hi = cfg.radius_range
        if (r < lo).any() or (r > hi).any() or r.max() / r.min() > cfg.max_axis_ratio:
            return None
    # the boundary quantile sits a little outside the scalp: re-set the scale by the edge criterion
    mean_r = float(np.mean(r))
    unit = (pts - c) / r * mean_r
    s_r, s_score = _edge_scores(unit, np.zeros((1, 3)), cfg)
    return c, r * (s_r[0] / mean_r), float(s_score[0])


def _edge_scores(
    pts: np.ndarray, centers: np.ndarray, cfg: HeadConfig, *, bin_width: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Best radius and its one-sided edge score for each candidate centre ``(C, 3)``."""
    r_lo, r_hi = cfg.radius_range
    w = max(round(cfg.shell / bin_width), 1)
    base = r_lo - cfg.shell
    n_bins = int(np.ceil((r_hi + cfg.shell - base) / bin_width)) + 1
    hist = _radial_histograms(
        np.ascontiguousarray(pts, dtype=np.float64),
        np.ascontiguousarray(centers, dtype=np.float64),
        cfg.upper_cut,
        base,
        bin_width,
        n_bins,
    )
    cum = np.concatenate([np.zeros((len(centers), 1)), np.cumsum(hist, axis=1)], axis=1)
    # candidate radius at bin edge j: outside window bins [j, j + w), inside [j - w, j)
    j = np.arange(w, n_bins - w + 1)
    sc = (cum[:, j + w] - cum[:, j]) - cfg.inside_weight * (cum[:, j] - cum[:, j - w])
    best = np.argmax(sc, axis=1)
    return base + j[best] * bin_width, sc[np.arange(len(centers)), best]


@nb.njit(cache=True, nogil=True, parallel=True)
def _radial_histograms(
    pts: np.ndarray, centers: np.ndarray, upper_cut: float, base: float, bin_width: float, n_bins: int
) -> np.ndarray:
    """``(C, n_bins)`` histograms of ``|p - c|`` over the points above ``c_y + upper_cut``, bins from ``base``."""
    hist = np.zeros((centers.shape[0], n_bins), dtype=np.float64)
    for ci in nb.prange(centers.shape[0]):
        cx, cy, cz = centers[ci, 0], centers[ci, 1], centers[ci, 2]
        for i in range(pts.shape[0]):
            if pts[i, 1] <= cy + upper_cut:
                continue
            ex, ey, ez = pts[i, 0] - cx, pts[i, 1] - cy, pts[i, 2] - cz
            b = int(np.floor((np.sqrt(ex * ex + ey * ey + ez * ez) - base) / bin_width))
            if 0 <= b < n_bins:
                hist[ci, b] += 1.0
    return hist


def _fibonacci_directions(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    y = 1 - 2 * i / n
    r = np.sqrt(1 - y**2)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.column_stack([r * np.cos(phi), y, r * np.sin(phi)])


def _boundary_points(
    pts: np.ndarray, center: np.ndarray, radius: float, cfg: HeadConfig, radii: np.ndarray | None = None
) -> np.ndarray:
    """The inner-envelope point of each direction bin (points above the cut, not far inside ``radius``).

    With ``radii`` (an ellipsoid's semi-axes) distances are measured in the ellipsoid's normalized frame
    scaled by ``radius``.
    """
    diff = pts - center
    d = np.linalg.norm(diff if radii is None else diff / radii * radius, axis=1)
    sel = (diff[:, 1] > cfg.upper_cut) & (d > radius - 2 * cfg.shell) & (d < radius + 40.0)
    if sel.sum() < cfg.min_bin_points:
        return np.zeros((0, 3))
    p, dist = pts[sel], d[sel]
    dirs = _fibonacci_directions(cfg.n_directions)
    _, bin_of = cKDTree(dirs).query(diff[sel] / dist[:, None])
    order = np.lexsort((dist, bin_of))
    bins = bin_of[order]
    starts = np.searchsorted(bins, np.arange(cfg.n_directions))
    counts = np.bincount(bins, minlength=cfg.n_directions)
    good = counts >= cfg.min_bin_points
    pick = starts[good] + np.floor(cfg.boundary_quantile * (counts[good] - 1)).astype(np.int64)
    return p[order[pick]]


def _ransac_sphere(p: np.ndarray, cfg: HeadConfig, rng: np.random.Generator) -> tuple[np.ndarray, float, int]:
    """RANSAC sphere over ``p`` (4-point hypotheses, all at once), refined by least squares on the inliers."""
    n = len(p)
    idx = np.stack([rng.choice(n, 4, replace=False) for _ in range(cfg.ransac_iterations)])
    s = p[idx]  # (I, 4, 3)
    a = np.concatenate([2 * s, np.ones((*s.shape[:2], 1))], axis=2)
    rhs = (s**2).sum(axis=2)
    det = np.linalg.det(a)
    ok = np.abs(det) > 1e-6 * np.abs(a).max(axis=(1, 2)) ** 4
    sol = np.linalg.solve(a[ok], rhs[ok][..., None])[..., 0]
    c = sol[:, :3]
    r = np.sqrt(np.maximum(sol[:, 3] + (c**2).sum(axis=1), 0))
    lo, hi = cfg.radius_range
    plausible = (r >= lo) & (r <= hi)
    c, r = c[plausible], r[plausible]
    if len(c) == 0:
        return np.zeros(3), 0.0, 0
    res = np.abs(np.linalg.norm(p[None] - c[:, None], axis=2) - r[:, None])
    counts = (res <= cfg.inlier_tol).sum(axis=1)
    best = int(np.argmax(counts))
    inliers = res[best] <= cfg.inlier_tol
    center, radius = fit_sphere(p[inliers])
    for _ in range(3):
        inliers = np.abs(np.linalg.norm(p - center, axis=1) - radius) <= cfg.inlier_tol
        if inliers.sum() < 4:
            break
        center, radius = fit_sphere(p[inliers])
    return center, radius, int(inliers.sum())


def inset_head(head: HeadModel, depth: float, *, config: HeadConfig | None = None) -> HeadModel:
    """``head`` with every semi-axis ``depth`` mm shorter and its scalp rebuilt there (:func:`scalp_mesh`).

    Why: :func:`fit_head` finds the inner envelope of the *visible* hair; multi-view stereo sees only the
    outer layer, which lies on the hidden layers, so the scalp the roots grow from is deeper. ``depth``
    is that hair-layer thickness (a prior: the cloud of the outer layer alone does not show it).
    """
    if not (np.isfinite(depth) and depth >= 0):
        raise CoverError(f"inset depth must be a non-negative number of mm, got {depth}")
    radii = np.asarray(head.radii, dtype=np.float64) - float(depth)
    if (radii <= 0.25 * np.asarray(head.radii)).any():
        raise CoverError(f"inset depth {depth} mm leaves no head inside semi-axes {np.round(head.radii, 1)} mm")
    center = np.asarray(head.center, dtype=np.float64)
    return HeadModel(center, radii, scalp_mesh(center, radii, config=config))


@dataclass(frozen=True)
class LayerDepthConfig:
    """Parameters of :func:`hair_layer_depth` (mm).

    The depth is ``base + gain * max(s - floor, 0)`` clipped to ``max_depth``, where ``s`` is the median
    :func:`waviness` of the cover samples lying on the upper head within ``band`` mm of the envelope:
    wavy and curly hair stands farther off the scalp than straight hair. The map is calibrated on the
    synthetic styles (``benchmarks/RESULTS.md``); ``floor`` is about the waviness of straight cover
    strands (their noise and the head's curvature under the chord).

    Attributes:
        half_window: the waviness chord runs this far either side of a sample along the strand.
        band: only samples within this distance outside the envelope take part (the hair lying on the
            head, not hanging tails).
        min_elevation: ... and above this height over the centre, as a share of the y semi-axis.
        base / gain / floor / max_depth: the map from waviness to depth.
        min_samples: with fewer qualifying samples the depth is ``base + gain * 0`` (straight-hair prior).
    """

    half_window: float = 10.0
    band: float = 25.0
    min_elevation: float = -0.3
    base: float = 2.5
    gain: float = 16.0
    floor: float = 0.55
    max_depth: float = 16.0
    min_samples: int = 200

    def __post_init__(self) -> None:
        for name in ("half_window", "band", "max_depth"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise CoverError(f"layer depth {name} must be a positive number of mm, got {getattr(self, name)}")
        if not (0 <= self.base <= self.max_depth and self.gain >= 0 and self.floor >= 0):
            raise CoverError(f"layer depth needs 0 <= base <= max_depth, gain >= 0, floor >= 0; got {self}")


def waviness(strands: StrandSet, *, half_window: float = 10.0, step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Sagitta of every interior sample: ``(points (M, 3) float64, sagitta (M,) float64)``, mm.

    The strands are resampled at ``step`` mm; a sample's sagitta is its distance from the midpoint of the
    chord between the samples ``half_window`` mm before and after it on the same strand (samples nearer
    an end than that are left out). Straight hair gives about its noise; a wave of amplitude ``A`` and a
    wavelength near ``4 * half_window`` gives about ``A``.
    """
    dense = strands.resample(spacing=step)
    p = dense.points.astype(np.float64)
    k = max(round(half_window / step), 1)
    i = dense.window_indices(k, k)
    return p[i], np.linalg.norm(p[i] - 0.5 * (p[i - k] + p[i + k]), axis=1)


def hair_layer_depth(cover: StrandSet, envelope: HeadModel, *, config: LayerDepthConfig | None = None) -> float:
    """Depth (mm) of the scalp beneath the fitted envelope, from the waviness of the cover strands.

    Why: the envelope is the inner surface of the *visible* hair; the hidden layers under it are thin
    where hair lies flat (straight, ponytail: 2-4 mm measured) and thick where waves and curls hold it off
    the scalp (wavy 9-12 mm, curly 15 mm). The local spread of the cloud along the envelope normal does
    not show it (the cloud samples the outer layer only; measured correlation with the gap ≈ 0), but the
    waviness of the captured strands lying on the head does, across all six synthetic styles
    (:class:`LayerDepthConfig`). One depth for the whole head: per region the waviness anti-correlates
    with the gap (partings and the crown curve sharply over little hair), so it is pooled.
    """
    cfg = config or LayerDepthConfig()
    pts, sag = waviness(cover, half_window=cfg.half_window)
    radii = np.asarray(envelope.radii, dtype=np.float64)
    q = pts - np.asarray(envelope.center, dtype=np.float64)
    r = np.linalg.norm(q, axis=1)
    u = q / np.maximum(r, 1e-9)[:, None]
    r_env = 1.0 / np.sqrt(((u / radii) ** 2).sum(axis=1))  # envelope radius along u
    on_head = (r - r_env < cfg.band) & (q[:, 1] > cfg.min_elevation * radii[1])
    if on_head.sum() < cfg.min_samples:
        log.info("hair layer depth: %d cover samples on the head, using the straight-hair depth", int(on_head.sum()))
        return float(cfg.base)
    s = float(np.median(sag[on_head]))
    depth = float(min(cfg.base + cfg.gain * max(s - cfg.floor, 0.0), cfg.max_depth))
    log.info("hair layer depth %.1f mm (cover waviness %.2f mm over %d samples)", depth, s, int(on_head.sum()))
    return depth


def head_from_mesh(mesh: TriangleMesh) -> HeadModel:
    """A head model from a given scalp (or head) mesh: the least-squares sphere of its vertices, the mesh as scalp."""
    center, radius = fit_sphere(mesh.vertices)
    return HeadModel(center, np.full(3, radius), mesh)


# ---------------------------------------------------------------------------------------------- scalp surface
def scalp_mesh(center: np.ndarray, radii: float | np.ndarray, *, config: HeadConfig | None = None) -> TriangleMesh:
    """The upper part of the ellipsoid ``(center, radii)`` (a sphere for a scalar) as a triangle mesh, mm.

    Directions (from the centre) above ``scalp_min_elevation_deg``, and above ``scalp_front_elevation_deg``
    over the face, are kept; faces point outward; vertex label ``scalp`` = 1.
    """
    cfg = config or HeadConfig()
    n_lat = max(int(np.ceil(180.0 / cfg.scalp_resolution_deg)), 4)
    n_lon = max(int(np.ceil(360.0 / cfg.scalp_resolution_deg)), 8)
    el = np.linspace(np.pi / 2, -np.pi / 2, n_lat + 1)[1:-1]  # rings between the poles
    az = np.arange(n_lon) * 2 * np.pi / n_lon
    e, a = np.meshgrid(el, az, indexing="ij")
    ring = np.stack([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)], axis=-1).reshape(-1, 3)
    u = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]])
    n_ring = n_lat - 1
    v = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    gi, gj = np.meshgrid(np.arange(n_ring - 1), np.arange(n_lon), indexing="ij")
    i, j = gi.ravel(), gj.ravel()
    quads_a = np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1)], axis=1)
    quads_b = np.stack([v(i, j), v(i + 1, j + 1), v(i, j + 1)], axis=1)
    jj = np.arange(n_lon)
    top = np.stack([np.zeros(n_lon, np.int64), v(0, jj), v(0, jj + 1)], axis=1)
    bottom_pole = len(u) - 1
    bottom = np.stack([np.full(n_lon, bottom_pole), v(n_ring - 1, jj + 1), v(n_ring - 1, jj)], axis=1)
    faces = np.concatenate([top, quads_a, quads_b, bottom]).astype(np.int64)
    # keep the scalp part: above the minimum elevation all round, above the hairline over the face
    horiz = np.maximum(np.hypot(u[:, 0], u[:, 2]), 1e-12)
    front = u[:, 2] > 0.5 * horiz
    allowed = (u[:, 1] >= np.sin(np.radians(cfg.scalp_min_elevation_deg))) & (
        ~front | (u[:, 1] >= np.sin(np.radians(cfg.scalp_front_elevation_deg)))
    )
    inward = (np.cross(u[faces[:, 1]] - u[faces[:, 0]], u[faces[:, 2]] - u[faces[:, 0]]) * u[faces].mean(axis=1)).sum(1) < 0
    faces[inward] = faces[inward][:, ::-1]  # normals point away from the centre
    scale = np.broadcast_to(np.asarray(radii, dtype=np.float64), (3,))
    full = TriangleMesh(np.asarray(center, dtype=np.float64) + scale * u, faces, {"scalp": np.ones(len(u), np.float32)})
    return full.submesh(allowed[faces].all(axis=1))


# ---------------------------------------------------------------------------------------------- roots
def closest_points(mesh: TriangleMesh, points: np.ndarray, *, candidates: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point ``(N, 3)`` float64 and its face ``(N,)`` for each of ``points``, mm.

    Candidate faces are the ``candidates`` nearest by centroid (exact for meshes of even, small triangles
    such as :func:`scalp_mesh`; for very uneven meshes raise ``candidates``).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if mesh.faces.shape[0] == 0:
        raise CoverError("the scalp mesh has no faces")
    tri = mesh.vertices[mesh.faces].astype(np.float64)
    k = min(candidates, len(tri))
    _, idx = cKDTree(tri.mean(axis=1)).query(pts, k=k)
    idx = idx.reshape(len(pts), k)
    q = closest_on_triangles(pts[:, None, :], tri[idx])  # (N, k, 3)
    best = np.argmin(((q - pts[:, None, :]) ** 2).sum(axis=2), axis=1)
    rows = np.arange(len(pts))
    return q[rows, best], idx[rows, best]
