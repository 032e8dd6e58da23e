"""Cover strands: short strands grown through the 3D orientation field of an oriented cloud.

As in Luo et al. 2013 (and §3 of Hu et al. 2014), strands are grown bidirectionally from seed points
with a fixed ``step``. At each step the orientation at the current position is interpolated from the
cloud points within ``radius`` (found through a uniform grid): each neighbour's sign-free orientation
is first flipped to agree with the current direction, then averaged with weights
``confidence * (1 - (d / radius)^2)``. The interpolated direction is thereby the one that agrees with
the previous step, so the sign stays consistent along a strand (no step reverses). Each step also
moves the front ``centering`` of the way (at most half a step) toward the neighbours' weighted centroid,
perpendicular to the direction, which keeps it in the middle of the point tube. A front stops on

* leaving the cloud (fewer than ``min_neighbours`` points within ``radius``, none at all included),
* low coherence of the aligned neighbour orientations (``|weighted mean| < min_coherence``; aligned
  random orientations give about 0.5, one clean strand close to 1),
* a sharp turn (angle between the previous and the new direction above ``max_turn_deg``),
* running past the end of the points (the neighbours' centroid lies more than ``end_lag * radius``
  behind the front),
* or ``max_length`` per direction.

Seeds are taken in order of confidence (ties, and ``seed_order="random"``, shuffled with ``seed``),
skipping points already covered (within ``cover_radius`` of a point of a kept strand) or already tried.
Many strands grow at once: each round takes a batch of seeds, and a compiled multi-threaded (numba)
kernel advances all live fronts (two per seed) up to 64 steps per call, with no Python loop over
points or fronts. Strands shorter than ``min_length`` are dropped; so are the strands of a batch whose
seed lies within ``cover_radius`` of an earlier strand of the same batch (a duplicate; such seeds stay
available for later rounds). Outliers (scattered points, face and shoulder surfaces with random
orientations) fail the coherence/turn/support tests at once and give no strand or one too short to keep.

Orientation of the output: the root → tip order of a cover strand is unknown, so each strand is
ordered with its first point at the end nearer the scalp (``scalp`` mesh given) or else nearer the
head centre (``head_center``, default the world origin, which is the head centre by convention).

Units: millimetres everywhere (world frame, +y up). Coverage is measured to the strands' points, so
keep ``step`` at most about ``cover_radius``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numba as nb
import numpy as np
from scipy.spatial import cKDTree

from hairfit.cloud import OrientedCloud
from hairfit.errors import CoverError
from hairfit.grid import cell_index, cell_span
from hairfit.mesh import TriangleMesh, surface_distance
from hairfit.strands import StrandSet

__all__ = ["CoverConfig", "CoverResult", "coverage", "grow_cover_passes", "grow_cover_strands", "orient_strands", "thin_cloud",
           "voxel_downsample"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CoverConfig:
    """Parameters of cover-strand growing (lengths in mm, angles in degrees).

    Attributes:
        step: growth step, mm (also the spacing of the output points).
        radius: neighbourhood radius for orientation interpolation, mm.
        min_neighbours: a front stops with fewer neighbours than this within ``radius``.
        min_coherence: a front stops where the aligned neighbour orientations' weighted mean is shorter
            than this (in [0, 1]).
        max_turn_deg: a front stops where its direction would turn more than this in one step.
        centering: fraction of the offset to the neighbours' weighted centroid (perpendicular to the
            direction) applied per step, keeping strands in the middle of the point tube (0 disables).
        end_lag: a front stops where its neighbours' weighted centroid lies more than ``end_lag * radius``
            behind it along the direction (it has run past the end of the points).
        cover_radius: cloud points within this distance of a kept strand's points are covered, mm.
        min_length: strands shorter than this are dropped, mm.
        max_length: each direction of growth stops after this arc length, mm.
        batch_size: seeds per round at first; rounds whose seeds mostly die grow it up to ``max_batch_size``.
        max_batch_size: the largest batch.
        seed_order: ``"confidence"`` (highest first, ties shuffled) or ``"random"``.
        seed: random seed (shuffling of seeds).
        workers: KD-tree query threads for the bookkeeping (-1: all cores); the growth kernel uses numba's threads.
    """

    step: float = 1.0
    radius: float = 2.0
    min_neighbours: int = 4
    min_coherence: float = 0.85
    max_turn_deg: float = 30.0
    centering: float = 0.3
    end_lag: float = 0.4
    cover_radius: float = 1.5
    min_length: float = 10.0
    max_length: float = 500.0
    batch_size: int = 2048
    max_batch_size: int = 65536
    seed_order: str = "confidence"
    seed: int = 0
    workers: int = -1

    def __post_init__(self) -> None:
        positive = {"step": self.step, "radius": self.radius, "cover_radius": self.cover_radius,
                    "max_length": self.max_length}  # fmt: skip
        for name, value in positive.items():
            if not np.isfinite(value) or value <= 0:
                raise CoverError(f"cover {name} must be a positive number of mm, got {value}")
        if not np.isfinite(self.min_length) or self.min_length < 0:
            raise CoverError(f"cover min_length must be >= 0 mm, got {self.min_length}")
        if self.min_neighbours < 1:
            raise CoverError(f"cover min_neighbours must be >= 1, got {self.min_neighbours}")
        if not 0.0 <= self.min_coherence <= 1.0:
            raise CoverError(f"cover min_coherence must be in [0, 1], got {self.min_coherence}")
        if not 0.0 < self.max_turn_deg <= 180.0:
            raise CoverError(f"cover max_turn_deg must be in (0, 180], got {self.max_turn_deg}")
        if not self.end_lag > 0.0:
            raise CoverError(f"cover end_lag must be positive, got {self.end_lag}")
        if not 0.0 <= self.centering <= 1.0:
            raise CoverError(f"cover centering must be in [0, 1], got {self.centering}")
        if self.batch_size < 1 or self.max_batch_size < self.batch_size:
            raise CoverError(f"cover needs 1 <= batch_size <= max_batch_size, got {self.batch_size}, {self.max_batch_size}")
        if self.seed_order not in ("confidence", "random"):
            raise CoverError(f"cover seed_order must be 'confidence' or 'random', got {self.seed_order!r}")


@dataclass(frozen=True, eq=False)
class CoverResult:
    """Output of :func:`grow_cover_strands`.

    Attributes:
        strands: the cover strands, ``step``-spaced, first point the end nearer the scalp / head centre.
        covered: ``(N,)`` bool, cloud points within ``cover_radius`` of a strand point.
        seeds_tried: seeds grown (kept, too short, or dropped as duplicates).
        rounds: batches grown.
        seconds: wall time of the whole growth.
        passes: for :func:`grow_cover_passes`, each pass's neighbourhood radius (mm) and strand count, in order.
    """

    strands: StrandSet
    covered: np.ndarray
    seeds_tried: int
    rounds: int
    seconds: float
    stats: dict[str, float] = field(default_factory=dict)
    passes: tuple[tuple[float, int], ...] = ()

    @property
    def coverage(self) -> float:
        """Share of cloud points within ``cover_radius`` of a strand."""
        return float(self.covered.mean()) if self.covered.size else 0.0


def grow_cover_strands(
    cloud: OrientedCloud,
    *,
    config: CoverConfig | None = None,
    head_center: np.ndarray | None = None,
    scalp: TriangleMesh | None = None,
    covered: np.ndarray | None = None,
) -> CoverResult:
    """Grow cover strands through ``cloud`` (see the module docstring for the method).

    Args:
        cloud: oriented cloud, ``N`` points (mm) with sign-free unit orientations and optional confidence.
        config: growth parameters.
        head_center: ``(3,)`` mm, orients the output strands (default: the origin).
        scalp: if given, strands are oriented by distance to this surface instead of to ``head_center``.
        covered: ``(N,)`` bool, points already covered by an earlier pass: they never seed (they still
            guide the growth) and count as covered in the result.
    """
    cfg = config or CoverConfig()
    t0 = time.perf_counter()
    n = len(cloud)
    if n == 0:
        raise CoverError("cannot grow cover strands through an empty cloud")
    pts = cloud.points.astype(np.float64)
    ori = cloud.orientations.astype(np.float64)
    conf = np.ones(n) if cloud.confidence is None else np.clip(cloud.confidence.astype(np.float64), 0.0, None)
    grid = _Grid.build(pts, ori, conf, max(cfg.radius, cfg.cover_radius))
    rng = np.random.default_rng(cfg.seed)
    shuffle = rng.permutation(n)
    if cfg.seed_order == "confidence":
        order = shuffle[np.argsort(-conf[shuffle], kind="stable")]
    else:
        order = shuffle
    order = order[conf[order] > 0]  # zero-confidence points never seed

    if covered is None:
        covered = np.zeros(n, dtype=bool)
    else:
        covered = np.asarray(covered, dtype=bool).copy()
        if covered.shape != (n,):
            raise CoverError(f"covered mask has shape {covered.shape}, the cloud has {n} points")
    tried = np.zeros(n, dtype=bool)
    kept: list[StrandSet] = []
    batch = cfg.batch_size
    rounds = tried_total = dup_total = short_total = 0
    while True:
        order = order[~(covered[order] | tried[order])]
        if order.size == 0:
            break
        seeds = order[:batch]
        rounds += 1
        strands = _grow_batch(grid, seeds, cfg)
        tried_total += seeds.size
        lengths = strands.lengths()
        long_enough = lengths >= cfg.min_length
        tried[seeds[~long_enough]] = True  # too short: never seed here again
        keep = long_enough.copy()
        if long_enough.sum() > 1:
            keep[long_enough] = ~_seed_covered_by_earlier(strands.select(long_enough), pts[seeds[long_enough]], cfg)
        n_keep = int(keep.sum())
        dup_total += int(long_enough.sum()) - n_keep
        short_total += int((~long_enough).sum())
        if n_keep:
            new = strands.select(keep)
            kept.append(new)
            _mark_covered(grid, new.points, covered, cfg)
        tried[seeds[keep]] = True
        log.debug(
            "cover round %d: %d seeds, %d kept, %d short, %d duplicates; coverage %.3f",
            rounds,
            seeds.size,
            n_keep,
            int((~long_enough).sum()),
            int(long_enough.sum()) - n_keep,
            covered.mean(),
        )
        # adapt the batch: mostly dying seeds (outliers) -> bigger batches; many duplicates -> smaller
        if int(long_enough.sum()) - n_keep > 0.25 * seeds.size:
            batch = max(cfg.batch_size, batch // 2)
        elif n_keep < 0.5 * seeds.size:
            batch = min(cfg.max_batch_size, batch * 2)

    result = StrandSet.concatenate(kept) if kept else StrandSet.empty()
    result = orient_strands(result, head_center=head_center, scalp=scalp)
    seconds = time.perf_counter() - t0
    stats = {"short": float(short_total), "duplicates": float(dup_total)}
    log.info(
        "cover: %d strands from %d seeds in %d rounds, coverage %.3f, %.2f s",
        result.n_strands,
        tried_total,
        rounds,
        covered.mean(),
        seconds,
    )
    return CoverResult(result, covered, tried_total, rounds, seconds, stats)


def grow_cover_passes(
    cloud: OrientedCloud,
    *,
    config: CoverConfig | None = None,
    scales: tuple[float, ...] = (1.0,),
    max_radius: float = 8.0,
    seed_agreement_deg: float = 25.0,
    head_center: np.ndarray | None = None,
    scalp: TriangleMesh | None = None,
) -> CoverResult:
    """Cover strands grown coarse-after-fine: a pass per scale of ``config.radius`` (and ``cover_radius``),
    each seeded only from the points the earlier passes left uncovered.

    A cloud's density varies: a multi-view cloud samples a ponytail's tail, or hair seen by few cameras,
    several times more sparsely than the crown, and a neighbourhood sized for the dense
    part finds too few points there to grow anything. Later passes widen the neighbourhood (at most
    ``max_radius`` mm) only where the earlier ones found no hair; the dense part keeps its fine strands.
    A wide neighbourhood also reaches from a scattered outlier to the hair beside it, so in the later
    passes a point seeds only if its own orientation agrees with its neighbours' (median angle to its
    8 nearest within the radius at most ``seed_agreement_deg``): hair does, an outlier's random
    orientation does not (measurements: ``benchmarks/RESULTS.md``).
    """
    cfg = config or CoverConfig()
    if not scales or any(not (np.isfinite(f) and f > 0) for f in scales):
        raise CoverError(f"cover scales must be positive numbers, got {scales!r}")
    covered: np.ndarray | None = None
    parts: list[StrandSet] = []
    passes: list[tuple[float, int]] = []
    seeds = rounds = 0
    seconds = 0.0
    stats: dict[str, float] = {}
    tree = cKDTree(cloud.points.astype(np.float64)) if len(scales) > 1 else None  # one for every later pass
    for f in scales:
        radius = min(cfg.radius * f, max(max_radius, cfg.radius))
        pass_cfg = cfg if radius == cfg.radius else replace(cfg, radius=radius,
                                                            cover_radius=cfg.cover_radius * radius / cfg.radius)
        if covered is None:
            res = grow_cover_strands(cloud, config=pass_cfg, head_center=head_center, scalp=scalp)
            covered = res.covered
        else:
            blocked = covered | ~_agrees_with_neighbours(cloud, tree, ~covered, pass_cfg.radius, seed_agreement_deg)
            res = grow_cover_strands(cloud, config=pass_cfg, head_center=head_center, scalp=scalp, covered=blocked)
            covered = covered | coverage(cloud.points, res.strands, radius=pass_cfg.cover_radius, workers=cfg.workers)
        parts.append(res.strands)
        seeds, rounds, seconds = seeds + res.seeds_tried, rounds + res.rounds, seconds + res.seconds
        for k, v in res.stats.items():
            stats[k] = stats.get(k, 0.0) + v
        passes.append((float(pass_cfg.radius), res.strands.n_strands))
    assert covered is not None
    return CoverResult(StrandSet.concatenate(parts), covered, seeds, rounds, seconds, stats, tuple(passes))


def _agrees_with_neighbours(cloud: OrientedCloud, tree: cKDTree, candidates: np.ndarray, radius: float,
                            max_angle_deg: float, k: int = 8) -> np.ndarray:
    """``(N,)`` bool: the ``candidates`` whose orientation is within ``max_angle_deg`` (median over their
    ``k`` nearest neighbours within ``radius``, sign-free) of their neighbours'; False elsewhere and for
    points with no neighbour. ``tree``: a KD-tree of the cloud's points."""
    out = np.zeros(len(cloud), dtype=bool)
    idx = np.flatnonzero(candidates)
    if idx.size == 0 or len(cloud) < 2:
        return out
    ori = cloud.orientations.astype(np.float64)
    kk = min(k + 1, len(cloud))
    dist, nb = tree.query(tree.data[idx], k=kk, distance_upper_bound=radius, workers=-1)
    dist, nb = dist[:, 1:], nb[:, 1:]  # the point itself first
    have = np.isfinite(dist)
    cos = np.abs(np.einsum("ijk,ik->ij", ori[np.where(have, nb, 0)], ori[idx]))
    cos = np.where(have, cos, np.nan)
    with np.errstate(all="ignore"):
        med = np.nanmedian(np.where(have.any(axis=1)[:, None], cos, 0.0), axis=1)
    out[idx] = have.any(axis=1) & (med >= np.cos(np.radians(max_angle_deg)))
    return out


