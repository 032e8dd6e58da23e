"""Voting fitting of example strands to cover strands (Hu et al. 2014, §5).

For every cover strand ``S_c`` the nearest scalp point is found and ``roots_per_strand`` potential roots
are drawn on the scalp within ``root_radius`` of it. For each potential root the root is attached to the
cover strand as one extra sample, and point-to-point ICP (Besl & McKay) aligns every example strand
``S_e`` to it for at most ``icp_iterations`` iterations, minimizing Eq. 3::

    E(S_c, T(S_e)) = Σ_i |p(s_c,i) − T(p(s_e,i))|²      (s_e,i: the example sample closest to s_c,i)

A fit is a *vote* when Eq. 4 holds: ``E ≤ T_E · n(S_c)`` (the sum over the cover samples; the attached
root guides the fit but is not counted).

**How the paper's units are read.**

* ``T_E`` (Eq. 4). ``E`` is a sum of squared distances (mm²) and ``n(S_c)`` a count, so ``T_E`` has units
  of mm²; the paper states "T_E = 10 mm" and calls it "the tolerance of average matching error". We take
  it as a bound on the *mean squared* sample distance: ``T_E = 10`` mm², an RMS distance of about 3.2 mm
  between cover samples and the example. Reading it as a mean distance of 10 mm (``T_E = 100`` mm²)
  makes clusters swallow neighbouring wisps; :func:`threshold_sensitivity` reports the vote and cluster
  counts over a range of ``T_E`` so the choice can be checked on any input.
* The transformation space. A vote is the point ``(t_x, t_y, t_z, 10·a, 10·b, 10·c)`` plus the example
  index ``I``: translation in mm, rotation ``R = R_y(a) R_x(b) R_z(c)`` as Euler angles in radians scaled
  by ``rotation_scale = 10`` (so 0.1 rad weighs as 1 mm), about the world origin (the head centre, also
  the centre of the sphere the examples were simulated on). The paper does not name its Euler
  convention; yaw about +y first keeps the common motion of examples — a turn about the vertical axis
  — on one coordinate, far from gimbal lock, and that coordinate (and the roll) is treated as periodic.
  The index enters scaled by ``index_scale = 100``, so that votes for different examples never share a
  kernel (``100 ≫ σ``): the search is run per example, which is exactly what the scaling achieves.
* ``σ = 5`` (Eq. 5) is the kernel radius in those units: 5 mm of translation or 0.5 rad of rotation.

The density of Eq. 5 is ``ρ(T) = C(T) Σ_i K(|T − T_i| / σ)`` with the Epanechnikov kernel
``K(x) = 1 − x²`` (x < 1) and ``C(T)`` the number of samples of the example, transformed by T, that have a
cover sample of a not yet claimed strand within ``sqrt(T_E)`` (our reading of "samples on the example
strand that have been matched to certain samples on the cover strands"). Mean-shift with that kernel
moves a point to the mean of the votes within ``σ``.

**The mode search** (compiled, :mod:`hairfit._fit_kernels`). Seeds are one vote per occupied
``σ``-cell of the transformation space (the densest cells first, at most ``max_seeds``); each is
mean-shifted to its mode, and coinciding modes are merged. Clusters are then extracted one at a time,
as in the paper: the densest mode's example is transformed by its ``T``, every unclaimed cover strand
meeting Eq. 4 against it joins the cluster, their votes are removed, and the search repeats (a lazy
greedy over a max-heap: removing votes only lowers scores). When the modes are used up while votes
remain, the remaining votes are seeded again (``rounds``), until no votes are left, a round finds
nothing, or ``max_clusters`` are found.

**Pruning.** ``early_exit`` lists ``(iteration, factor)`` checkpoints: a fit whose error at that
iteration exceeds factor × the Eq. 4 bound is abandoned (a fit that far off after a few iterations
does not come back under the bound; ``benchmarks/bench_fitting.py`` measures the votes it costs and
``benchmarks/bench_hairstyle.py`` the accuracy). ICP also stops as soon as its correspondences stop
changing, and examples shorter than 0.8 × the cover strand's extent from the root are not tried.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numba as nb
import numpy as np
from scipy.spatial import cKDTree

from hairfit import _fit_kernels as kern
from hairfit.errors import ParameterError
from hairfit.grid import cell_index
from hairfit.strands import StrandSet

__all__ = ["Cluster", "FitConfig", "FitResult", "PieceFits", "angles_to_matrices", "angles_to_matrix",
           "draw_potential_roots", "fit_direct", "fit_votes", "split_strands", "strand_errors",
           "threshold_sensitivity"]

log = logging.getLogger(__name__)

#: Pull of each ICP rotation toward the previous one, relative to the point spread (see _fit_kernels).
_PULL = 1e-3


@dataclass(frozen=True)
class FitConfig:
    """Parameters of the voting fitting (§5). The first six are the paper's, at its values.

    Attributes:
        threshold: ``T_E`` of Eq. 4, mm² (mean squared distance per cover sample; see the module docstring;
            paper: 10).
        sigma: ``σ`` of Eq. 5, the kernel radius of the mean shift in the transformation space (paper: 5).
        roots_per_strand: potential roots drawn per cover strand (paper: 5).
        root_radius: mm; potential roots lie within this distance of the strand's nearest scalp point
            (paper: 20).
        icp_iterations: ICP iterations per (cover strand, root, example) fit, at most (paper: 30).
        index_scale: weight of the example index in the 7-dimensional transformation space (only checked
            to be ≫ ``σ``: the search runs per example, which is what a large scale achieves).

    The rest are this implementation's:

    Attributes:
        rotation_scale: weight of the Euler angles (radians) in the transformation space.
        cover_spacing: mm; cover strands are resampled at this step for fitting.
        max_piece_length: mm; cover strands longer than this are fitted as pieces of at most this length
            (a long strand rarely matches one example within ``T_E`` over its whole length, while its
            pieces do, and the voting joins pieces that one example explains).
        example_spacing: mm; examples are resampled at this step.
        early_exit: ``(iteration, factor)`` pruning checkpoints: a fit whose error after ``iteration`` ICP
            steps exceeds ``factor`` × the Eq. 4 bound is abandoned; ``()`` disables pruning.
        max_clusters: stop after this many clusters.
        min_cluster_strands: a mode that claims fewer cover strands than this yields no cluster.
        max_seeds: mean-shift seeds per round, at most (the densest vote cells first).
        rounds: seeding rounds over the votes left by the previous round.
        seed: seed of the potential-root draw.
    """

    threshold: float = 10.0
    sigma: float = 5.0
    roots_per_strand: int = 5
    root_radius: float = 20.0
    icp_iterations: int = 30
    index_scale: float = 100.0
    rotation_scale: float = 10.0
    cover_spacing: float = 4.0
    max_piece_length: float = 60.0
    example_spacing: float = 4.0
    early_exit: tuple[tuple[int, float], ...] = ((2, 10.0), (8, 3.0))
    max_clusters: int = 5000
    min_cluster_strands: int = 1
    max_seeds: int = 50_000
    rounds: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("threshold", "sigma", "rotation_scale", "index_scale", "root_radius", "cover_spacing",
                     "max_piece_length", "example_spacing"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"fitting parameter {name} must be a positive number, got {v}")
        for name in ("roots_per_strand", "icp_iterations", "max_clusters", "min_cluster_strands", "max_seeds", "rounds"):
            if int(getattr(self, name)) < 1:
                raise ParameterError(f"fitting parameter {name} must be >= 1, got {getattr(self, name)}")
        if self.index_scale < 2 * self.sigma:
            raise ParameterError(f"index_scale ({self.index_scale}) must exceed 2 sigma so examples do not mix")
        for item in self.early_exit:
            if len(item) != 2 or int(item[0]) < 0 or not (np.isfinite(item[1]) and item[1] >= 1):
                raise ParameterError(f"early_exit entries must be (iteration >= 0, factor >= 1), got {item!r}")

    def _early(self) -> tuple[np.ndarray, np.ndarray]:
        it = np.array([int(i) for i, _ in self.early_exit], dtype=np.int64)
        fac = np.array([float(f) for _, f in self.early_exit], dtype=np.float64)
        return it, fac


@dataclass
class Cluster:
    """One extracted mode: ``example`` index, its transform ``rotation`` (3×3) and ``translation`` (mm),
    the claimed cover strand indices, the mode's density ``ρ`` and ``C(T)``."""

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
class PieceFits:
    """Each fitted cover piece's own best fit: ``example (S,)`` int64 (``-1`` where the piece has no fit
    meeting Eq. 4), its ``rotation (S, 3, 3)`` and ``translation (S, 3)`` (mm), and ``error (S,)`` the mean
    squared sample distance (mm², ``inf`` where none)."""

    example: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    error: np.ndarray

    def curve(self, piece: int, examples: StrandSet) -> np.ndarray | None:
        """Piece ``piece``'s fitted example under its own transform, ``(n, 3)`` float64 mm (None without a fit)."""
        e = int(self.example[piece])
        if e < 0:
            return None
        return examples.strand(e).astype(np.float64) @ self.rotation[piece].T + self.translation[piece]


