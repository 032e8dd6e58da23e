"""What the captured hair explains: the test that keeps outliers from becoming hair (Hu et al. 2014's
robustness, read strictly).

A stereo cloud holds much that is not hair: floaters off background edges near the silhouette, stray
hairs, the orientation filters' response to skin, brows and clothing. Cover strands grow along all of it,
and a long example rooted on the scalp can be fitted to almost any of them. The method's own logic says
what a vote must be: an example **rooted on the scalp reaching the cover strand through captured hair**.
:class:`HairSupport` makes that testable from the cloud alone (nothing here knows how outliers are made):

* **Captured hair is a sheet.** The cameras see hair as the surface of a volume of many strands, so a
  cloud point of captured hair has neighbours spread in two directions; a lone curve in space (a floater,
  a stray hair) has them along one. A point is *sheet-like* when the second principal axis of its
  neighbourhood (``sheet_radius`` mm, at most ``sheet_neighbours`` points) holds at least ``min_sheet`` of
  the first's variance.
* **Hair explains a path that runs with it, at or beneath it.** Only the outer layer is captured; the
  hidden layers run under it, roughly parallel. A sample of a path (with tangent ``t``) is *explained* when
  within the radial column from it outward (``depth`` mm, from the head centre; ``angle_bin`` degrees
  wide) the sheet-like cloud points are at least ``min_points`` and their orientations agree with ``t``
  (mean ``cos²`` ≥ ``cos² angle``), or when it lies inside the head. Curls bound how well any one
  tangent can agree: over a column a curl's captured orientations turn around the curl, so neither the
  column's hair nor a curled path has one direction. The bar is therefore ``cos² angle`` times the best
  agreement the path's own curl allows: the larger of the column's own best (its orientation tensor's
  largest eigenvalue per point) and the path's coherence over the column's extent (the largest eigenvalue
  of its tangents' mean outer product within ``depth / 2`` mm of arc each side). A straight path (a floater,
  a stray hair, an example fitted to one) has coherence 1 and meets the full bar; only a curled path
  through curled hair has it lowered. Skin and clothing texture seen by
  the orientation filters makes sheets too, but a path from the scalp down the neck crosses their
  bands instead of running with them.
* **A fit** (an example under its transform, matched to cover samples) is explained when the example's
  path from its sample nearest the scalp to its first matched sample has no unexplained run longer than
  ``max_gap`` mm, and when its cover samples lie on sheet-like cloud (at least ``min_member_sheet`` of
  them within ``sheet_radius`` / 2 of a sheet-like point).

Frames: everything in the frame of the cloud given (the fitting's head-centred frame), mm; the radial
columns are about that frame's origin, the head centre.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from hairfit.errors import ParameterError
from hairfit.fitting import Cluster
from hairfit.strands import StrandSet
from hairfit.synthesis_config import SignedDistance

__all__ = ["HairSupport", "SupportConfig", "clip_unexplained", "explained_clusters", "fit_paths", "path_coherence",
           "sheetness"]

log = logging.getLogger(__name__)

#: Upper bound of the radial grid, mm from the head centre (a booth subject's hair ends within it).
MAX_RADIUS = 600.0
_COMPONENTS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


@dataclass(frozen=True)
class SupportConfig:
    """Settings of :class:`HairSupport` (mm, degrees).

    Attributes:
        enabled: test fits against the captured hair at all (off: every fit meeting Eq. 4 is a vote, as
            in the paper's text).
        sheet_radius / sheet_neighbours / min_sheet: the sheet test of a cloud point (module docstring).
        angle_bin / radial_bin: cells of the spherical grid about the head centre.
        depth: how far outward from a path sample captured hair may lie and still explain it (the hidden
            layers' depth beneath the captured one).
        angle: largest angle between a path and the captured hair explaining it.
        min_points: sheet-like points a column needs to explain anything.
        max_gap: longest unexplained run of a fit's path from the scalp to its cover strand.
        min_member_sheet: share of a fit's cover samples that must lie on sheet-like cloud.
    """

    enabled: bool = True
    sheet_radius: float = 8.0
    sheet_neighbours: int = 32
    min_sheet: float = 0.25
    angle_bin: float = 4.0
    radial_bin: float = 3.0
    depth: float = 40.0
    angle: float = 45.0
    min_points: int = 3
    max_gap: float = 30.0
    min_member_sheet: float = 0.5

    def __post_init__(self) -> None:
        for name in ("sheet_radius", "angle_bin", "radial_bin", "depth", "max_gap"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"support.{name} must be a positive number, got {v}")
        if not 0 < self.angle < 90:
            raise ParameterError(f"support.angle must be in (0, 90) degrees, got {self.angle}")
        if not 0 < self.angle_bin <= 45:
            raise ParameterError(f"support.angle_bin must be in (0, 45] degrees, got {self.angle_bin}")
        for name in ("min_sheet", "min_member_sheet"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ParameterError(f"support.{name} must be in [0, 1], got {v}")
        if int(self.sheet_neighbours) < 4 or int(self.min_points) < 1:
            raise ParameterError(f"support.sheet_neighbours must be >= 4 and support.min_points >= 1, got "
                                 f"{self.sheet_neighbours} and {self.min_points}")


def sheetness(points: np.ndarray, *, radius: float, neighbours: int, chunk: int = 50_000) -> np.ndarray:
    """``(N,)`` in [0, 1]: per point, the variance along the second principal axis of its neighbourhood
    (at most ``neighbours`` points within ``radius`` mm) over that along the first; 0 with fewer than 4
    neighbours."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(p))
    if len(p) < 4:
        return out
    tree = cKDTree(p)
    k = min(int(neighbours), len(p))
    for a in range(0, len(p), chunk):  # bounded memory: chunk x k x 3 floats at a time
        q = p[a : a + chunk]
        _, idx = tree.query(q, k=k, distance_upper_bound=radius)
        idx = idx.reshape(len(q), k)
        valid = idx < len(p)
        nb = p[np.where(valid, idx, 0)]
        n = valid.sum(axis=1)
        mean = (nb * valid[..., None]).sum(axis=1) / np.maximum(n, 1)[:, None]
        dev = (nb - mean[:, None]) * valid[..., None]
        ev = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", dev, dev))
        out[a : a + chunk] = np.where(n >= 4, ev[:, 1] / np.maximum(ev[:, 2], 1e-12), 0.0)
    return out


@dataclass(frozen=True, eq=False)
class HairSupport:
    """The captured hair's sheet-like points and their orientation columns (see the module docstring).

    Attributes:
        config: the settings it was built with.
        body: the head (signed distance < 0 inside), whose inside explains any path.
        sheet_points: ``(K, 3)`` the sheet-like cloud points.
        count / tensor: ``(A, E, R)`` and ``(6, A, E, R)``: per spherical cell (azimuth, elevation, radius),
            the sheet-like points in its outward column and the sum of their orientation tensors
            (xx, yy, zz, xy, xz, yz).
    """

    config: SupportConfig
    body: SignedDistance | None
    sheet_points: np.ndarray
    count: np.ndarray
    tensor: np.ndarray

    @classmethod
    def build(cls, points: np.ndarray, orientations: np.ndarray, *, body: SignedDistance | None = None,
              config: SupportConfig | None = None) -> HairSupport:
        """From a cloud ``points (N, 3)`` mm with unit ``orientations (N, 3)``, in the head-centred frame."""
        cfg = config or SupportConfig()
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        o = np.asarray(orientations, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0 or o.shape != p.shape:
            raise ParameterError(f"hair support needs a non-empty cloud with one orientation per point, got "
                                 f"{len(p)} points and orientations of shape {o.shape}")
        sheet = sheetness(p, radius=cfg.sheet_radius, neighbours=cfg.sheet_neighbours) >= cfg.min_sheet
        sp, so = p[sheet], o[sheet]
        shape = _grid_shape(cfg)
        cells = np.ravel_multi_index(_cells(sp, cfg, shape), shape)
        n_cells = int(np.prod(shape))
        grids: list[np.ndarray] = [np.bincount(cells, minlength=n_cells).astype(np.float64)]
        grids += [np.bincount(cells, weights=so[:, a] * so[:, b], minlength=n_cells).astype(np.float64)
                  for a, b in _COMPONENTS]
        k = max(round(cfg.depth / cfg.radial_bin), 0) + 1
        columns = []
        for g in grids:  # 3 x 3 angular neighbourhood, then the outward column sum over k radial cells
            g = ndimage.uniform_filter(g.reshape(shape), size=(3, 3, 1), mode=("wrap", "nearest", "constant")) * 9.0
            c = np.concatenate([np.zeros((*shape[:2], 1)), np.cumsum(g, axis=2)], axis=2)
            j = np.arange(shape[2])
            columns.append((c[:, :, np.minimum(j + k, shape[2])] - c[:, :, j]).astype(np.float32))
        log.info("hair support: %d of %d cloud points sheet-like", int(sheet.sum()), len(p))
        return cls(cfg, body, np.ascontiguousarray(sp), columns[0], np.stack(columns[1:]))

    def explained(self, points: np.ndarray, tangents: np.ndarray, coherence: np.ndarray | None = None) -> np.ndarray:
        """``(N,)`` bool: whether each path sample ``points (N, 3)`` with unit ``tangents (N, 3)`` is explained.

        ``coherence (N,)`` in [1/3, 1]: the path's own tangent coherence about each sample
        (:func:`path_coherence`; None: 1, a straight path), which lowers the bar in curled hair (module
        docstring)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(tangents, dtype=np.float64).reshape(-1, 3)
        cfg = self.config
        idx = _cells(p, cfg, self.count.shape)
        n = self.count[idx].astype(np.float64)
        s = self.tensor[(slice(None), *idx)].astype(np.float64)
        q = (t[:, 0] ** 2 * s[0] + t[:, 1] ** 2 * s[1] + t[:, 2] ** 2 * s[2]
             + 2.0 * (t[:, 0] * t[:, 1] * s[3] + t[:, 0] * t[:, 2] * s[4] + t[:, 1] * t[:, 2] * s[5]))
        best = n
        if coherence is not None and len(p):
            tensor = np.empty((len(p), 3, 3))
            for k, (a, b) in enumerate(_COMPONENTS):
                tensor[:, a, b] = tensor[:, b, a] = s[k]
            column_best = np.linalg.eigvalsh(tensor)[:, 2]
            best = np.minimum(n, np.maximum(column_best, np.asarray(coherence, dtype=np.float64).reshape(-1) * n))
        ok = (n >= cfg.min_points) & (q >= np.cos(np.radians(cfg.angle)) ** 2 * np.maximum(best, 1e-12))
        if self.body is not None:
            ok |= self.body.signed_distance(p)[0] < 0.0
        return ok

    def on_sheet(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: whether each point lies within ``sheet_radius / 2`` of a sheet-like cloud point."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(self.sheet_points) == 0:
            return np.zeros(len(p), dtype=bool)
        d, _ = cKDTree(self.sheet_points).query(p, distance_upper_bound=0.5 * self.config.sheet_radius)
        return np.isfinite(d)

    def path_gaps(self, paths: StrandSet) -> np.ndarray:
        """``(S,)`` mm: each path's longest run of unexplained samples (by arc length)."""
        if paths.n_strands == 0:
            return np.zeros(0)
        t = paths.tangents().astype(np.float64)
        ok = self.explained(paths.points, t, path_coherence(paths, t, half_window=0.5 * self.config.depth))
        run = _runs(ok, paths)
        out = np.zeros(paths.n_strands)
        np.maximum.at(out, paths.strand_index, run)
        return out


def path_coherence(paths: StrandSet, tangents: np.ndarray, *, half_window: float) -> np.ndarray:
    """``(P,)`` in [1/3, 1]: at each sample of ``paths``, the largest eigenvalue of the mean outer product
    of the unit ``tangents (P, 3)`` of the samples of its own strand within ``half_window`` mm of arc length
    (1 on a straight stretch, about 1/2 around a flat curl, 1/3 for tangents in every direction)."""
    n = paths.n_points
    if n == 0:
        return np.zeros(0)
    t = np.asarray(tangents, dtype=np.float64).reshape(-1, 3)
    sid = paths.strand_index
    # one increasing arc-length axis over all strands: each strand starts far past the previous one's end
    s = paths.arclength().astype(np.float64)
    span = float(s.max()) + 2.0 * half_window + 1.0
    axis = s + sid * span
    lo = np.searchsorted(axis, axis - half_window, side="left")
    hi = np.searchsorted(axis, axis + half_window, side="right")
    outer = np.concatenate([np.zeros((1, 6)), np.cumsum(np.stack([t[:, a] * t[:, b] for a, b in _COMPONENTS], axis=1),
                                                         axis=0)])
    window = (outer[hi] - outer[lo]) / np.maximum(hi - lo, 1)[:, None]
    tensor = np.empty((n, 3, 3))
    for k, (a, b) in enumerate(_COMPONENTS):
        tensor[:, a, b] = tensor[:, b, a] = window[:, k]
    return np.clip(np.linalg.eigvalsh(tensor)[:, 2], 1.0 / 3.0, 1.0)


def _grid_shape(cfg: SupportConfig) -> tuple[int, int, int]:
    return (max(round(360.0 / cfg.angle_bin), 1), max(round(180.0 / cfg.angle_bin), 1),
            int(np.ceil(MAX_RADIUS / cfg.radial_bin)))


def _cells(p: np.ndarray, cfg: SupportConfig, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spherical cell (azimuth about +y from +z, elevation, radius) of each point, clipped to the grid."""
    r = np.linalg.norm(p, axis=1)
    az = np.arctan2(p[:, 0], p[:, 2])
    el = np.arcsin(np.clip(p[:, 1] / np.maximum(r, 1e-9), -1.0, 1.0))
    ia = np.floor((az + np.pi) / (2.0 * np.pi) * shape[0]).astype(np.int64) % shape[0]
    ie = np.clip(np.floor((el + 0.5 * np.pi) / np.pi * shape[1]).astype(np.int64), 0, shape[1] - 1)
    ir = np.clip(np.floor(r / cfg.radial_bin).astype(np.int64), 0, shape[2] - 1)
    return ia, ie, ir


def fit_paths(clusters: list[Cluster], examples: StrandSet, pieces: StrandSet, *, body: SignedDistance | None,
              spacing: float = 2.0) -> StrandSet:
    """Per cluster, its example's path (under its transform, resampled at ``spacing`` mm) from the sample
    nearest the scalp (``body``; the first sample without one) to the first sample matched by a cover
    sample of its members (``pieces`` indexed by ``Cluster.strands``); a path of one sample where the
    cover strand starts at the scalp sample."""
    ex = examples.resample(spacing=spacing)
    paths: list[np.ndarray] = []
    for cl in clusters:  # one small array per cluster (thousands)
        curve = ex.strand(cl.example).astype(np.float64) @ cl.rotation.T + cl.translation
        members = np.concatenate([pieces.strand(int(s)) for s in cl.strands]).astype(np.float64)
        d2 = ((members[:, None, :] - curve[None, :, :]) ** 2).sum(axis=2)
        first = int(d2.argmin(axis=1).min())
        head = curve[: first + 1]
        start = int(np.argmin(body.signed_distance(head)[0])) if body is not None else 0
        paths.append(head[start:])
    if not paths:
        return StrandSet.from_counts(np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
    return StrandSet.from_counts(np.concatenate(paths), np.array([len(p) for p in paths], dtype=np.int64))


def explained_clusters(clusters: list[Cluster], examples: StrandSet, pieces: StrandSet,
                       support: HairSupport) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(keep (C,) bool, gap (C,) mm, sheet share (C,))``: which clusters the captured hair explains
    (module docstring): the longest unexplained run of each cluster's path from the scalp, and the share
    of its members' cover samples on sheet-like cloud."""
    cfg = support.config
    n = len(clusters)
    if n == 0:
        return np.zeros(0, dtype=bool), np.zeros(0), np.zeros(0)
    gap = support.path_gaps(fit_paths(clusters, examples, pieces, body=support.body))
    on = support.on_sheet(pieces.points).astype(np.float64)
    piece_share = np.bincount(pieces.strand_index, weights=on, minlength=pieces.n_strands) / np.maximum(pieces.counts, 1)
    counts = pieces.counts.astype(np.float64)
    share = np.array([float((piece_share[c.strands] * counts[c.strands]).sum() / max(counts[c.strands].sum(), 1.0))
                      for c in clusters])
    keep = (gap <= cfg.max_gap) & (share >= cfg.min_member_sheet)
    return keep, gap, share


def _runs(ok: np.ndarray, paths: StrandSet) -> np.ndarray:
    """``(P,)`` mm: at each sample, the arc length of the run of unexplained samples ending there (0 where
    explained); a run restarts at every path's first sample."""
    pts = paths.points.astype(np.float64)
    seg = np.zeros(len(pts))
    same = paths.strand_index[1:] == paths.strand_index[:-1]
    seg[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) * same
    w = np.where(ok, 0.0, seg)
    c = np.cumsum(w)
    reset = ok.copy()
    reset[paths.offsets[:-1]] = True
    return c - np.maximum.accumulate(np.where(reset, c, -np.inf))


def clip_unexplained(strands: StrandSet, support: HairSupport, *, min_length: float = 10.0) -> tuple[StrandSet, float]:
    """``strands`` each cut where, walking from its root, it first runs more than ``max_gap`` mm where no
    captured hair explains it (cut at the start of that run, but never shorter than ``min_length`` mm or
    than it was, so every strand stays). Returns the strands and the share of their length removed."""
    if strands.n_strands == 0:
        return strands, 0.0
    pts = strands.points.astype(np.float64)
    t = strands.tangents().astype(np.float64)
    ok = support.explained(pts, t, path_coherence(strands, t, half_window=0.5 * support.config.depth))
    run = _runs(ok, strands)
    sid = strands.strand_index
    pos = np.arange(strands.n_points) - strands.offsets[sid]
    over = run > support.config.max_gap
    # per strand, the first sample past the allowed gap
    first_over = np.full(strands.n_strands, np.iinfo(np.int64).max)
    np.minimum.at(first_over, sid[over], pos[over])
    keep_n = strands.counts.copy()
    idx = np.flatnonzero(over)
    idx = idx[pos[idx] == first_over[sid[idx]]]
    if idx.size:
        # the run's start: the last explained sample (or the root) before the first sample over the gap
        marks = np.where(ok | (pos == 0), np.arange(strands.n_points), -1)
        keep_n[sid[idx]] = np.maximum.accumulate(marks)[idx] - strands.offsets[sid[idx]] + 1
    s = strands.arclength()
    long_enough = (s >= min_length) | (pos == strands.counts[sid] - 1)
    # per strand, the first sample at least min_length from its root (its last one on a shorter strand)
    need = np.full(strands.n_strands, np.iinfo(np.int64).max)
    np.minimum.at(need, sid[long_enough], pos[long_enough])
    keep_n = np.maximum(keep_n, need + 1)
    mask = pos < keep_n[sid]
    out = StrandSet.from_counts(pts[mask], keep_n)
    total = float(strands.lengths().sum())
    removed = 1.0 - float(out.lengths().sum()) / total if total > 0 else 0.0
    return out, removed
