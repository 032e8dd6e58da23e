"""Strand synthesis from fitted clusters (Hu et al. 2014, §6).

For each cluster (a transformed example strand plus the cover strands it claimed):

1. **Correspondence.** Every cover sample is matched to its closest sample of the example, so each
   cover strand covers the example-index segment ``[i_min, i_max]``.
2. **Ribbons.** Cover strands whose segments overlap and whose offsets from the example agree within
   ``ribbons.gap`` mm are grouped (connected components) into ribbons: flat fragments of close, parallel
   strands. A ribbon's centre is, at every example index of its segment, the example sample plus the
   mean offset of the ribbon's samples matched there (interpolated along the index where no sample
   matched), so a ribbon is "resampled" to length ``i_max − i_min + 1`` as in the paper.
3. **Subsets.** Ribbons are split into subsets whose segments do not overlap: each subset is a
   maximum-total-length non-overlapping choice (weighted interval scheduling) over the ribbons not yet
   used, then topped up with already-used ribbons that still fit, until every ribbon is in one.
4. **Wisps.** A subset becomes a wisp along the example: matched indices take the ribbon centres;
   each run of unmatched indices is placed by minimizing Eq. 7,
   ``Σ |(p_i − p_{i+1}) − (p̃_i − p̃_{i+1})|² + α Σ |p_{i−1} − 2 p_i + p_{i+1}|²`` (``p̃`` the example,
   ``α = 5``), with the run extended by the adjacent ribbon samples as fixed ends — a sparse linear
   least-squares problem (normal equations, pentadiagonal: a banded Cholesky solve). The wisp then starts at
   its sample nearest the scalp before the first matched one (an example stands for strands starting at
   any of its points, §4) and runs to the example's tip, unless its unmatched tail turns against
   gravity or leaves the captured hair (:class:`TailConfig`; cut there).
5. **Dense strands.** The requested number of output strands is spread over the wisps in proportion
   to how many cover strands each explains; each strand follows one of the wisp's cover strands, and
   beyond the captured hair (the root side and the tail) that strand's own best fit
   (:class:`OwnEndConfig`); it keeps a fixed offset inside the wisp's cross-section (a small disc about
   that cover strand, in a parallel-transport frame), is re-rooted onto the nearest scalp sample (the
   displacement fading out over ``roots.blend`` mm) and pushed out of the head boundary, so every strand
   starts on the scalp and none enters the head. Where a wisp lies on the scalp, its strands start
   anywhere along its first ``roots.spread`` mm (hair rooted under it joins it), and strands on the skin
   of a hair bundle are spread into the bundle's hidden inside (``fill_bundles``, :mod:`hairfit.volume`).

Steps 2-5 beyond Eq. 7 are this implementation's reading of "the method of Luo et al. [2013a]" the paper
defers to; their settings are grouped in :class:`~hairfit.synthesis_config.SynthesisConfig` (measurements:
``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from hairfit import _synthesis_kernels as _sk
from hairfit.errors import ParameterError
from hairfit.fitting import Cluster, PieceFits
from hairfit.strands import StrandSet
from hairfit.synthesis_config import (
    BundleFillConfig,
    OwnEndConfig,
    RibbonConfig,
    RootConfig,
    SignedDistance,
    SynthesisConfig,
    TailConfig,
)
from hairfit.volume import HairVolume

__all__ = [
    "BundleFillConfig",
    "OwnEndConfig",
    "RibbonConfig",
    "RootConfig",
    "SynthesisConfig",
    "TailConfig",
    "Wisp",
    "build_wisps",
    "fill_bundles",
    "low_pass",
    "solve_gap",
    "synthesize",
    "synthesize_strands",
    "user_wisps",
]

log = logging.getLogger(__name__)


@dataclass
class Wisp:
    """A wisp along the whole example (``n`` samples) and its ``M`` members, the cover strands it holds.

    Attributes:
        centre: ``(n, 3)`` mm.
        matched: ``(n,)`` bool, samples covered by a ribbon.
        n_cover: how many cover strands its ribbons hold.
        cluster: index of its cluster.
        members: ``(M, n, 3)`` float32, each member's offset from the centre (mm) at every sample: the
            strand itself, resampled to one point per example index over the segment it covers, held at
            its end values beyond.
        first / last: ``(M,)`` int64, per member, the samples where its own root side and own tail join the
            wisp (the wisp's first / last matched sample, or the member's own where it follows its own fit
            there, :class:`OwnEndConfig`).
        roots: ``M`` arrays ``(k, 3)`` (``k`` may be 0): the member's own root side, replacing the samples
            before ``first`` for the strands following it (non-empty only where ``first`` is above 0).
        tails: ``M`` arrays ``(k, 3)``, or None where the member has no own tail (the wisp's is kept): its
            own tail, replacing the samples after ``last``.
    """

    centre: np.ndarray
    matched: np.ndarray
    n_cover: int
    cluster: int
    members: np.ndarray
    first: np.ndarray
    last: np.ndarray
    roots: list[np.ndarray]
    tails: list[np.ndarray | None]

    def __post_init__(self) -> None:
        n, m = len(self.centre), len(self.members)
        if self.members.shape[1:] != (n, 3) or m == 0:
            raise ParameterError(f"a wisp of {n} samples needs members of shape (M >= 1, {n}, 3), "
                                 f"got {self.members.shape}")
        for name in ("first", "last"):
            if np.shape(getattr(self, name)) != (m,):
                raise ParameterError(f"wisp {name} must hold one sample index per member ({m}), "
                                     f"got shape {np.shape(getattr(self, name))}")
        if len(self.roots) != m or len(self.tails) != m:
            raise ParameterError(f"a wisp needs one root side and one tail entry per member ({m}), "
                                 f"got {len(self.roots)} and {len(self.tails)}")


# --------------------------------------------------------------------------- Eq. 7


def solve_gap(reference: np.ndarray, before: np.ndarray | None, after: np.ndarray | None, *, alpha: float) -> np.ndarray:
    """Positions of an unmatched run of ``N`` example samples by Eq. 7.

    Args:
        reference: ``(N, 3)`` the example's own positions ``p̃`` over the run.
        before / after: ``(3,)`` fixed positions ``p(s_0)`` / ``p(s_{N+1})`` of the adjacent ribbon samples, or
            ``None`` where the run reaches the end of the strand.

    The chain is extended by the fixed ends (their reference positions continue the example's first and
    last steps), both terms of Eq. 7 run over the extended chain, and the normal equations of the
    least-squares problem (pentadiagonal) are solved directly (:func:`hairfit._synthesis_kernels.gap_solve`).
    With neither end fixed the example itself is returned.
    """
    ref = np.asarray(reference, dtype=np.float64)
    n = len(ref)
    if before is None and after is None:
        return ref.copy()
    first_step = ref[1] - ref[0] if n > 1 else np.zeros(3)
    last_step = ref[-1] - ref[-2] if n > 1 else np.zeros(3)
    chain = [ref]
    if before is not None:
        chain.insert(0, (ref[0] - first_step)[None])
    if after is not None:
        chain.append((ref[-1] + last_step)[None])
    pref = np.ascontiguousarray(np.concatenate(chain))
    none = np.zeros(3)
    return _sk.gap_solve(pref, before is not None, after is not None,
                         none if before is None else np.asarray(before, dtype=np.float64).reshape(3),
                         none if after is None else np.asarray(after, dtype=np.float64).reshape(3), float(alpha))


# --------------------------------------------------------------------------- ribbons, subsets, wisps


def _interval_schedule(starts: np.ndarray, ends: np.ndarray, weight: np.ndarray) -> list[int]:
    """Indices of a maximum-weight set of pairwise non-overlapping closed intervals."""
    order = np.argsort(ends, kind="stable")
    s, e, w = starts[order], ends[order], weight[order]
    # p[j]: last interval (in sorted order) ending before s[j]
    p = np.searchsorted(e, s, side="left") - 1
    best = np.zeros(len(order) + 1)
    take = np.zeros(len(order), dtype=bool)
    for j in range(len(order)):
        incl = w[j] + best[p[j] + 1]
        if incl > best[j]:
            best[j + 1], take[j] = incl, True
        else:
            best[j + 1] = best[j]
    chosen = []
    j = len(order) - 1
    while j >= 0:
        if take[j] and w[j] + best[p[j] + 1] >= best[j]:
            chosen.append(int(order[j]))
            j = p[j]
        else:
            j -= 1
    return chosen[::-1]


def _subsets(starts: np.ndarray, ends: np.ndarray) -> list[list[int]]:
    """Split ribbons into subsets without overlap, each of maximal covered length, every ribbon used."""
    n = len(starts)
    used = np.zeros(n, dtype=bool)
    weight = (ends - starts + 1).astype(np.float64)
    out: list[list[int]] = []
    while not used.all():
        free = np.flatnonzero(~used)
        chosen = [int(free[i]) for i in _interval_schedule(starts[free], ends[free], weight[free])]
        used[chosen] = True
        # top up with already-used ribbons that fit in the gaps
        for j in np.argsort(-weight):
            if j in chosen:
                continue
            if all(ends[j] < starts[c] or starts[j] > ends[c] for c in chosen):
                chosen.append(int(j))
        out.append(sorted(chosen, key=lambda c: starts[c]))
    return out


def build_wisps(cluster_index: int, example: np.ndarray, cover: StrandSet, members: np.ndarray,
                cfg: SynthesisConfig, *, scalp_tree: cKDTree | None = None,
                cover_tree: cKDTree | None = None, cover_tangents: np.ndarray | None = None,
                own: list[np.ndarray | None] | None = None, own_captured: list[int] | None = None) -> list[Wisp]:
    """The wisps of one cluster. ``example`` is the transformed example ``(n, 3)`` at ``cfg.spacing``.

    With ``scalp_tree`` (a KD-tree of scalp samples) each wisp starts at its sample nearest the scalp
    before its first matched sample: a simulated example also stands for the strands that start at any
    of its middle points (§4), so the part before that point is not hair of this wisp. ``cover_tree`` (a
    KD-tree of the cover samples) and ``cover_tangents`` (their unit tangents) decide where the unmatched
    tail leaves the captured hair (``cfg.tails``). ``own`` (each member's own best fit, at ``cfg.spacing``;
    None where it has none) gives the members their own root sides and tails (:class:`OwnEndConfig`);
    ``own_captured`` (per member, the sample of its own curve where the captured hair it runs along ends, -1
    where it runs along none: :func:`continued_fits`) exempts that captured stretch from the tail's cuts.
    """
    example = np.asarray(example, dtype=np.float64)
    n = len(example)
    sub = cover.select(members)
    pts = sub.points.astype(np.float64)
    sid = sub.strand_index
    _, idx = cKDTree(example).query(pts)
    offset = pts - example[idx]
    k = sub.n_strands
    seg_lo = np.full(k, n, dtype=np.int64)
    seg_hi = np.full(k, -1, dtype=np.int64)
    np.minimum.at(seg_lo, sid, idx)
    np.maximum.at(seg_hi, sid, idx)
    mean_off = np.zeros((k, 3))
    np.add.at(mean_off, sid, offset)
    mean_off /= sub.counts[:, None]
    # ribbons: overlapping segments and agreeing offsets
    lo = np.maximum(seg_lo[:, None], seg_lo[None, :])
    hi = np.minimum(seg_hi[:, None], seg_hi[None, :])
    span = seg_hi - seg_lo + 1
    overlap = (hi - lo + 1) / np.minimum(span[:, None], span[None, :])
    close = np.linalg.norm(mean_off[:, None] - mean_off[None, :], axis=2) < cfg.ribbons.gap
    adj = sp.csr_matrix((overlap >= cfg.ribbons.overlap) & close)
    n_rib, rib_of_strand = connected_components(adj, directed=False)
    rib_of_point = rib_of_strand[sid]
    # ribbon centre offsets per example index: mean of matched offsets, interpolated along the index
    sums = np.zeros((n_rib, n, 3))
    cnts = np.zeros((n_rib, n))
    np.add.at(sums, (rib_of_point, idx), offset)
    np.add.at(cnts, (rib_of_point, idx), 1.0)
    r_lo = np.full(n_rib, n, dtype=np.int64)
    r_hi = np.full(n_rib, -1, dtype=np.int64)
    np.minimum.at(r_lo, rib_of_strand, seg_lo)
    np.maximum.at(r_hi, rib_of_strand, seg_hi)
    centre_off = np.zeros((n_rib, n, 3))
    n_cover = np.bincount(rib_of_strand, minlength=n_rib)
    for r in range(n_rib):  # ribbons of one cluster: a handful
        have = np.flatnonzero(cnts[r] > 0)
        mean = sums[r, have] / cnts[r, have, None]
        grid = np.arange(n)
        for d in range(3):
            centre_off[r, :, d] = np.interp(grid, have, mean[:, d])
    member_dev = _member_deviation(sub, idx, example[None] + centre_off[rib_of_strand], seg_lo, seg_hi)
    wisps = []
    for subset in _subsets(r_lo, r_hi):
        centre = np.empty((n, 3))
        matched = np.zeros(n, dtype=bool)
        for r in subset:
            sl = slice(r_lo[r], r_hi[r] + 1)
            centre[sl] = example[sl] + centre_off[r, sl]
            matched[sl] = True
        runs = _runs(~matched)
        for a, b in runs:  # unmatched runs [a, b)
            before = centre[a - 1] if a > 0 else None
            after = centre[b] if b < n else None
            centre[a:b] = solve_gap(example[a:b], before, after, alpha=cfg.alpha)
        have = np.flatnonzero(matched)
        start = 0
        if scalp_tree is not None:
            start = int(_nearest_to_scalp(centre[: have[0] + 1], np.array([have[0] + 1]), scalp_tree)[0])
        last = int(have[-1])
        stop = last + 1 + _tail_length(centre[last:], cfg, cover_tree, cover_tangents)
        sl = slice(start, max(stop, start + 2))
        mine = np.isin(rib_of_strand, subset)
        dev = member_dev[mine, sl]
        who = np.flatnonzero(mine).tolist()
        first = np.full(len(who), int(have[0]) - start, dtype=np.int64)
        end = np.full(len(who), last - start, dtype=np.int64)
        roots: list[np.ndarray] = [np.empty((0, 3))] * len(who)
        tails: list[np.ndarray | None] = [None] * len(who)
        if own is not None:
            # where a member's captured segment stops short of the wisp's first / last matched sample
            first, end = _own_inside(centre[sl], dev, seg_lo[mine] - start, seg_hi[mine] - start, first, end,
                                     [own[i] for i in who], cfg, cover_tree, cover_tangents)
            rows = np.arange(len(who))
            if (first > 0).any():
                at = centre[start + first] + dev[rows, first]  # each member's first sample
                roots = _own_roots([own[i] if f > 0 else None for i, f in zip(who, first, strict=True)], at, cfg,
                                   scalp_tree)
            at = centre[start + end] + dev[rows, end]  # ... and its last one
            tails = _own_tails([own[i] for i in who], at, cfg, cover_tree, cover_tangents,
                               captured=None if own_captured is None else [own_captured[i] for i in who])
        wisps.append(Wisp(centre[sl], matched[sl], int(n_cover[subset].sum()), cluster_index,
                          dev.astype(np.float32), first, end, roots, tails))
    return wisps


def _workers(points: np.ndarray) -> int:
    """KD-tree query threads: all for large batches, one for small ones (starting threads costs more)."""
    return -1 if len(points) >= 20_000 else 1


#: mm; the scalp queries of :func:`_nearest_to_scalp` look this far first (a curve that comes closer has
#: its nearest sample among those), the whole tree only for curves that stay farther.
SCALP_REACH = 10.0


def _nearest_to_scalp(points: np.ndarray, counts: np.ndarray, scalp_tree: cKDTree) -> np.ndarray:
    """``(len(counts),)`` int64: per curve (``counts`` consecutive rows of ``points (P, 3)`` each, none empty),
    the index within it of its first sample nearest a scalp sample — ``argmin`` of the distances, computed
    exactly but with a query bounded by ``SCALP_REACH`` wherever a curve comes that close (a KD-tree of a
    surface answers far queries slowly)."""
    d, _ = scalp_tree.query(points, distance_upper_bound=SCALP_REACH, workers=_workers(points))
    seg = np.repeat(np.arange(len(counts)), counts)
    start = np.cumsum(counts) - counts
    far = ~np.isfinite(np.minimum.reduceat(d, start))
    if far.any():  # curves that stay beyond the reach: their true distances
        rows = np.flatnonzero(far[seg])
        d[rows] = scalp_tree.query(points[rows], workers=_workers(rows))[0]
    order = np.lexsort((d, seg))  # per curve, nearest first (ties: the earliest sample)
    return order[start] - start


def _tail_length(path: np.ndarray, cfg: SynthesisConfig, cover_tree: cKDTree | None,
                 cover_tangents: np.ndarray | None) -> int:
    """How many samples of the unmatched tail ``path[1:]`` to keep after its last matched sample ``path[0]``.

    The tail follows its example only while it hangs: examples hang under gravity (-y) close to the body,
    so a tail climbing above, or standing out sideways from, the last matched sample means T turned the
    example away from gravity there, where no data supports it; nor past where it leaves the captured
    hair (no cover sample within ``cfg.tails.gap``; with ``cover_tangents``, none that also runs along it
    within ``cfg.tails.angle``).
    """
    return int(_tail_lengths([path], cfg, cover_tree, cover_tangents)[0])


def _tail_lengths(paths: list[np.ndarray], cfg: SynthesisConfig, cover_tree: cKDTree | None,
                  cover_tangents: np.ndarray | None) -> np.ndarray:
    """``(len(paths),)`` int64: :func:`_tail_length` of each path, with one cover query for them all."""
    out = np.zeros(len(paths), dtype=np.int64)
    live = [i for i, p in enumerate(paths) if len(p) > 1]
    if not live:
        return out
    tails = np.concatenate([paths[i][1:] for i in live])
    n_tail = np.array([len(paths[i]) - 1 for i in live], dtype=np.int64)
    head = np.repeat(np.array([paths[i][0] for i in live]).reshape(-1, 3), n_tail, axis=0)
    spread = np.hypot(tails[:, 0], tails[:, 2]) - np.hypot(head[:, 0], head[:, 2])
    away = (tails[:, 1] > head[:, 1] + cfg.tails.rise) | (spread > cfg.tails.spread)
    start = np.cumsum(n_tail) - n_tail
    pos = np.arange(len(tails)) - np.repeat(start, n_tail)

    def first_away() -> np.ndarray:  # per tail, the first sample turning away (its length where none does)
        return np.minimum.reduceat(np.where(away, pos, np.repeat(n_tail, n_tail)), start)

    if cover_tree is not None:
        n_path = n_tail + 1
        tangents = np.delete(_unit_tangents_of([paths[i] for i in live]), np.cumsum(n_path) - n_path, axis=0)
        # the cover test only matters before a tail's first turn away: asked in growing steps along the
        # tails, each step only of the tails not cut yet
        done = np.zeros(len(tails), dtype=bool)
        reach = 8
        while True:
            cut = first_away()
            ask = ~done & (pos < np.repeat(cut, n_tail)) & (pos < reach)
            if not ask.any():
                break
            rows = np.flatnonzero(ask)
            away[rows] |= ~_along_cover(tails[rows], tangents[rows], cfg.tails.gap, cfg, cover_tree, cover_tangents)
            done[rows] = True
            reach *= 2
    out[live] = first_away()
    return out


def _along_cover(points: np.ndarray, tangents: np.ndarray, gap: float, cfg: SynthesisConfig,
                 cover_tree: cKDTree, cover_tangents: np.ndarray | None) -> np.ndarray:
    """``(N,)`` bool: a cover sample lies within ``gap`` mm of each point and (with ``cover_tangents``, unless
    ``cfg.tails.angle >= 90``) runs along its unit tangent within ``cfg.tails.angle`` degrees, sign-free."""
    if cover_tangents is None or cfg.tails.angle >= 90.0:
        d_cov, _ = cover_tree.query(points, distance_upper_bound=gap, workers=_workers(points))
        return np.isfinite(d_cov)
    d_cov, near = cover_tree.query(points, k=8, distance_upper_bound=gap, workers=_workers(points))
    found = np.isfinite(d_cov)
    cos = np.abs(np.einsum("ijk,ik->ij", cover_tangents[np.where(found, near, 0)], tangents))
    return (found & (cos >= np.cos(np.radians(cfg.tails.angle)))).any(axis=1)


def _unit_tangents(path: np.ndarray) -> np.ndarray:
    """``(n, 3)`` unit tangents of a polyline (central differences; zero for a single point)."""
    t = np.gradient(path, axis=0) if len(path) > 1 else np.zeros_like(path)
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def _unit_tangents_of(paths: list[np.ndarray]) -> np.ndarray:
    """:func:`_unit_tangents` of each of ``paths`` (each of at least two points), concatenated: the same
    differences in one pass."""
    flat = np.concatenate(paths)
    n = np.array([len(p) for p in paths], dtype=np.int64)
    end = np.cumsum(n)
    start = end - n
    t = np.empty_like(flat)
    t[1:-1] = (flat[2:] - flat[:-2]) / 2.0
    t[start] = flat[start + 1] - flat[start]
    t[end - 1] = flat[end - 1] - flat[end - 2]
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def _own_inside(centre: np.ndarray, dev: np.ndarray, seg_first: np.ndarray, seg_last: np.ndarray, first: np.ndarray,
                last: np.ndarray, own: list[np.ndarray | None], cfg: SynthesisConfig, cover_tree: cKDTree | None,
                cover_tangents: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Per member of a wisp (``centre (n, 3)``, member offsets ``dev (M, n, 3)``, each member's captured
    segment ``[seg_first, seg_last]`` within the wisp's matched range ``[first, last]``): the samples where
    its own root side and own tail join it, ``(first (M,), last (M,))``.

    Between the end of its segment and the wisp's end, a member's strand either follows the wisp (the
    other members' captured hair, its own offset held) or its own fit (moved to meet the segment's end),
    whichever runs along more cover samples (:func:`_along_cover` within ``cfg.own_ends.support_gap``, over
    as many samples as that stretch of the wisp has; ties go to the own fit). Without a cover tree, or
    where the own fit does not come within ``cfg.own_ends.joint_gap`` of the segment's end, the wisp's.
    """
    first, last = first.copy(), last.copy()
    if cover_tree is None:
        return first, last
    seg_first = np.clip(seg_first, first, last)
    seg_last = np.clip(seg_last, seg_first, last)
    paths, sides = [], []  # the wisp's and the own fit's stretch of each (member, root side?), in turn
    for r, curve in enumerate(own):
        for root_side in (True, False):
            if root_side and seg_first[r] > first[r]:
                a, b = first[r], seg_first[r]
            elif not root_side and seg_last[r] < last[r]:
                a, b = seg_last[r], last[r]
            else:
                continue
            wisp_part = centre[a : b + 1] + dev[r, a : b + 1]
            joint = wisp_part[-1] if root_side else wisp_part[0]
            hit = _joined(curve, joint, cfg)
            if hit is None:
                continue
            j, moved = hit
            own_part = moved[max(0, j - (b - a)) : j + 1] if root_side else moved[j : j + (b - a) + 1]
            if len(own_part) < 2:
                continue
            sides.append((r, root_side))
            for part in (wisp_part, own_part):  # each scored without its joint sample
                keep = slice(None, -1) if root_side else slice(1, None)
                paths.append((part[keep], _unit_tangents(part)[keep]))
    if not sides:
        return first, last
    lengths = np.array([len(p) for p, _ in paths])
    hits = _along_cover(np.concatenate([p for p, _ in paths]), np.concatenate([t for _, t in paths]),
                        cfg.own_ends.support_gap, cfg, cover_tree, cover_tangents)  # one query for the whole wisp
    score = np.add.reduceat(hits.astype(np.float64), np.cumsum(lengths) - lengths) / lengths
    for (r, root_side), wisp_score, own_score in zip(sides, score[::2], score[1::2], strict=True):
        if own_score >= wisp_score:
            if root_side:
                first[r] = seg_first[r]
            else:
                last[r] = seg_last[r]
    return first, last


def _joined(curve: np.ndarray | None, joint: np.ndarray, cfg: SynthesisConfig) -> tuple[int, np.ndarray] | None:
    """``(j, moved)``: ``curve`` (a member's own fit) moved rigidly so that its sample ``j`` nearest ``joint``
    lies on it; None where the curve does not come within ``cfg.own_ends.joint_gap`` of ``joint``."""
    if curve is None or len(curve) < 2:
        return None
    d = np.linalg.norm(curve - joint, axis=1)
    j = int(np.argmin(d))
    if d[j] > cfg.own_ends.joint_gap:
        return None
    return j, curve + (joint - curve[j])


def _own_tail(curve: np.ndarray | None, joint: np.ndarray, cfg: SynthesisConfig, cover_tree: cKDTree | None,
              cover_tangents: np.ndarray | None) -> np.ndarray | None:
    """``(k, 3)``: the part of ``curve`` (a member's own fit) after its sample nearest ``joint``, moved to
    start from ``joint`` and cut as a wisp's tail is (:func:`_tail_length`); None (keep the wisp's tail)
    where the curve does not come within ``cfg.own_ends.joint_gap`` of ``joint``."""
    hit = _joined(curve, joint, cfg)
    if hit is None:
        return None
    j, moved = hit
    path = moved[j:]
    return path[1 : 1 + _tail_length(path, cfg, cover_tree, cover_tangents)]


def _own_root(curve: np.ndarray | None, joint: np.ndarray, cfg: SynthesisConfig, scalp_tree: cKDTree | None) -> np.ndarray:
    """``(k, 3)``: the part of ``curve`` (a member's own fit) before its sample nearest ``joint``, moved to meet
    ``joint`` and starting at its sample nearest the scalp; empty where the curve does not come within
    ``cfg.own_ends.joint_gap`` of ``joint`` (or leaves nothing before it)."""
    hit = _joined(curve, joint, cfg)
    if hit is None or hit[0] == 0:
        return np.empty((0, 3))
    j, moved = hit
    part = moved[:j]
    if scalp_tree is not None:
        part = part[int(_nearest_to_scalp(part, np.array([len(part)]), scalp_tree)[0]):]
    return part


def _own_tails(curves: list[np.ndarray | None], joints: np.ndarray, cfg: SynthesisConfig,
               cover_tree: cKDTree | None, cover_tangents: np.ndarray | None, *,
               captured: list[int] | None = None) -> list[np.ndarray | None]:
    """:func:`_own_tail` of each ``curves[r]`` at ``joints[r]``, the tails cut in one batch
    (:func:`_tail_lengths`). With ``captured`` (per curve, its last sample on captured hair, -1: none) the
    stretch up to that sample is kept whole and the cuts start from it: the hair there was seen, so neither
    gravity nor the cover's reach is a reason to stop (a strand over the shoulder, a curl turning up)."""
    paths: list[np.ndarray] = []
    held: list[np.ndarray] = []
    where: list[int] = []
    for r, curve in enumerate(curves):
        hit = _joined(curve, joints[r], cfg)
        if hit is not None:
            j, moved = hit
            seen = max(int(captured[r]) - j, 0) if captured is not None else 0
            held.append(moved[j + 1 : j + seen + 1])
            paths.append(moved[j + seen :])
            where.append(r)
    out: list[np.ndarray | None] = [None] * len(curves)
    for r, kept, path, keep in zip(where, held, paths, _tail_lengths(paths, cfg, cover_tree, cover_tangents),
                                   strict=True):
        out[r] = np.concatenate([kept, path[1 : 1 + keep]])
    return out


def _own_roots(curves: list[np.ndarray | None], joints: np.ndarray, cfg: SynthesisConfig,
               scalp_tree: cKDTree | None) -> list[np.ndarray]:
    """:func:`_own_root` of each ``curves[r]`` (None: an empty root side) at ``joints[r]``, with one scalp
    query for them all."""
    out: list[np.ndarray] = [np.empty((0, 3))] * len(curves)
    parts: list[np.ndarray] = []
    where: list[int] = []
    for r, curve in enumerate(curves):
        hit = _joined(curve, joints[r], cfg)
        if hit is not None and hit[0] > 0:
            parts.append(hit[1][: hit[0]])
            where.append(r)
    if not parts:
        return out
    if scalp_tree is None:
        for r, part in zip(where, parts, strict=True):
            out[r] = part
        return out
    first = _nearest_to_scalp(np.concatenate(parts), np.array([len(p) for p in parts], dtype=np.int64), scalp_tree)
    for r, part, f in zip(where, parts, first, strict=True):
        out[r] = part[int(f):]
    return out


def _member_deviation(strands: StrandSet, idx: np.ndarray, centres: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray) -> np.ndarray:
    """``(k, n, 3)``: each strand's offset from its ribbon centre ``centres (k, n, 3)`` at every example index.

    Strand ``i`` (its samples matched to example indices ``idx``) spans the example segment
    ``[lo[i], hi[i]]``: it is oriented along the example (reversed if its samples run against the
    indices) and resampled evenly in its own arc length to one point per index of the segment, so the
    strand's own shape (curls and waves included, however the example bends) is kept; averaging the
    samples matched to each index instead folds a strand that is curlier than its example (a ringlet
    matched to a smooth example puts samples of different turns on one index). Beyond the segment the
    offset is held at its end values.
    """
    k, n = centres.shape[:2]
    counts = strands.counts
    sid = strands.strand_index
    pos = np.arange(strands.n_points) - strands.offsets[sid]
    # orientation: the sign of the covariance of sample order and matched index, per strand
    mean_pos = np.bincount(sid, weights=pos, minlength=k) / counts
    mean_idx = np.bincount(sid, weights=idx, minlength=k) / counts
    cov = np.bincount(sid, weights=(pos - mean_pos[sid]) * (idx - mean_idx[sid]), minlength=k)
    flip = cov < 0
    order = np.where(flip[sid], strands.offsets[sid] + counts[sid] - 1 - pos, np.arange(strands.n_points))
    oriented = StrandSet(strands.points[order], strands.offsets)
    lo = np.minimum(lo, n - 2)
    hi = np.maximum(hi, lo + 1)  # at least two points per strand
    span = hi - lo + 1
    q = oriented.resample_counts(span).points.astype(np.float64)
    rows = np.repeat(np.arange(k), span)
    cols = np.repeat(lo, span) + (np.arange(int(span.sum())) - np.repeat(np.cumsum(span) - span, span))
    dev = np.zeros((k, n, 3))
    dev[rows, cols] = q - centres[rows, cols]
    held = np.clip(np.arange(n)[None, :], lo[:, None], hi[:, None])
    return dev[np.arange(k)[:, None], held]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open ``[a, b)`` runs of True in a boolean array."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(padded)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


# --------------------------------------------------------------------------- dense strands


def _frames(centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parallel-transport normal/binormal ``(n, 3)`` each along a polyline."""
    t = np.gradient(centre, axis=0)
    norm = np.linalg.norm(t, axis=1)
    good = norm > 1e-9
    if not good.any():  # a wisp collapsed to a point: any frame will do
        t = np.tile([0.0, -1.0, 0.0], (len(centre), 1))
    else:  # repeated samples take the tangent of the nearest sample that has one
        nearest = np.flatnonzero(good)[np.clip(np.searchsorted(np.flatnonzero(good), np.arange(len(t))), 0, good.sum() - 1)]
        t = t[nearest] / norm[nearest, None]
    u = np.cross(t[0], [0.0, 1.0, 0.0])
    if np.linalg.norm(u) < 1e-6:
        u = np.cross(t[0], [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    us = _sk.transport_normals(np.ascontiguousarray(t, dtype=np.float64), u)
    return us, np.cross(t, us)


def synthesize_strands(wisps: list[Wisp], scalp_points: np.ndarray, *, boundary: SignedDistance | None,
                       cfg: SynthesisConfig, volume: HairVolume | None = None, body: SignedDistance | None = None) -> StrandSet:
    """Dense output strands from ``wisps``: ``cfg.n_strands`` in all, rooted on the scalp samples.

    With a ``volume`` (and ``cfg.fill_bundles``) strands on a bundle's skin are spread into its inside;
    ``body`` (default ``boundary``) is the head the medial points must stay ``cfg.fill.margin`` clear of.
    """
    if not wisps:
        raise ParameterError("no wisps to synthesize strands from (the fitting found no cluster)")
    body = body if body is not None else boundary
    rng = np.random.default_rng(cfg.seed)
    weight = np.array([max(w.n_cover, 1) for w in wisps], dtype=np.float64)
    share = weight / weight.sum() * cfg.n_strands
    count = np.floor(share).astype(np.int64)
    rest = cfg.n_strands - int(count.sum())
    count[np.argsort(-(share - count))[:rest]] += 1
    scalp = np.asarray(scalp_points, dtype=np.float64)
    scalp_tree = cKDTree(scalp)
    start_rng = np.random.default_rng([cfg.seed, 1])  # its own stream: the offsets do not change with it
    parts = []
    for wisp, c in zip(wisps, count, strict=True):  # one small batch of strands per wisp
        if c == 0:
            continue
        u, v = _frames(wisp.centre)
        rad = np.sqrt(rng.random(c))
        ang = rng.random(c) * 2 * np.pi
        a, b = rad * np.cos(ang), rad * np.sin(ang)
        # each strand follows one of the wisp's cover strands, within a small disc about it
        who = rng.permutation(np.arange(c) % len(wisp.members))
        disc = (a[:, None, None] * u[None] + b[:, None, None] * v[None]) * cfg.strand_jitter
        pts = wisp.centre[None] + wisp.members[who].astype(np.float64) + disc
        if cfg.roots.spread > 0 and wisp.n_cover >= 2 and len(wisp.centre) > 2:
            first = _root_starts(wisp.centre, c, body, cfg, start_rng)
        else:
            first = np.zeros(c, dtype=np.int64)
        parts.append(_with_own_ends(pts, first, wisp, who, disc))
    # every wisp has the length of its example (less where a strand starts along it)
    counts = np.concatenate([n for _, n in parts])
    flat = np.concatenate([p for p, _ in parts])
    strands = StrandSet.from_counts(flat, counts)
    if volume is not None and cfg.fill_bundles:
        strands = fill_bundles(strands, volume, body, cfg, rng)
    return _root_and_clear(low_pass(strands, cfg.smooth), scalp, scalp_tree, boundary, cfg)


def _ragged(parts: list[np.ndarray] | list[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(flat (P, 3), first row (m,), count (m,), given (m,) bool)`` of ``m`` point arrays, each possibly None."""
    given = np.array([p is not None for p in parts], dtype=bool)
    count = np.array([0 if p is None else len(p) for p in parts], dtype=np.int64)
    flat = np.concatenate([p for p in parts if p is not None and len(p)]) if count.any() else np.empty((0, 3))
    return flat, np.cumsum(count) - count, count, given


def _with_own_ends(pts: np.ndarray, first: np.ndarray, wisp: Wisp, who: np.ndarray,
                   disc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Strands ``pts (c, n, 3)`` of ``wisp`` (strand ``s`` following member ``who[s]``, starting at sample
    ``first[s]``, its disc offset ``disc[s]``) with the wisp's root side (before the member's
    ``wisp.first``) replaced by the member's own (``wisp.roots``) where it has one, whatever ``first[s]``,
    and its tail after the member's ``wisp.last`` by the member's own (``wisp.tails``) where it has one;
    returns the flat points and the count of each strand. A member's own root side is non-empty only
    where its ``wisp.first`` is above 0 (:func:`build_wisps`)."""
    c, n = pts.shape[:2]
    pre_flat, pre_row, pre_n, _ = _ragged(wisp.roots)
    suf_flat, suf_row, suf_n, has_tail = _ragged(wisp.tails)
    w_first = wisp.first[who]
    w_last = wisp.last[who]
    k = pre_n[who]  # prefix length: a strand with its member's own root side starts on it (not at ``first``)
    begin = np.where(k > 0, w_first, first)
    own_tail = has_tail[who] & (begin <= w_last)
    end = np.where(own_tail, w_last + 1, n)
    q = np.where(own_tail, suf_n[who], 0)  # suffix length
    body = end - begin
    counts = k + body + q
    out = np.empty((int(counts.sum()), 3))
    start = np.cumsum(counts) - counts
    idx = np.arange(n)[None, :]
    keep = (idx >= begin[:, None]) & (idx < end[:, None])
    out[np.repeat(start + k, body) + np.arange(int(body.sum())) - np.repeat(np.cumsum(body) - body, body)] = pts[keep]
    rows = np.arange(c)
    for flat, row, length, at, d in ((pre_flat, pre_row, k, start, disc[rows, np.minimum(w_first, n - 1)]),
                                     (suf_flat, suf_row, q, start + k + body, disc[rows, np.minimum(w_last, n - 1)])):
        if length.any():
            s = np.repeat(np.arange(c), length)
            j = np.arange(int(length.sum())) - np.repeat(np.cumsum(length) - length, length)
            out[at[s] + j] = flat[row[who[s]] + j] + d[s]
    return out, counts


def _root_starts(centre: np.ndarray, c: int, body: SignedDistance | None, cfg: SynthesisConfig,
                 rng: np.random.Generator) -> np.ndarray:
    """``(c,)`` int: the wisp sample each of ``c`` strands starts at, uniform over the wisp's first
    ``cfg.roots.spread`` mm while it runs within ``cfg.roots.reach`` mm of ``body``, leaving every strand at
    least ``cfg.roots.min_strand`` mm."""
    seg = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    near = np.ones(len(centre), dtype=bool) if body is None else body.signed_distance(centre)[0] <= cfg.roots.reach
    run = len(centre) if near.all() else int(np.argmin(near))  # the first run of samples over the scalp
    last = min(run - 1, int(np.searchsorted(s, cfg.roots.spread, side="right")) - 1,
               int(np.searchsorted(s, s[-1] - cfg.roots.min_strand, side="right")) - 1)
    if last <= 0:
        return np.zeros(c, dtype=np.int64)
    return rng.integers(0, last + 1, size=c)


def _fill_targets(points: np.ndarray, tangents: np.ndarray, volume: HairVolume, body: SignedDistance | None,
                  cfg: SynthesisConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(offset (N, 3), depth (N,))`` toward the medial point of the bundle under each point, zero (and
    depth 0) where it is not a bundle to fill: too shallow, no hidden cavity there, or against ``body``."""
    offset, depth = volume.medial_offsets(points, tangents)
    # the medial point must lie in a hidden cavity, not just deep inside a wall: curls dilated by the walls
    # look like solid bundles, and a strand moved to a ringlet's axis leaves the ringlet
    keep = (depth >= cfg.fill.min_depth) & volume.enclosed_at(points + offset)
    if body is not None and keep.any():
        keep[keep] = body.signed_distance(points[keep] + offset[keep])[0] > cfg.fill.margin
    offset[~keep] = 0.0
    return offset, np.where(keep, depth, 0.0)


def _smooth_along(strands: StrandSet, values: np.ndarray, half: int) -> np.ndarray:
    """``values (P, k)`` averaged over a window of ``2 half + 1`` samples along each strand (clipped at its ends)."""
    if half <= 0:
        return values
    sid = strands.strand_index
    i = np.arange(strands.n_points)
    a = np.maximum(strands.offsets[sid], i - half)
    b = np.minimum(strands.offsets[sid + 1] - 1, i + half)
    cs = np.concatenate([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    return (cs[b + 1] - cs[a]) / (b - a + 1)[:, None]


def low_pass(strands: StrandSet, sigma: float) -> StrandSet:
    """``strands`` smoothed along each strand to a width of about ``sigma`` mm; roots and tips stay put.

    Three-sample moving averages repeated ``k`` times approach a Gaussian of ``k · 2/3`` samples² variance;
    ``k`` is chosen from the strands' mean sample step. Each pass holds every strand's root and tip, so
    neither the rooting nor the length's end moves. ``sigma <= 0`` returns ``strands``.
    """
    if sigma <= 0 or strands.n_points < 3:
        return strands
    pts = strands.points.astype(np.float64)
    same = strands.strand_index[1:] == strands.strand_index[:-1]
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)[same]
    if not step.size or step.mean() <= 0:
        return strands
    passes = max(1, round(1.5 * (sigma / float(step.mean())) ** 2))
    ends = np.concatenate([strands.offsets[:-1], strands.offsets[1:] - 1])
    held = pts[ends]
    for _ in range(passes):
        pts = _smooth_along(strands, pts, 1)
        pts[ends] = held
    return StrandSet(pts, strands.offsets)


def fill_bundles(strands: StrandSet, volume: HairVolume, body: SignedDistance | None, cfg: SynthesisConfig,
                 rng: np.random.Generator) -> StrandSet:
    """``strands`` with each one moved a random share of the way from a bundle's skin toward its axis
    (see ``SynthesisConfig.fill_bundles``); samples where the volume is shallow, or whose medial point lies
    within ``cfg.fill.margin`` of ``body``, do not move."""
    pts = strands.points.astype(np.float64)
    # the offsets are climbed at every third sample (and each strand's last) and interpolated between:
    # they vary over the bundle's radius, and are smoothed over fill_smooth along the strand anyway
    sid = strands.strand_index
    pos = np.arange(strands.n_points) - strands.offsets[sid]
    at = np.flatnonzero((pos % 3 == 0) | (pos == strands.counts[sid] - 1))
    offset, depth = _fill_targets(pts[at], strands.tangents()[at].astype(np.float64), volume, body, cfg)
    keep = depth > 0
    every = np.arange(strands.n_points)
    offset = np.stack([np.interp(every, at, offset[:, c]) for c in range(3)], axis=1)
    offset = _smooth_along(strands, offset, round(cfg.fill.smooth / cfg.spacing))
    share = 1.0 - np.sqrt(rng.random(strands.n_strands))
    log.info("synthesis: %.1f %% of the strand samples lie on a bundle's skin and are spread into it",
             100.0 * keep.mean() if keep.size else 0.0)
    return StrandSet(pts + share[sid, None] * offset, strands.offsets)


def _root_and_clear(strands: StrandSet, scalp: np.ndarray, tree: cKDTree, boundary: SignedDistance | None,
                    cfg: SynthesisConfig) -> StrandSet:
    _, nearest = tree.query(strands.roots.astype(np.float64))
    shift = scalp[nearest] - strands.roots
    pts = strands.points.astype(np.float64)
    s = strands.arclength()
    sid = strands.strand_index
    fade = np.clip(1.0 - s / cfg.roots.blend, 0.0, 1.0)
    pts += shift[sid] * fade[:, None]
    if boundary is not None:
        for _ in range(3):  # projection along the gradient: exact for a sphere, converges for smooth bodies
            d, grad = boundary.signed_distance(pts)
            inside = d < cfg.roots.clearance
            if not inside.any():
                break
            pts[inside] -= (d[inside] - cfg.roots.clearance)[:, None] * grad[inside]
    return StrandSet(pts, strands.offsets)


def continued_fits(own: PieceFits, pieces: StrandSet, parent: np.ndarray, examples: StrandSet,
                   spacing: float) -> tuple[list[np.ndarray | None], list[int]]:
    """Per cover piece, its own fit continued along the captured hair (``OwnEndConfig.along_cover``): the fit
    up to its sample nearest the piece's end, the piece's end, the rest of its cover strand (the pieces after
    it with the same ``parent``; the fitting's pieces are consecutive and share their end samples), then the
    own fit of that strand's last piece beyond the strand's end (moved to start there); ``(n, 3)`` float64
    at about ``spacing`` mm, or None where the piece has no own fit. ``examples`` at ``spacing``. Also, per
    piece, the sample of its curve nearest its strand's end (the last on captured hair; -1 for a strand's
    last piece, whose curve runs along no more of it, and for a piece without a fit)."""
    n = pieces.n_strands
    par = np.asarray(parent, dtype=np.int64)
    if len(par) != n:
        raise ParameterError(f"continued_fits needs one parent per piece ({n}), got {len(par)}")
    pts = pieces.points.astype(np.float64)
    last_of = np.arange(n)
    for i in range(n - 2, -1, -1):  # the last piece of each piece's strand (pieces of a strand are consecutive)
        if par[i + 1] == par[i]:
            last_of[i] = last_of[i + 1]
    out: list[np.ndarray | None] = []
    captured: list[int] = []
    for i in range(n):  # one small array per piece (thousands)
        curve = own.curve(i, examples)
        captured.append(-1)
        if curve is None:
            out.append(None)
            continue
        end = pts[pieces.offsets[i + 1] - 1]
        j = int(np.argmin(np.linalg.norm(curve - end, axis=1)))
        parts = [curve[: j + 1], end[None]]
        k = int(last_of[i])
        if k > i:
            parts.append(pts[pieces.offsets[i + 1] : pieces.offsets[k + 1]])  # the following pieces' samples
            beyond = own.curve(k, examples)
            if beyond is not None:
                tip = pts[pieces.offsets[k + 1] - 1]
                jk = int(np.argmin(np.linalg.norm(beyond - tip, axis=1)))
                parts.append(beyond[jk + 1 :] + (tip - beyond[jk]))
        else:
            parts.append(curve[j + 1 :] + (end - curve[j]))
        path = np.concatenate(parts)
        keep = np.ones(len(path), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9  # the shared end samples, once
        out.append(_resampled(path[keep], spacing))
        if k > i:
            captured[-1] = int(np.argmin(np.linalg.norm(out[-1] - pts[pieces.offsets[k + 1] - 1], axis=1)))
    return out, captured


def _resampled(path: np.ndarray, spacing: float) -> np.ndarray:
    """``path (n, 3)`` resampled by arc length every ``spacing`` mm (its last sample kept)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    if s[-1] <= 0:
        return path[:1].copy()
    t = np.append(np.arange(0.0, s[-1], spacing), s[-1])
    return np.stack([np.interp(t, s, path[:, d]) for d in range(3)], axis=1)


#: Members of a user example's wisp: the strands following it spread over as many offsets about it.
USER_WISP_MEMBERS = 16


def user_wisps(user: StrandSet, n_cover: int, *, share: float, radius: float, seed: int) -> list[Wisp]:
    """One wisp along each user-sketched example (:mod:`hairfit.sketch`), together weighing ``share`` of the
    strands against ``n_cover`` cover strands of the fitted wisps: the hidden inside of a bundle the user drew
    through gets strands, whatever the captured skin of the bundle says. Each wisp's members lie at fixed
    offsets, uniform over a disc of ``radius`` mm about the example (parallel-transport frame)."""
    rng = np.random.default_rng([seed, 7])
    each = max(1, round(share / (1.0 - share) * max(n_cover, 1) / user.n_strands))
    out = []
    for i in range(user.n_strands):
        centre = user.strand(i).astype(np.float64)
        n = len(centre)
        u, v = _frames(centre)
        rad = radius * np.sqrt(rng.random(USER_WISP_MEMBERS))
        ang = rng.random(USER_WISP_MEMBERS) * 2 * np.pi
        members = (rad * np.cos(ang))[:, None, None] * u[None] + (rad * np.sin(ang))[:, None, None] * v[None]
        m = USER_WISP_MEMBERS
        out.append(Wisp(centre, np.ones(n, dtype=bool), each, -1, members.astype(np.float32), np.zeros(m, np.int64),
                        np.full(m, n - 1, np.int64), [np.empty((0, 3))] * m, [None] * m))
    return out


def synthesize(clusters: list[Cluster], examples: StrandSet, cover: StrandSet, scalp_points: np.ndarray, *,
               boundary: SignedDistance | None = None, body: SignedDistance | None = None,
               config: SynthesisConfig | None = None, own: PieceFits | None = None,
               parent: np.ndarray | None = None, user: StrandSet | None = None, user_share: float = 0.0,
               user_radius: float = 8.0) -> tuple[StrandSet, list[Wisp]]:
    """§6 end to end: wisps from every cluster, then dense output strands.

    ``cover`` must be the cover strands the cluster indices refer to; ``examples`` the examples in
    their simulation frame (the clusters carry the transforms). ``boundary`` keeps strands out of the
    head; ``body`` (default ``boundary``) is the head as the hair volume sees it (its walls, and the
    clearance of filled bundles), best the fitted head itself rather than an inset boundary. ``own`` (each
    cover strand's own best fit, :attr:`hairfit.fitting.FitResult.best`) gives the wisp members their own
    root sides and tails, joined where each member's captured segment ends if the fit runs along the
    captured hair there (:class:`OwnEndConfig`). ``parent`` (:attr:`hairfit.fitting.FitResult.parent`: the cover
    strand each of ``cover``'s pieces comes from) lets a member's own tail run on along the rest of its cover
    strand (``own_ends.along_cover``, :func:`continued_fits`). ``user`` (user-sketched examples, same frame) adds a
    wisp along each of them holding ``user_share`` of the output strands in all (:func:`user_wisps`).
    """
    cfg = config or SynthesisConfig()
    ex = examples.resample(spacing=cfg.spacing)
    scalp_tree = cKDTree(np.asarray(scalp_points, dtype=np.float64))
    cover_tree = cKDTree(cover.points.astype(np.float64)) if np.isfinite(cfg.tails.gap) else None
    cover_tangents = cover.tangents().astype(np.float64) if cover_tree is not None and cfg.tails.angle < 90.0 else None
    wisps: list[Wisp] = []
    continued = (continued_fits(own, cover, parent, ex, cfg.spacing)
                 if own is not None and parent is not None and cfg.own_ends.along_cover else None)
    seen: list[int] | None = None
    for ci, cl in enumerate(clusters):
        curve = ex.strand(cl.example).astype(np.float64) @ cl.rotation.T + cl.translation
        mine = None
        if continued is not None:
            mine = [continued[0][int(i)] for i in cl.strands]
            seen = [continued[1][int(i)] for i in cl.strands]
        elif own is not None:
            mine = [own.curve(int(i), ex) for i in cl.strands]
        wisps.extend(build_wisps(ci, curve, cover, cl.strands, cfg, scalp_tree=scalp_tree, cover_tree=cover_tree,
                                  cover_tangents=cover_tangents, own=mine, own_captured=seen))
    if user is not None and user.n_strands and user_share > 0 and wisps:
        wisps.extend(user_wisps(user.resample(spacing=cfg.spacing), sum(w.n_cover for w in wisps), share=user_share,
                                radius=user_radius, seed=cfg.seed))
    log.info("synthesis: %d clusters -> %d wisps -> %d strands", len(clusters), len(wisps), cfg.n_strands)
    body = body if body is not None else boundary
    volume = None
    if cfg.fill_bundles and wisps:
        volume = HairVolume.build(cover, head=body, voxel=cfg.fill.voxel, wall=cfg.fill.wall, ray=cfg.fill.ray,
                                  hits=cfg.fill.hits)
    return synthesize_strands(wisps, scalp_points, boundary=boundary, cfg=cfg, volume=volume, body=body), wisps