@dataclass
class FitResult:
    """What the fitting found.

    Attributes:
        clusters: the extracted modes; their ``strands`` index ``strands`` below.
        strands: the strands that were fitted: the cover strands resampled at ``cover_spacing`` and split
            into pieces of at most ``max_piece_length`` (mm, head-centred frame).
        parent: ``(len(strands),)`` int64, the input cover strand each fitted piece comes from.
        n_votes, n_fits: valid votes and ICP fits.
        unclaimed: indices into ``strands`` of the pieces that joined no cluster.
        timings: seconds per stage; stats: counters of the mode search.
        best: each piece's own fit of smallest error among its votes (the direct baseline: its accepted fit);
            synthesis takes a wisp member's hidden root side and tail from it (:class:`hairfit.synthesis.OwnEndConfig`).
    """

    clusters: list[Cluster]
    strands: StrandSet
    parent: np.ndarray
    n_votes: int
    n_fits: int
    unclaimed: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    stats: dict[str, float] = field(default_factory=dict)
    best: PieceFits | None = None

    def claimed_fraction(self) -> float:
        """Share of the fitted cover length that joined a cluster."""
        lengths = self.strands.lengths()
        total = float(lengths.sum())
        return 1.0 - float(lengths[self.unclaimed].sum()) / total if total > 0 else 0.0