def _grow_batch(grid: _Grid, seeds: np.ndarray, cfg: CoverConfig) -> StrandSet:
    """Grow one strand per seed (both directions at once); returns strands in seed order."""
    b = seeds.size
    max_steps = max(int(np.ceil(cfg.max_length / cfg.step)), 1)
    chunk = min(max_steps, 64)
    params = np.array(
        [
            cfg.step,
            cfg.radius,
            cfg.min_neighbours,
            cfg.min_coherence,
            np.cos(np.radians(cfg.max_turn_deg)),
            cfg.centering,
            0.5 * cfg.step,
            cfg.end_lag * cfg.radius,
        ]
    )
    # fronts 0..b-1 grow along +orientation, b..2b-1 along -orientation
    front = np.arange(2 * b)
    seed_pts = grid.points[grid.rank[seeds]]
    seed_ori = grid.orientations[grid.rank[seeds]]
    pos = np.concatenate([seed_pts, seed_pts])
    direction = np.concatenate([seed_ori, -seed_ori])
    rec_front: list[np.ndarray] = [np.arange(b)]
    rec_step: list[np.ndarray] = [np.zeros(b, dtype=np.int64)]
    rec_pos: list[np.ndarray] = [seed_pts]
    done = 0
    while front.size and done < max_steps:
        n_steps = min(chunk, max_steps - done)
        out = np.empty((front.size, n_steps, 3))
        counts = np.zeros(front.size, dtype=np.int64)
        alive = np.zeros(front.size, dtype=np.bool_)
        _advance_kernel(
            grid.points,
            grid.orientations,
            grid.confidence,
            grid.starts,
            grid.origin,
            grid.dims,
            grid.cell,
            params,
            pos,
            direction,
            out,
            counts,
            alive,
        )
        took = np.arange(n_steps)[None, :] < counts[:, None]
        rec_front.append(np.repeat(front, counts))
        rec_step.append((np.arange(n_steps)[None, :] + done + 1 + np.zeros((front.size, 1), np.int64))[took])
        rec_pos.append(out[took])
        done += n_steps
        front, pos, direction = front[alive], pos[alive], direction[alive]
    fr = np.concatenate(rec_front)
    st = np.concatenate(rec_step)
    strand = fr % b
    signed = np.where(fr < b, st, -st)  # backward fronts come first, reversed
    key = strand * (2 * max_steps + 1) + (signed + max_steps)
    perm = np.argsort(key, kind="stable")
    counts = np.bincount(strand, minlength=b)
    return StrandSet.from_counts(np.concatenate(rec_pos)[perm], counts)


