"""Voting fitting of example strands to cover strands (Hu et al. 2014, §5).

For every cover strand ``S_c`` the nearest scalp point is found and ``roots_per_strand`` potential roots
are drawn on the scalp within ``root_radius`` of it. For each potential root the root is attached to the
cover strand as one extra sample, and point-to-point ICP (Besl & McKay) aligns every example strand
``S_e`` to it for ``icp_iterations`` iterations, minimizing Eq. 3::

    E(S_c, T(S_e)) = Σ_i |p(s_c,i) − T(p(s_e,i))|²      (s_e,i: the example sample closest to s_c,i)

A fit is a *vote* when Eq. 4 holds: ``E ≤ T_E · n(S_c)``.

**Units of Eq. 4, as we read the paper.** ``E`` is a sum of squared distances (mm²) and ``n(S_c)`` a count,
so ``T_E`` has units of mm²; the paper states "T_E = 10 mm" and calls it "the tolerance of average
matching error". We take it literally as a bound on the *mean squared* sample distance:
``T_E = 10`` (mm²), i.e. an RMS distance of about 3.2 mm between cover samples and the example.
Reading it as a mean distance of 10 mm (``T_E = 100 mm²``) makes clusters swallow neighbouring wisps;
:func:`threshold_sensitivity` reports the vote and cluster counts over a range of ``T_E`` so the choice
can be checked on any input.

A vote is a point of the 7-D transformation space ``(t_x, t_y, t_z, 10·r_x, 10·r_y, 10·r_z, 100·I)``
(translation mm, Euler angles radians ×10, example index ×100). The density of Eq. 5 is
``ρ(T) = C(T) Σ_i K(|T − T_i| / σ)`` with the Epanechnikov kernel ``K(x) = 1 − x²`` (x < 1), ``σ = 5``, and
``C(T)`` the number of samples of the example, transformed by T, that have an unclaimed cover sample
within ``sqrt(T_E)``. Mean-shift with that kernel moves a
point to the mean of the votes within ``σ``. Clusters are extracted one at a time: the densest mode's
example is transformed by its ``T``, every unclaimed cover strand meeting Eq. 4 against it joins the
cluster, their votes are removed, and the search repeats until no votes are left or ``max_clusters``
are found.

Rotations act about the world origin (the head centre), which is also the centre of the spherical
boundary the examples were simulated on; so examples on the same latitude differ by a rotation about
+y with a small translation, which keeps votes of one wisp close in the transformation space.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numba as nb
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hairfit.errors import ParameterError
from hairfit.strands import StrandSet

__all__ = ["Cluster", "FitConfig", "FitResult", "draw_potential_roots", "fit_direct", "fit_votes", "strand_errors",
           "threshold_sensitivity"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FitConfig:
    """Parameters of the voting fitting (paper values by default).

    Attributes:
        threshold: ``T_E`` of Eq. 4, mm² (mean squared distance per cover sample; see the module docstring).
        sigma: kernel radius of Eq. 5 in the transformation space.
        rotation_scale: weight of the Euler angles (radians) in the transformation space.
        index_scale: weight of the example index in the transformation space.
        roots_per_strand: potential roots drawn per cover strand.
        root_radius: potential roots lie within this distance (mm) of the strand's nearest scalp point.
        icp_iterations: ICP iterations per (cover strand, root, example) fit.
        cover_spacing: cover strands are resampled at this step (mm) for fitting.
        example_spacing: examples are resampled at this step (mm).
        early_exit: after ``early_exit_iteration`` iterations a fit whose error exceeds ``early_exit``×bound
            is abandoned (pruning; the benchmark shows its effect on accuracy).
        max_clusters: stop after this many clusters.
        min_cluster_strands: a mode that claims fewer cover strands than this ends the search for it.
        seed: seed of the potential-root draw.
    """

    threshold: float = 10.0
    sigma: float = 5.0
    rotation_scale: float = 10.0
    index_scale: float = 100.0
    roots_per_strand: int = 5
    root_radius: float = 20.0
    icp_iterations: int = 30
    cover_spacing: float = 4.0
    example_spacing: float = 4.0
    early_exit: float = 4.0
    early_exit_iteration: int = 8
    max_clusters: int = 2000
    min_cluster_strands: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("threshold", "sigma", "rotation_scale", "index_scale", "root_radius", "cover_spacing",
                     "example_spacing", "early_exit"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"fitting parameter {name} must be a positive number, got {v}")
        for name in ("roots_per_strand", "icp_iterations", "max_clusters", "min_cluster_strands", "early_exit_iteration"):
            if int(getattr(self, name)) < 1:
                raise ParameterError(f"fitting parameter {name} must be >= 1, got {getattr(self, name)}")


@dataclass
class Cluster:
    """One extracted mode: ``example`` index, its transform ``rotation`` (3×3) and ``translation`` (mm),
    the claimed cover strand indices, the mode's density and ``C(T)``."""

    example: int
    rotation: np.ndarray
    translation: np.ndarray
    strands: np.ndarray
    density: float
    matched_samples: int

    def transformed(self, examples: StrandSet) -> np.ndarray:
        """The cluster's example strand under its transform, ``(n, 3)`` float64 mm."""
        return examples.strand(self.example).astype(np.float64) @ self.rotation.T + self.translation