def angles_to_matrix(angles: np.ndarray) -> np.ndarray:
    """``R = R_y(a) R_x(b) R_z(c)`` for ``angles = (a, b, c)`` radians (the fitting's Euler convention)."""
    r = np.empty((3, 3))
    a, b, c = (float(v) for v in np.asarray(angles, dtype=np.float64).reshape(3))
    kern.ypr_to_matrix(a, b, c, r)
    return r


def angles_to_matrices(angles: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)``: :func:`angles_to_matrix` of each row of ``angles (N, 3)``, in one kernel call."""
    a = np.ascontiguousarray(np.asarray(angles, dtype=np.float64).reshape(-1, 3))
    out = np.empty((len(a), 3, 3))
    kern.ypr_to_matrices(a, out)
    return out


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


# --------------------------------------------------------------------------- ICP


def _example_azimuth(examples: StrandSet) -> np.ndarray:
    """Azimuth (about +y, from +z toward +x) of each example's overall horizontal heading."""
    d = examples.tips.astype(np.float64) - examples.roots.astype(np.float64)
    return np.arctan2(d[:, 0], d[:, 2])


def _icp(c_rs: StrandSet, e_rs: StrandSet, roots: np.ndarray, jitter: np.ndarray, cfg: FitConfig, mode: int,
         early: tuple[np.ndarray, np.ndarray], in_place: np.ndarray | None = None
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    turn = np.ones(e_rs.n_strands) if in_place is None else np.where(np.asarray(in_place, dtype=bool), 0.0, 1.0)
    return kern.icp_fits(
        np.ascontiguousarray(c_rs.points, dtype=np.float64), c_rs.offsets, np.ascontiguousarray(roots, dtype=np.float64),
        np.ascontiguousarray(jitter, dtype=np.float64), np.ascontiguousarray(e_rs.points, dtype=np.float64),
        e_rs.offsets, _example_azimuth(e_rs), e_rs.lengths().astype(np.float64), int(cfg.icp_iterations),
        float(cfg.threshold), early[0], early[1], _PULL, mode, float(cfg.rotation_scale), nb.get_num_threads(), turn)


def split_strands(strands: StrandSet, max_length: float) -> tuple[StrandSet, np.ndarray]:
    """Each strand cut into ``ceil(L / max_length)`` pieces of equal sample count (neighbouring pieces share
    their boundary sample); returns the pieces and the index of the strand each comes from."""
    counts = strands.counts
    k = np.maximum(np.ceil(strands.lengths() / max_length).astype(np.int64), 1)
    k = np.minimum(k, np.maximum(counts - 1, 1))  # at least two samples per piece
    parent = np.repeat(np.arange(strands.n_strands), k)
    j = np.arange(parent.size) - np.repeat(np.cumsum(k) - k, k)
    span = (counts - 1)[parent]
    lo = np.round(j * span / k[parent]).astype(np.int64)
    hi = np.round((j + 1) * span / k[parent]).astype(np.int64)
    n = hi - lo + 1
    start = strands.offsets[:-1][parent] + lo
    idx = np.repeat(start - np.cumsum(n) + n, n) + np.arange(n.sum())
    return StrandSet.from_counts(strands.points[idx], n), parent


def _stratified_turns(roots: np.ndarray) -> np.ndarray:
    """``(S, K)`` extra initial turns: the k-th potential root of every strand starts its examples turned a
    further ``2πk / K`` about +y, so that the K fits of a (strand, example) pair also start from K
    headings (a strand combed sideways or back is missed when every start hangs the example outward)."""
    n_k = roots.shape[1]
    return np.ascontiguousarray(np.broadcast_to(2 * np.pi * np.arange(n_k) / n_k, roots.shape[:2]))


def _prepare(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, cfg: FitConfig, k: int,
             rng: np.random.Generator) -> tuple[StrandSet, np.ndarray, StrandSet, np.ndarray]:
    if cover.n_strands == 0 or examples.n_strands == 0:
        raise ParameterError(f"fitting needs cover strands and examples, got {cover.n_strands} and {examples.n_strands}")
    c_rs, parent = split_strands(cover.resample(spacing=cfg.cover_spacing), cfg.max_piece_length)
    e_rs = examples.resample(spacing=cfg.example_spacing)
    roots = draw_potential_roots(c_rs, scalp_points, k=k, radius=cfg.root_radius, rng=rng)
    return c_rs, parent, e_rs, roots


# --------------------------------------------------------------------------- voting and clustering


def fit_votes(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, *,
              config: FitConfig | None = None, example_weight: np.ndarray | None = None,
              in_place: np.ndarray | None = None) -> FitResult:
    """Cluster ``cover`` strands by voting for transformed ``examples`` (§5).

    Args:
        cover: cover strands (mm, head-centred frame of the examples).
        examples: example strands of one or more databases, simulated about the origin (mm).
        scalp_points: ``(M, 3)`` dense samples of the scalp surface, mm.
        example_weight: ``(E,)`` factor on the density of each example's modes when clusters are extracted
            (default 1: the paper's order; user-sketched examples weigh more, :mod:`hairfit.sketch`).
        in_place: ``(E,)`` bool, examples whose ICP starts where they lie instead of turned toward the root's
            azimuth (user-sketched examples are drawn where the hair is).

    Cluster strand indices refer to :attr:`FitResult.strands`: ``cover`` resampled at ``cover_spacing``
    and split into pieces of at most ``max_piece_length`` (in order; ``FitResult.parent`` maps back).
    """
    cfg = config or FitConfig()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    c_rs, parent, e_rs, roots = _prepare(cover, examples, scalp_points, cfg, cfg.roots_per_strand, rng)
    timings["roots_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    err, coords, _, matched, iters = _icp(c_rs, e_rs, roots, _stratified_turns(roots), cfg, kern.MODE_VOTES,
                                          cfg._early(), in_place)
    timings["icp_s"] = time.perf_counter() - t0
    n_fits = err.size

    t0 = time.perf_counter()
    ok = np.flatnonzero(np.isfinite(err))
    n_k, n_e = cfg.roots_per_strand, examples.n_strands
    clusters, claimed, stats = _cluster_votes(coords[ok].astype(np.float64), ok % n_e, ok // (n_k * n_e), c_rs, e_rs, cfg,
                                              example_weight)
    timings["clustering_s"] = time.perf_counter() - t0
    best = _best_votes(err, coords, n_k * n_e, n_e, c_rs, cfg)
    del err, coords, matched
    unclaimed = np.flatnonzero(~claimed)
    stats["icp_iterations_per_fit"] = float(iters.sum() / max(n_fits, 1))
    log.info("voting fit: %d fits, %d votes, %d clusters, %d of %d cover pieces unclaimed",
             n_fits, ok.size, len(clusters), unclaimed.size, c_rs.n_strands)
    return FitResult(clusters, c_rs, parent, int(ok.size), int(n_fits), unclaimed, timings, stats, best)


def _best_votes(err: np.ndarray, coords: np.ndarray, per_strand: int, n_e: int, c_rs: StrandSet,
                cfg: FitConfig) -> PieceFits:
    """Each piece's vote of smallest error (``per_strand`` rows per piece, ``inf`` where no vote)."""
    n_s = c_rs.n_strands
    # a piece's fits are one block of rows: the first of its smallest finite error (non-votes are inf)
    block = err.reshape(n_s, per_strand)
    pick = np.argmin(block, axis=1)
    who = np.flatnonzero(np.isfinite(block[np.arange(n_s), pick]))
    rows = who * per_strand + pick[who]
    example = np.full(n_s, -1, dtype=np.int64)
    rotation = np.tile(np.eye(3), (n_s, 1, 1))
    translation = np.zeros((n_s, 3))
    error = np.full(n_s, np.inf)
    example[who] = rows % n_e
    translation[who] = coords[rows, :3]
    rotation[who] = angles_to_matrices(coords[rows, 3:6].astype(np.float64) / cfg.rotation_scale)
    error[who] = err[rows] / c_rs.counts[who]
    return PieceFits(example, rotation, translation, error)


@dataclass(frozen=True, eq=False)
class _PointGrid:
    """Cover samples in a dense uniform grid (cells along z contiguous), as the kernels expect."""

    points: np.ndarray  # (P, 3) float64, sorted by cell
    strand: np.ndarray  # (P,) int64 strand of each sorted point
    starts: np.ndarray
    origin: np.ndarray
    dims: np.ndarray
    cell: float

    @classmethod
    def build(cls, strands: StrandSet, cell: float, *, max_cells: int = 4_000_000) -> _PointGrid:
        pts = strands.points.astype(np.float64)
        idx = cell_index(pts, cell, max_cells=max_cells)
        return cls(np.ascontiguousarray(pts[idx.order]), strands.strand_index[idx.order].astype(np.int64), idx.starts,
                   idx.origin, idx.dims, idx.cell)


def vote_index(x: np.ndarray, example: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bucket votes ``x (V, 6)`` of ``example (V,)`` by (example, σ-cell of the translation), as the mode
    search kernels expect: returns ``order`` (the votes sorted by bucket), the sorted distinct bucket keys
    ``ukeys (B,)`` and ``ustart (B + 1,)``, the first sorted row of each bucket (int64)."""
    keys = kern.vote_keys(np.ascontiguousarray(x, dtype=np.float64), np.asarray(example, dtype=np.int64), float(sigma))
    order = np.argsort(keys, kind="stable")
    ukeys, ustart = np.unique(keys[order], return_index=True)
    return order, ukeys, np.append(ustart, len(keys)).astype(np.int64)


def _cell_seeds(x: np.ndarray, example: np.ndarray, rows: np.ndarray, sigma: float, limit: int) -> np.ndarray:
    """One vote per occupied σ-cell (6-D, per example) among ``rows``; the most populated cells first."""
    ijk = np.floor(x[rows] / sigma).astype(np.int64)
    # a hash of (example, 6 cell indices); a rare collision only merges two seeds' cells
    mult = np.array([0x9E3779B1, 0x85EBCA77, 0xC2B2AE3D, 0x27D4EB2F, 0x165667B1, 0xD3A2646C], dtype=np.int64)
    h = (ijk * mult).sum(axis=1) + example[rows].astype(np.int64) * np.int64(0x61C88647)
    _, first, counts = np.unique(h, return_index=True, return_counts=True)
    order = np.argsort(-counts, kind="stable")[:limit]
    return rows[first[order]]


def _cluster_votes(x: np.ndarray, vote_example: np.ndarray, vote_strand: np.ndarray, c_rs: StrandSet, e_rs: StrandSet,
                   cfg: FitConfig, example_weight: np.ndarray | None = None
                   ) -> tuple[list[Cluster], np.ndarray, dict[str, float]]:
    """Mode search and iterative extraction over votes ``x (V, 6)`` (see the module docstring);
    ``example_weight (E,)`` multiplies each example's mode scores (default 1)."""
    n_s = c_rs.n_strands
    claimed = np.zeros(n_s, dtype=np.bool_)
    stats: dict[str, float] = {"seeds": 0.0, "modes": 0.0, "rounds": 0.0}
    if len(x) == 0:
        return [], claimed, stats
    sigma, period = float(cfg.sigma), float(2 * np.pi * cfg.rotation_scale)
    e_weight = (np.ones(e_rs.n_strands) if example_weight is None
                else np.ascontiguousarray(example_weight, dtype=np.float64).reshape(e_rs.n_strands))
    order, ukeys, ustart = vote_index(x, vote_example, sigma)
    x = np.ascontiguousarray(x[order])
    vote_example = vote_example[order].astype(np.int64)
    vote_strand = vote_strand[order].astype(np.int64)
    by_strand = np.argsort(vote_strand, kind="stable").astype(np.int64)
    by_strand_start = np.searchsorted(vote_strand[by_strand], np.arange(n_s + 1)).astype(np.int64)
    grid = _PointGrid.build(c_rs, float(np.sqrt(cfg.threshold)))
    c_pts = np.ascontiguousarray(c_rs.points, dtype=np.float64)
    e_pts = np.ascontiguousarray(e_rs.points, dtype=np.float64)
    active = np.ones(len(x), dtype=np.bool_)
    out_q = np.zeros((n_s, 6))
    out_e = np.zeros(n_s, dtype=np.int64)
    out_density = np.zeros(n_s)
    out_matched = np.zeros(n_s, dtype=np.int64)
    out_members = np.zeros(n_s, dtype=np.int64)
    out_member_start = np.zeros(n_s + 1, dtype=np.int64)
    n_out = 0
    max_clusters = min(int(cfg.max_clusters), n_s)
    for _round in range(cfg.rounds):
        rows = np.flatnonzero(active)
        if rows.size == 0 or n_out >= max_clusters:
            break
        t0 = time.perf_counter()
        seeds = _cell_seeds(x, vote_example, rows, sigma, cfg.max_seeds)
        t1 = time.perf_counter()
        modes = kern.mean_shift(x, active, ukeys, ustart, seeds, vote_example, sigma, period, 10)
        mode_example = vote_example[seeds]
        # merge modes that converged to the same point
        snap = np.round(modes / (0.05 * sigma)).astype(np.int64)
        _, uniq = np.unique(np.column_stack([mode_example, snap]), axis=0, return_index=True)
        modes, mode_example = np.ascontiguousarray(modes[uniq]), mode_example[uniq]
        t2 = time.perf_counter()
        stats["seeds"] += seeds.size
        stats["modes"] += len(modes)
        stats["rounds"] += 1
        mode_c, mode_k = kern.score_modes(x, active, ukeys, ustart, modes, mode_example, grid.points, grid.strand, grid.starts,
                                  grid.origin, grid.dims, grid.cell, e_pts, e_rs.offsets, float(cfg.threshold), sigma,
                                  period, float(cfg.rotation_scale), claimed)
        t3 = time.perf_counter()
        before = n_out
        n_out = kern.extract_clusters(
            x, vote_example, vote_strand, ukeys, ustart, active, modes, mode_example, mode_c, mode_k, by_strand, by_strand_start,
            c_pts,
            c_rs.offsets, grid.points, grid.strand, grid.starts, grid.origin, grid.dims, grid.cell, e_pts, e_rs.offsets,
            float(cfg.threshold), sigma, period, float(cfg.rotation_scale), max_clusters, int(cfg.min_cluster_strands),
            claimed, out_q, out_e, out_density, out_matched, out_members, out_member_start, n_out, e_weight)
        t4 = time.perf_counter()
        for name, secs in (("seeding_s", t1 - t0), ("mean_shift_s", t2 - t1), ("scoring_s", t3 - t2), ("extraction_s", t4 - t3)):
            stats[name] = stats.get(name, 0.0) + secs
        log.debug("clustering round %d: %d seeds, %d modes, %d clusters (%d new)", _round, seeds.size, len(modes),
                  n_out, n_out - before)
        if n_out == before:
            break
    clusters = []
    for k in range(n_out):  # one small object per cluster
        q = out_q[k]
        clusters.append(Cluster(int(out_e[k]), angles_to_matrix(q[3:6] / cfg.rotation_scale), q[:3].copy(),
                                out_members[out_member_start[k] : out_member_start[k + 1]].copy(), float(out_density[k]),
                                int(out_matched[k])))
    stats["active_votes_left"] = float(active.sum())
    return clusters, claimed, stats


def threshold_sensitivity(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, *,
                          thresholds: tuple[float, ...] = (2.5, 5.0, 10.0, 20.0, 40.0, 100.0),
                          config: FitConfig | None = None) -> list[dict[str, float]]:
    """Votes, clusters and unclaimed strands for each ``T_E`` (mm²): the sensitivity of the unit reading."""
    base = config or FitConfig()
    rows = []
    for te in thresholds:
        cfg = replace(base, threshold=te)
        res = fit_votes(cover, examples, scalp_points, config=cfg)
        rows.append({"threshold_mm2": te, "rms_mm": float(np.sqrt(te)), "votes": res.n_votes,
                     "clusters": len(res.clusters), "unclaimed": int(res.unclaimed.size)})
    return rows


# --------------------------------------------------------------------------- the direct baseline and ranking


def fit_direct(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, *, inits: int = 5,
               config: FitConfig | None = None) -> FitResult:
    """The direct-fitting baseline of the paper's Fig. 11 (Bradley et al. 2013, adapted to hair).

    Every example is started from ``inits`` random rigid placements per cover strand (a random potential
    root and a random turn about +y), aligned by ICP, and each cover strand keeps the single fit with
    the smallest error — no voting. Each cover strand whose best fit meets Eq. 4 becomes a one-strand
    cluster; the others stay unclaimed. The same pruning checkpoints as the voting apply, relative to
    the Eq. 4 bound (a fit pruned there could not have been a strand's accepted best fit).
    """
    cfg = config or FitConfig()
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    c_rs, parent, e_rs, roots = _prepare(cover, examples, scalp_points, cfg, inits, rng)
    jitter = rng.uniform(-np.pi, np.pi, size=roots.shape[:2])
    err, coords, rot, packed, _ = _icp(c_rs, e_rs, roots, jitter, cfg, kern.MODE_BEST, cfg._early())
    ok = np.isfinite(err) & (err <= cfg.threshold * c_rs.counts)
    clusters = []
    for ci in np.flatnonzero(ok):  # one small object per accepted strand
        clusters.append(Cluster(int(packed[ci] // 65536), rot[ci].reshape(3, 3).copy(), coords[ci, :3].astype(np.float64),
                                np.array([ci]), float(-err[ci]), int(packed[ci] % 65536)))
    n_s = c_rs.n_strands
    best = PieceFits(np.where(ok, packed // 65536, -1).astype(np.int64),
                     np.where(ok[:, None, None], rot.reshape(n_s, 3, 3), np.eye(3)),
                     np.where(ok[:, None], coords[:, :3].astype(np.float64), 0.0), np.where(ok, err / c_rs.counts, np.inf))
    return FitResult(clusters, c_rs, parent, int(ok.sum()), int(n_s * inits * examples.n_strands),
                     np.flatnonzero(~ok), {"icp_s": time.perf_counter() - t0}, {}, best)


def strand_errors(cover: StrandSet, examples: StrandSet, scalp_points: np.ndarray, *,
                  config: FitConfig | None = None, cap: float | None = None) -> np.ndarray:
    """Per cover strand, the smallest mean squared fitting error (mm²) over all examples and roots
    (a strand fitted in pieces takes its worst piece).

    Used to rank example databases. With ``cap`` (a multiple of ``T_E``), the pruning checkpoints apply
    with no factor below ``cap``: fits far above ``cap × T_E`` early on are abandoned, and strands with no
    fit left get ``inf``. The minimum can only grow by that, and the ranking caps errors at the cap
    anyway; strands with an exact fit keep their error (tests/hairfit/test_fit_kernels.py).
    """
    cfg = config or FitConfig()
    rng = np.random.default_rng(cfg.seed)
    c_rs, parent, e_rs, roots = _prepare(cover, examples, scalp_points, cfg, cfg.roots_per_strand, rng)
    it, fac = cfg._early()
    if cap is None:
        it, fac = np.zeros(0, np.int64), np.zeros(0)
    else:
        fac = np.maximum(fac, float(cap))
    err, _, _, _, _ = _icp(c_rs, e_rs, roots, _stratified_turns(roots), cfg, kern.MODE_MIN, (it, fac))
    per_piece = err / c_rs.counts
    out = np.full(cover.n_strands, -np.inf)
    np.maximum.at(out, parent, per_piece)  # every strand has a piece
    return out