#: At most this many grid cells (the cell grows beyond the search radius for clouds with huge bounds).
_MAX_CELLS = 8_000_000


@dataclass(frozen=True, eq=False)
class _Grid:
    """Cloud points bucketed in a dense uniform grid of ``cell``-mm cells, points sorted by cell.

    Cell ``(i, j, k)`` has the linear index ``(i * dims[1] + j) * dims[2] + k`` and owns the sorted points
    ``starts[c]:starts[c + 1]``; so a run of cells along z is one contiguous range of points.
    ``rank[i]`` is the sorted position of cloud point ``i``.
    """

    points: np.ndarray
    orientations: np.ndarray
    confidence: np.ndarray
    rank: np.ndarray
    starts: np.ndarray
    origin: np.ndarray
    dims: np.ndarray
    cell: float

    @classmethod
    def build(cls, pts: np.ndarray, ori: np.ndarray, conf: np.ndarray, cell: float) -> _Grid:
        idx = cell_index(pts, cell, max_cells=_MAX_CELLS)
        order = idx.order
        return cls(
            np.ascontiguousarray(pts[order]),
            np.ascontiguousarray(ori[order]),
            np.ascontiguousarray(conf[order]),
            idx.rank(),
            idx.starts,
            idx.origin,
            idx.dims,
            idx.cell,
        )