@dataclass
class FitResult:
    clusters: list[Cluster]
    n_votes: int
    n_fits: int
    unclaimed: np.ndarray  # cover strand indices that joined no cluster
    timings: dict[str, float] = field(default_factory=dict)

    def claimed_fraction(self, n_cover: int) -> float:
        """Share of the cover strands that joined a cluster."""
        return 1.0 - self.unclaimed.size / max(n_cover, 1)


# --------------------------------------------------------------------------- potential roots


def draw_potential_roots(cover: StrandSet, scalp_points: np.ndarray, *, k: int, radius: float,
                         rng: np.random.Generator) -> np.ndarray:
    """``(S, k, 3)`` potential roots: scalp samples within ``radius`` of each strand's nearest scalp point.

    ``scalp_points`` is a dense ``(M, 3)`` sampling of the scalp surface (mm). Where fewer than ``k``
    scalp samples lie within the radius, samples repeat.
    """
    scalp_points = np.asarray(scalp_points, dtype=np.float64)
    tree = cKDTree(scalp_points)
    d, nearest = tree.query(cover.points.astype(np.float64))
    sid = cover.strand_index
    order = np.lexsort((d, sid))  # per strand, closest point first
    first = order[np.searchsorted(sid[order], np.arange(cover.n_strands))]
    anchor = scalp_points[nearest[first]]
    # k scalp samples drawn uniformly among those within the radius (the samples are area-uniform, so the
    # draw is area-uniform in the disc); 1024 nearest cover a 20 mm disc at spacings down to ~1.2 mm
    kk = min(1024, len(scalp_points))
    dd, nb_idx = tree.query(anchor, k=kk)
    dd = dd.reshape(len(anchor), kk)
    nb_idx = nb_idx.reshape(len(anchor), kk)
    valid = dd <= radius
    valid[:, 0] = True  # the anchor itself always qualifies
    counts = valid.sum(axis=1)
    pick = (rng.random((len(anchor), k)) * counts[:, None]).astype(np.int64)
    # valid entries are a prefix (sorted by distance), so the pick-th valid one is column pick
    return scalp_points[nb_idx[np.arange(len(anchor))[:, None], pick]]


# --------------------------------------------------------------------------- ICP kernel