@nb.njit(cache=True, nogil=True, parallel=True)
def _advance_kernel(
    pts: np.ndarray,
    ori: np.ndarray,
    conf: np.ndarray,
    starts: np.ndarray,
    origin: np.ndarray,
    dims: np.ndarray,
    cell: float,
    params: np.ndarray,
    pos: np.ndarray,
    direction: np.ndarray,
    out: np.ndarray,
    counts: np.ndarray,
    alive: np.ndarray,
) -> None:
    """Advance every front up to ``out.shape[1]`` steps; ``pos``/``direction`` are updated in place.

    ``params``: step, radius, min_neighbours, min_coherence, cos(max_turn), centering, max centering shift,
    largest lag of the neighbours' centroid behind the front (mm).
    Front ``m`` writes its new positions to ``out[m, :counts[m]]``; ``alive[m]`` tells whether it can go on.
    """
    step, radius, min_nb, min_coh, cos_turn = params[0], params[1], params[2], params[3], params[4]
    centering, max_shift, max_lag = params[5], params[6], params[7]
    r2 = radius * radius
    n_steps = out.shape[1]
    for m in nb.prange(pos.shape[0]):
        px, py, pz = pos[m, 0], pos[m, 1], pos[m, 2]
        dx, dy, dz = direction[m, 0], direction[m, 1], direction[m, 2]
        ok = True
        n = 0
        while n < n_steps:
            x0, x1 = cell_span(px, origin[0], cell, radius, dims[0])
            y0, y1 = cell_span(py, origin[1], cell, radius, dims[1])
            z0, z1 = cell_span(pz, origin[2], cell, radius, dims[2])
            cnt = 0
            wsum = 0.0
            mx = my = mz = 0.0
            gx = gy = gz = 0.0
            for ix in range(x0, x1):
                for iy in range(y0, y1):
                    row = (ix * dims[1] + iy) * dims[2]
                    for q in range(starts[row + z0], starts[row + z1]):
                        ex, ey, ez = pts[q, 0] - px, pts[q, 1] - py, pts[q, 2] - pz
                        d2 = ex * ex + ey * ey + ez * ez
                        if d2 > r2:
                            continue
                        cnt += 1
                        w = conf[q] * (1.0 - d2 / r2)
                        ox, oy, oz = ori[q, 0], ori[q, 1], ori[q, 2]
                        if ox * dx + oy * dy + oz * dz < 0.0:
                            w = -w
                        mx += w * ox
                        my += w * oy
                        mz += w * oz
                        aw = abs(w)
                        wsum += aw
                        gx += aw * ex
                        gy += aw * ey
                        gz += aw * ez
            if cnt < min_nb or wsum <= 0.0:
                ok = False
                break
            mn = np.sqrt(mx * mx + my * my + mz * mz)
            if mn < min_coh * wsum or mn <= 0.0:
                ok = False
                break
            nx, ny, nz = mx / mn, my / mn, mz / mn
            if nx * dx + ny * dy + nz * dz < cos_turn:
                ok = False
                break
            gx, gy, gz = gx / wsum, gy / wsum, gz / wsum
            along = gx * nx + gy * ny + gz * nz
            if along < -max_lag:
                ok = False  # the neighbours all lie behind: the end of the data
                break
            sx, sy, sz = step * nx, step * ny, step * nz
            if centering > 0.0:
                gx, gy, gz = centering * (gx - along * nx), centering * (gy - along * ny), centering * (gz - along * nz)
                gn = np.sqrt(gx * gx + gy * gy + gz * gz)
                if gn > max_shift:
                    f = max_shift / gn
                    gx, gy, gz = gx * f, gy * f, gz * f
                sx, sy, sz = sx + gx, sy + gy, sz + gz
            px, py, pz = px + sx, py + sy, pz + sz
            dx, dy, dz = nx, ny, nz
            out[m, n, 0], out[m, n, 1], out[m, n, 2] = px, py, pz
            n += 1
        counts[m] = n
        alive[m] = ok
        pos[m, 0], pos[m, 1], pos[m, 2] = px, py, pz
        direction[m, 0], direction[m, 1], direction[m, 2] = dx, dy, dz


@nb.njit(cache=True, nogil=True, parallel=True)
def _cover_kernel(
    pts: np.ndarray,
    starts: np.ndarray,
    origin: np.ndarray,
    dims: np.ndarray,
    cell: float,
    query: np.ndarray,
    radius: float,
    covered_sorted: np.ndarray,
) -> None:
    """Set ``covered_sorted[q]`` for every (sorted) cloud point within ``radius`` of a ``query`` point."""
    r2 = radius * radius
    for m in nb.prange(query.shape[0]):
        px, py, pz = query[m, 0], query[m, 1], query[m, 2]
        x0, x1 = cell_span(px, origin[0], cell, radius, dims[0])
        y0, y1 = cell_span(py, origin[1], cell, radius, dims[1])
        z0, z1 = cell_span(pz, origin[2], cell, radius, dims[2])
        for ix in range(x0, x1):
            for iy in range(y0, y1):
                row = (ix * dims[1] + iy) * dims[2]
                for q in range(starts[row + z0], starts[row + z1]):
                    ex, ey, ez = pts[q, 0] - px, pts[q, 1] - py, pts[q, 2] - pz
                    if ex * ex + ey * ey + ez * ez <= r2:
                        covered_sorted[q] = True


def _seed_covered_by_earlier(strands: StrandSet, seed_pts: np.ndarray, cfg: CoverConfig) -> np.ndarray:
    """``(S,)`` bool: strand ``i``'s seed lies within ``cover_radius`` of a point of some strand ``j < i``."""
    owner = strands.strand_index
    k = min(32, strands.n_points)
    sub = cKDTree(strands.points.astype(np.float64))
    _, idx = sub.query(seed_pts, k=k, distance_upper_bound=cfg.cover_radius, workers=cfg.workers)
    idx = idx.reshape(len(seed_pts), k)
    valid = idx < strands.n_points
    own = np.where(valid, owner[np.where(valid, idx, 0)], np.iinfo(np.int64).max)
    return np.asarray((own < np.arange(len(seed_pts))[:, None]).any(axis=1))