@nb.njit(cache=True, nogil=True)
def _kabsch(src: np.ndarray, dst: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    cs = np.zeros(3)
    cd = np.zeros(3)
    for i in range(n):
        cs += src[i]
        cd += dst[i]
    cs /= n
    cd /= n
    h = np.zeros((3, 3))
    for i in range(n):
        for a in range(3):
            for b in range(3):
                h[a, b] += (src[i, a] - cs[a]) * (dst[i, b] - cd[b])
    u, _s, vt = np.linalg.svd(h)
    d = np.linalg.det(vt.T @ u.T)
    fix = np.eye(3)
    fix[2, 2] = 1.0 if d >= 0 else -1.0
    r = vt.T @ fix @ u.T
    t = cd - r @ cs
    return r, t


_WINDOW = 6  # after the first ICP iteration a cover sample looks for its closest example sample within ±6


@nb.njit(cache=True, parallel=True)
def _icp_all(c_pts, c_off, roots, jitter, e_pts, e_off, e_azimuth, e_length, n_iter, bound_per_sample, early_factor,
             early_iter, keep_all):
    """ICP of every example against every (cover strand, potential root).

    ``jitter (S, K)`` is added to the initial azimuth of every fit (zero for voting; random for the
    direct-fitting baseline). Returns per fit (S*K*E rows): error E (inf when abandoned, not attempted,
    or above the Eq. 4 bound unless ``keep_all``), rotation (9), translation (3) and the number of
    distinct example samples matched.

    Correspondences: exhaustive at the first iteration and every tenth; in between each cover sample
    searches a window of ±``_WINDOW`` example samples around its previous match (correspondences move
    little between iterations and are ordered along both strands). The loop stops early once the error
    no longer decreases (relative change < 1e-5): further iterations would not move the transform.
    """
    n_c = c_off.size - 1
    n_k = roots.shape[1]
    n_e = e_off.size - 1
    total = n_c * n_k * n_e
    err = np.full(total, np.inf)
    rot = np.zeros((total, 9), dtype=np.float32)
    trans = np.zeros((total, 3), dtype=np.float32)
    matched = np.zeros(total, dtype=np.int32)
    for ci in nb.prange(n_c):
        a, b = c_off[ci], c_off[ci + 1]
        m = b - a + 1
        target = np.empty((m, 3))
        target[: m - 1] = c_pts[a:b]
        pairs = np.empty((m, 3))
        corr = np.zeros(m, dtype=np.int64)
        for kk in range(n_k):
            root = roots[ci, kk]
            target[m - 1] = root
            # extent of the cover strand from the root: the example must be at least this long
            ext = 0.0
            for i in range(m - 1):
                dx = target[i, 0] - root[0]
                dy = target[i, 1] - root[1]
                dz = target[i, 2] - root[2]
                ext = max(ext, np.sqrt(dx * dx + dy * dy + dz * dz))
            az_root = np.arctan2(root[0], root[2])
            bound = bound_per_sample * (m - 1)
            for ei in range(n_e):
                row = (ci * n_k + kk) * n_e + ei
                if e_length[ei] < 0.8 * ext:
                    continue
                ea, eb = e_off[ei], e_off[ei + 1]
                ne = eb - ea
                src = e_pts[ea:eb]
                # initial guess: turn the example about +y to the root's azimuth, then move its sample
                # nearest to the root onto the root
                th = az_root - e_azimuth[ei] + jitter[ci, kk]
                c, s = np.cos(th), np.sin(th)
                r = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
                best = 1e30
                t = np.zeros(3)
                for j in range(ne):
                    px = r[0, 0] * src[j, 0] + r[0, 2] * src[j, 2]
                    py = src[j, 1]
                    pz = r[2, 0] * src[j, 0] + r[2, 2] * src[j, 2]
                    d = (px - root[0]) ** 2 + (py - root[1]) ** 2 + (pz - root[2]) ** 2
                    if d < best:
                        best = d
                        t[0] = root[0] - px
                        t[1] = root[1] - py
                        t[2] = root[2] - pz
                e_val = np.inf
                prev = np.inf
                for it in range(n_iter):
                    full = it % 10 == 0
                    e_val = 0.0
                    for i in range(m):
                        lo, hi = 0, ne
                        if not full:
                            lo = max(corr[i] - _WINDOW, 0)
                            hi = min(corr[i] + _WINDOW + 1, ne)
                        bd = 1e30
                        bj = lo
                        for j in range(lo, hi):
                            qx = r[0, 0] * src[j, 0] + r[0, 1] * src[j, 1] + r[0, 2] * src[j, 2] + t[0] - target[i, 0]
                            qy = r[1, 0] * src[j, 0] + r[1, 1] * src[j, 1] + r[1, 2] * src[j, 2] + t[1] - target[i, 1]
                            qz = r[2, 0] * src[j, 0] + r[2, 1] * src[j, 1] + r[2, 2] * src[j, 2] + t[2] - target[i, 2]
                            d = qx * qx + qy * qy + qz * qz
                            if d < bd:
                                bd = d
                                bj = j
                        corr[i] = bj
                        pairs[i] = src[bj]
                        if i < m - 1:
                            e_val += bd
                    if it == early_iter and e_val > early_factor * bound:
                        break
                    if it == n_iter - 1 or (not full and prev - e_val <= 1e-5 * e_val):
                        break
                    prev = e_val
                    r, t = _kabsch(pairs, target, m)
                if e_val <= bound or (keep_all and np.isfinite(e_val)):
                    err[row] = e_val
                    for u in range(3):
                        for v in range(3):
                            rot[row, 3 * u + v] = r[u, v]
                        trans[row, u] = t[u]
                    seen = np.zeros(ne, dtype=np.bool_)
                    cnt = 0
                    for i in range(m - 1):
                        if not seen[corr[i]]:
                            seen[corr[i]] = True
                            cnt += 1
                    matched[row] = cnt
    return err, rot, trans, matched


# --------------------------------------------------------------------------- voting and clustering


def _example_azimuth(examples: StrandSet) -> np.ndarray:
    """Azimuth (about +y, from +z toward +x) of each example's overall horizontal heading."""
    d = examples.tips.astype(np.float64) - examples.roots.astype(np.float64)
    return np.arctan2(d[:, 0], d[:, 2])


def _strand_errors(cover: StrandSet, curve: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Eq. 3 without re-fitting: Σ over each candidate strand's samples of the squared distance to ``curve``."""
    tree = cKDTree(curve)
    sub = cover.select(candidates)
    d, _ = tree.query(sub.points.astype(np.float64))
    out = np.zeros(sub.n_strands)
    np.add.at(out, sub.strand_index, d * d)
    return out


def fit_votes(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, *,
              config: FitConfig | None = None) -> FitResult:
    """Cluster ``cover`` strands by voting for transformed ``examples`` (§5).

    Args:
        cover: cover strands (mm, world frame).
        examples: example strands of one or more databases, simulated about the origin (mm).
        scalp_points: ``(M, 3)`` dense samples of the scalp surface, mm.
    """
    cfg = config or FitConfig()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    c_rs = cover.resample(spacing=cfg.cover_spacing)
    e_rs = examples.resample(spacing=cfg.example_spacing)
    roots = draw_potential_roots(c_rs, scalp_points, k=cfg.roots_per_strand, radius=cfg.root_radius, rng=rng)
    timings["roots_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    err, rot, trans, _matched = _icp_all(
        c_rs.points.astype(np.float64), c_rs.offsets, roots, np.zeros(roots.shape[:2]), e_rs.points.astype(np.float64),
        e_rs.offsets, _example_azimuth(e_rs), e_rs.lengths(), cfg.icp_iterations, cfg.threshold, cfg.early_exit,
        cfg.early_exit_iteration, False)
    timings["icp_s"] = time.perf_counter() - t0
    n_fits = err.size

    t0 = time.perf_counter()
    ok = np.flatnonzero(np.isfinite(err))
    n_k, n_e = cfg.roots_per_strand, examples.n_strands
    vote_strand = ok // (n_k * n_e)
    vote_example = ok % n_e
    euler = Rotation.from_matrix(rot[ok].reshape(-1, 3, 3).astype(np.float64)).as_euler("xyz") if ok.size else np.zeros((0, 3))
    space = np.concatenate([trans[ok].astype(np.float64), cfg.rotation_scale * euler,
                            cfg.index_scale * vote_example[:, None].astype(np.float64)], axis=1)
    clusters, claimed = _extract_clusters(space, vote_strand, vote_example, c_rs, e_rs, cfg)
    timings["clustering_s"] = time.perf_counter() - t0
    unclaimed = np.flatnonzero(~claimed)
    log.info("voting fit: %d fits, %d votes, %d clusters, %d of %d cover strands unclaimed",
             n_fits, ok.size, len(clusters), unclaimed.size, cover.n_strands)
    return FitResult(clusters, int(ok.size), int(n_fits), unclaimed, timings)


def _kernel_weights(space: np.ndarray, centre: np.ndarray, idx: np.ndarray, sigma: float) -> np.ndarray:
    x2 = np.sum((space[idx] - centre) ** 2, axis=1) / sigma**2
    return np.maximum(1.0 - x2, 0.0)


class _Group:
    """The votes for one example (votes of different examples never share a kernel: index × 100 ≫ σ)."""

    def __init__(self, rows: np.ndarray, space: np.ndarray):
        self.rows = rows
        self.space = space[rows]
        self.tree = cKDTree(self.space)

    def near(self, point: np.ndarray, sigma: float, active: np.ndarray) -> np.ndarray:
        """Global vote rows of the active votes within ``sigma`` of ``point``."""
        local = np.asarray(self.tree.query_ball_point(point, sigma), dtype=np.int64)
        rows = self.rows[local]
        return rows[active[rows]]


def _peaks(group: _Group, sigma: float) -> np.ndarray:
    """Starting modes of a group: vote bins whose kernel density is the largest within ``σ`` (density
    peaks), computed on the votes binned at ``σ/2`` so dense clusters cost little."""
    cell = sigma / 2
    keys, inverse, counts = np.unique(np.floor(group.space / cell).astype(np.int64), axis=0, return_inverse=True,
                                      return_counts=True)
    inverse = inverse.reshape(-1)
    centres = np.zeros((len(keys), group.space.shape[1]))
    np.add.at(centres, inverse, group.space)
    centres /= counts[:, None]
    tree = cKDTree(centres)
    pairs = tree.sparse_distance_matrix(tree, sigma, output_type="coo_matrix")
    w = np.maximum(1.0 - (pairs.data / sigma) ** 2, 0.0) * counts[pairs.col]
    density = np.bincount(pairs.row, weights=w, minlength=len(keys)) + counts  # the diagonal (d = 0) is not stored
    near = pairs.data < sigma
    beaten = np.zeros(len(keys), dtype=bool)
    np.logical_or.at(beaten, pairs.row[near], density[pairs.col[near]] > density[pairs.row[near]])
    return centres[~beaten]


def _euler_xyz(angles: np.ndarray) -> np.ndarray:
    """Rotation matrix of extrinsic x-y-z Euler angles (radians), as ``Rotation.from_euler("xyz", ...)``,
    without its per-call overhead (the cluster search builds one per candidate mode)."""
    a, b, c = angles
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    return np.array([
        [cb * cc, sa * sb * cc - ca * sc, ca * sb * cc + sa * sc],
        [cb * sc, sa * sb * sc + ca * cc, ca * sb * sc - sa * cc],
        [-sb, sa * cb, ca * cb],
    ])  # fmt: skip


def _refine_all(group: _Group, points: np.ndarray, sigma: float, *, iterations: int = 20) -> np.ndarray:
    """Mean-shift of many start points at once over all of a group's votes (the Epanechnikov step)."""
    pts = np.asarray(points, dtype=np.float64).copy()
    for _ in range(iterations):
        pairs = cKDTree(pts).sparse_distance_matrix(group.tree, sigma, output_type="coo_matrix")
        # coincident points have distance 0 and are not stored: add them back from a nearest query
        d0, j0 = group.tree.query(pts, distance_upper_bound=1e-12)
        rows = np.concatenate([pairs.row, np.flatnonzero(np.isfinite(d0))])
        cols = np.concatenate([pairs.col, j0[np.isfinite(d0)]])
        cnt = np.bincount(rows, minlength=len(pts))
        sums = np.zeros_like(pts)
        np.add.at(sums, rows, group.space[cols])
        new = np.where(cnt[:, None] > 0, sums / np.maximum(cnt, 1)[:, None], pts)
        moved = np.abs(new - pts).max(initial=0.0)
        pts = new
        if moved < 1e-3:
            break
    return pts


def _scores_all(group: _Group, modes: np.ndarray, example: np.ndarray, cover_tree: cKDTree, match_radius: float,
                cfg: FitConfig) -> np.ndarray:
    """``C(T) Σ K`` at many modes of one group while every vote is active and no strand is claimed."""
    sigma = cfg.sigma
    pairs = cKDTree(modes).sparse_distance_matrix(group.tree, sigma, output_type="coo_matrix")
    kernel = np.bincount(pairs.row, weights=1.0 - (pairs.data / sigma) ** 2, minlength=len(modes))
    d0, _ = group.tree.query(modes, distance_upper_bound=1e-12)
    kernel += np.isfinite(d0)  # a vote exactly at the mode (distance 0, not stored) weighs 1
    rot = Rotation.from_euler("xyz", modes[:, 3:6] / cfg.rotation_scale).as_matrix()
    curves = np.einsum("mij,nj->mni", rot, example) + modes[:, None, :3]
    d, _ = cover_tree.query(curves.reshape(-1, 3), distance_upper_bound=match_radius)
    c_t = np.isfinite(d).reshape(len(modes), -1).sum(axis=1)
    return c_t * kernel


def _extract_clusters(space, vote_strand, vote_example, cover: StrandSet, examples: StrandSet,
                      cfg: FitConfig) -> tuple[list[Cluster], np.ndarray]:
    """Iterative mode extraction (§5) as a lazy greedy search.

    Candidate modes are the density peaks of every example's votes, each refined by mean-shift. A mode's
    score is ``ρ(T) = C(T) Σ K`` over the *active* votes within σ, where ``C(T)`` counts the samples of the
    example, transformed by T, that have a not yet claimed cover sample within ``sqrt(T_E)`` (our reading
    of "samples on the example strand that have been matched to certain samples on the cover strands").
    Removing votes and claiming strands only lowers scores, so the
    scores are kept in a max-heap and recomputed when popped: a popped mode whose fresh score still beats
    the next one is the dominant mode. Its example, transformed, claims every unclaimed cover strand that
    meets Eq. 4; their votes are removed.
    """
    import heapq

    claimed = np.zeros(cover.n_strands, dtype=bool)
    clusters: list[Cluster] = []
    if len(space) == 0:
        return clusters, claimed
    sigma = cfg.sigma
    active = np.ones(len(space), dtype=bool)
    votes_of_strand = np.split(np.argsort(vote_strand, kind="stable"),
                               np.searchsorted(np.sort(vote_strand), np.arange(1, cover.n_strands)))
    groups: dict[int, _Group] = {}
    order = np.argsort(vote_example, kind="stable")
    bounds = np.searchsorted(vote_example[order], np.arange(examples.n_strands + 1))
    for e in range(examples.n_strands):
        if bounds[e + 1] > bounds[e]:
            groups[e] = _Group(order[bounds[e] : bounds[e + 1]], space)

    def refine(group: _Group, point: np.ndarray) -> np.ndarray:
        for _ in range(20):
            idx = group.near(point, sigma, active)
            if idx.size == 0:
                return point
            new = space[idx].mean(axis=0)
            if np.abs(new - point).max() < 1e-3:
                return new
            point = new
        return point

    def matched_count(e: int, point: np.ndarray) -> int:
        """C(T): samples of the example under T with an unclaimed cover sample within sqrt(T_E)."""
        rmat = _euler_xyz(point[3:6] / cfg.rotation_scale)
        d, nb_idx = cover_tree.query(ex_pts[e] @ rmat.T + point[:3], k=4, distance_upper_bound=match_radius)
        hit = np.isfinite(d)
        hit[hit] = ~claimed[point_strand[nb_idx[hit]]]
        return int(hit.any(axis=1).sum())

    def score(group: _Group, e: int, point: np.ndarray) -> float:
        idx = group.near(point, sigma, active)
        if idx.size == 0:
            return 0.0
        return matched_count(e, point) * float(_kernel_weights(space, point, idx, sigma).sum())

    cover_pts = cover.points.astype(np.float64)
    cover_tree = cKDTree(cover_pts)
    point_strand = cover.strand_index
    match_radius = float(np.sqrt(cfg.threshold))
    reach = match_radius + cfg.example_spacing
    ex_pts = [examples.strand(i).astype(np.float64) for i in range(examples.n_strands)]
    heap: list[tuple[float, int, int, np.ndarray]] = []
    serial = 0
    for e, group in groups.items():
        # every vote is still active here: all peaks of the group are refined and scored at once
        modes = _refine_all(group, _peaks(group, sigma), sigma)
        for mode, sc in zip(modes, _scores_all(group, modes, ex_pts[e], cover_tree, match_radius, cfg), strict=True):
            heapq.heappush(heap, (-sc, serial, e, mode))
            serial += 1
    while heap and len(clusters) < cfg.max_clusters and active.any():
        _, _, e, mode = heapq.heappop(heap)
        group = groups[e]
        fresh = score(group, e, mode)
        if fresh <= 0:
            continue
        if heap and fresh < -heap[0][0] - 1e-9:
            heapq.heappush(heap, (-fresh, serial, e, mode))  # stale: back in line with its fresh score
            serial += 1
            continue
        mode = refine(group, mode)
        rmat = _euler_xyz(mode[3:6] / cfg.rotation_scale)
        curve = ex_pts[e] @ rmat.T + mode[:3]
        # a strand meeting Eq. 4 has a sample within sqrt(T_E) of the example: look only near the curve
        near_pts = np.unique(np.concatenate(cover_tree.query_ball_point(curve, reach)).astype(np.int64))
        candidates = np.unique(point_strand[near_pts]) if near_pts.size else np.zeros(0, np.int64)
        candidates = candidates[~claimed[candidates]]
        members = np.zeros(0, np.int64)
        if candidates.size:
            errors = _strand_errors(cover, curve, candidates)
            members = candidates[errors <= cfg.threshold * cover.counts[candidates]]
        if members.size < cfg.min_cluster_strands:
            continue
        clusters.append(Cluster(e, rmat, mode[:3].copy(), members, fresh, matched_count(e, mode)))
        claimed[members] = True
        for m in members:  # per claimed strand: drop its votes
            active[votes_of_strand[m]] = False
        heapq.heappush(heap, (-score(group, e, mode), serial, e, mode))  # the same example may explain another wisp
        serial += 1
    return clusters, claimed


def threshold_sensitivity(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, *,
                          thresholds: tuple[float, ...] = (2.5, 5.0, 10.0, 20.0, 40.0, 100.0),
                          config: FitConfig | None = None) -> list[dict[str, float]]:
    """Votes, clusters and unclaimed strands for each ``T_E`` (mm²): the sensitivity of the unit reading."""
    base = config or FitConfig()
    rows = []
    for te in thresholds:
        cfg = FitConfig(**{**base.__dict__, "threshold": te})
        res = fit_votes(cover, examples, scalp_points, config=cfg)
        rows.append({"threshold_mm2": te, "rms_mm": float(np.sqrt(te)), "votes": res.n_votes,
                     "clusters": len(res.clusters), "unclaimed": int(res.unclaimed.size)})
    return rows


def fit_direct(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, *, inits: int = 5,
               config: FitConfig | None = None) -> FitResult:
    """The direct-fitting baseline of the paper's Fig. 11 (Bradley et al. 2013, adapted to hair).

    Every example is started from ``inits`` random rigid placements per cover strand (a random potential
    root and a random turn about +y), aligned by ICP, and each cover strand keeps the single fit with
    the smallest error — no voting. Each cover strand whose best fit meets Eq. 4 becomes a one-strand
    cluster; the others stay unclaimed.
    """
    cfg = config or FitConfig()
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    c_rs = cover.resample(spacing=cfg.cover_spacing)
    e_rs = examples.resample(spacing=cfg.example_spacing)
    roots = draw_potential_roots(c_rs, scalp_points, k=inits, radius=cfg.root_radius, rng=rng)
    jitter = rng.uniform(-np.pi, np.pi, size=roots.shape[:2])
    err, rot, trans, matched = _icp_all(
        c_rs.points.astype(np.float64), c_rs.offsets, roots, jitter, e_rs.points.astype(np.float64), e_rs.offsets,
        _example_azimuth(e_rs), e_rs.lengths(), cfg.icp_iterations, cfg.threshold, np.inf, cfg.icp_iterations, True)
    per = err.reshape(c_rs.n_strands, -1)
    best = np.argmin(per, axis=1)
    best_err = per[np.arange(c_rs.n_strands), best]
    ok = np.isfinite(best_err) & (best_err <= cfg.threshold * c_rs.counts)
    clusters = []
    for ci in np.flatnonzero(ok):
        row = ci * per.shape[1] + best[ci]
        clusters.append(Cluster(int(best[ci] % examples.n_strands), rot[row].reshape(3, 3).astype(np.float64),
                                trans[row].astype(np.float64), np.array([ci]), float(-best_err[ci]), int(matched[row])))
    return FitResult(clusters, int(ok.sum()), int(err.size), np.flatnonzero(~ok),
                     {"icp_s": time.perf_counter() - t0})


def strand_errors(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, *,
                  config: FitConfig | None = None) -> np.ndarray:
    """Per cover strand, the smallest mean squared fitting error (mm²) over all examples and roots.

    Used to rank example databases: strands with no fit under ``early_exit`` × the bound get ``inf``.
    """
    cfg = config or FitConfig()
    rng = np.random.default_rng(cfg.seed)
    c_rs = cover.resample(spacing=cfg.cover_spacing)
    e_rs = examples.resample(spacing=cfg.example_spacing)
    roots = draw_potential_roots(c_rs, scalp_points, k=cfg.roots_per_strand, radius=cfg.root_radius, rng=rng)
    err, _, _, _ = _icp_all(
        c_rs.points.astype(np.float64), c_rs.offsets, roots, np.zeros(roots.shape[:2]), e_rs.points.astype(np.float64),
        e_rs.offsets, _example_azimuth(e_rs), e_rs.lengths(), cfg.icp_iterations, cfg.threshold, cfg.early_exit,
        cfg.early_exit_iteration, True)
    return err.reshape(c_rs.n_strands, -1).min(axis=1) / c_rs.counts