def _mark_covered(grid: _Grid, strand_points: np.ndarray, covered: np.ndarray, cfg: CoverConfig) -> None:
    """Set ``covered`` (cloud order) for cloud points within ``cover_radius`` of any of ``strand_points``."""
    hit = np.zeros(grid.points.shape[0], dtype=np.bool_)
    _cover_kernel(
        grid.points,
        grid.starts,
        grid.origin,
        grid.dims,
        grid.cell,
        np.ascontiguousarray(strand_points, dtype=np.float64),
        cfg.cover_radius,
        hit,
    )
    covered |= hit[grid.rank]


def voxel_downsample(cloud: OrientedCloud, voxel: float) -> OrientedCloud:
    """One point per occupied ``voxel``-mm cell: the confidence-weighted mean position, the principal axis
    of the weighted orientation tensor ``Σ w o oᵀ`` (sign-free, so opposite signs do not cancel) and the
    mean confidence times the tensor's coherence (largest eigenvalue / trace, in [1/3, 1]: a cell of
    parallel fibres keeps its confidence, a cell of random orientations, stereo noise, loses two thirds).

    Why: cover strands step ~1-2 mm and interpolate orientations over ~2 mm, so a denser cloud only
    costs time (growth, coverage bookkeeping, and more, shorter, redundant strands for the fitting).
    Vectorized: one sort, bincounts and a batched 3×3 eigendecomposition.
    """
    if not (np.isfinite(voxel) and voxel > 0):
        raise CoverError(f"voxel size must be a positive number of mm, got {voxel}")
    n = len(cloud)
    if n == 0:
        return cloud
    pts = cloud.points.astype(np.float64)
    ori = cloud.orientations.astype(np.float64)
    conf = np.ones(n) if cloud.confidence is None else np.clip(cloud.confidence.astype(np.float64), 0.0, None)
    ijk = np.floor((pts - pts.min(axis=0)) / voxel).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, cell = np.unique(key, return_inverse=True)
    m = int(cell.max()) + 1
    w = np.maximum(conf, 1e-6)  # zero-confidence cells still get a position
    wsum = np.bincount(cell, weights=w, minlength=m)
    mean = np.stack([np.bincount(cell, weights=w * pts[:, a], minlength=m) for a in range(3)], axis=1) / wsum[:, None]
    tensor = np.empty((m, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            tensor[:, a, b] = tensor[:, b, a] = np.bincount(cell, weights=w * ori[:, a] * ori[:, b], minlength=m)
    evals, evecs = np.linalg.eigh(tensor)
    axis = evecs[:, :, -1]
    coherence = evals[:, -1] / np.maximum(evals.sum(axis=1), 1e-300)
    count = np.bincount(cell, minlength=m)
    mean_conf = np.bincount(cell, weights=conf, minlength=m) / count
    return OrientedCloud(mean, axis, mean_conf * coherence)  # a lone point's coherence is 1


def thin_cloud(cloud: OrientedCloud, *, max_points: int, min_voxel: float,
               max_voxel: float = np.inf) -> tuple[OrientedCloud, float]:
    """``cloud`` voxel-downsampled (:func:`voxel_downsample`) until it has at most ``max_points`` points
    or the voxel reaches ``max_voxel`` mm; returns it and the voxel size used (0 when the cloud was small
    enough already).

    The voxel starts at ``min_voxel`` mm and grows by ``sqrt(count / max_points)`` per try (hair is a
    surface, so the count falls about with the square of the voxel). ``max_voxel`` keeps the hair's
    sampling fine enough for the cover strands' neighbourhoods: past it, what remains above the budget
    is mostly scattered outliers (each alone in its cell), and those cost the growth one step each.
    """
    if max_points < 1:
        raise CoverError(f"max_points must be >= 1, got {max_points}")
    if not (0 < min_voxel <= max_voxel):
        raise CoverError(f"need 0 < min_voxel <= max_voxel, got {min_voxel}, {max_voxel}")
    if len(cloud) <= max_points:
        return cloud, 0.0
    voxel = float(min_voxel)
    out = voxel_downsample(cloud, voxel)
    for _ in range(8):
        if len(out) <= max_points or voxel >= max_voxel:
            break
        voxel = min(float(max_voxel), voxel * max(1.05, float(np.sqrt(len(out) / max_points))))
        out = voxel_downsample(cloud, voxel)
    log.info("cloud thinned from %d to %d points on a %.2f mm voxel grid", len(cloud), len(out), voxel)
    return out, voxel


def coverage(cloud_points: np.ndarray, strands: StrandSet, *, radius: float, workers: int = -1) -> np.ndarray:
    """``(N,)`` bool: cloud points within ``radius`` mm of a strand point (strands ``step``-spaced)."""
    pts = np.asarray(cloud_points, dtype=np.float64).reshape(-1, 3)
    if strands.n_points == 0:
        return np.zeros(len(pts), dtype=bool)
    d, _ = cKDTree(strands.points.astype(np.float64)).query(pts, k=1, distance_upper_bound=radius, workers=workers)
    return np.isfinite(d)


def orient_strands(strands: StrandSet, *, head_center: np.ndarray | None = None, scalp: TriangleMesh | None = None) -> StrandSet:
    """Reverse strands so the first point is the end nearer ``scalp`` (if given) or ``head_center``."""
    if strands.n_strands == 0:
        return strands
    roots, tips = strands.roots.astype(np.float64), strands.tips.astype(np.float64)
    if scalp is not None:
        d = surface_distance(scalp, np.concatenate([roots, tips]))
        d_root, d_tip = d[: strands.n_strands], d[strands.n_strands :]
    else:
        c = np.zeros(3) if head_center is None else np.asarray(head_center, dtype=np.float64).reshape(3)
        d_root, d_tip = np.linalg.norm(roots - c, axis=1), np.linalg.norm(tips - c, axis=1)
    flip = d_tip < d_root
    if not flip.any():
        return strands
    counts = strands.counts
    start = np.repeat(strands.offsets[:-1], counts)
    end = np.repeat(strands.offsets[1:] - 1, counts)
    p = np.arange(strands.n_points)
    src = np.where(np.repeat(flip, counts), start + end - p, p)
    attrs = {name: (None if (v := getattr(strands, name)) is None else v[src]) for name in ("thickness", "transparency", "color")}
    return StrandSet(strands.points[src], strands.offsets, **attrs)
