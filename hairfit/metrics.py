"""Accuracy metrics of a reconstructed hairstyle against ground truth.

Strand-level precision / recall / F1 as the strand-reconstruction literature computes them: both sets
are resampled at ``spacing`` (~1 mm) and every sample carries its unit tangent. A sample of one set is
*matched* when a sample of the other set lies within ``d`` mm and their tangents differ by at most ``a``
degrees, sign-free (a line has no direction). Precision is the matched share of result samples, recall
the matched share of truth samples, F1 their harmonic mean. Reported at (2 mm, 20°), (3 mm, 30°) and
(4 mm, 40°).

How "a sample within d" is searched: for each query sample the ``k`` nearest samples of the other set
(``k = 12`` by default, KD-tree, up to the largest ``d``) are examined and the sample is matched if any
of them passes both tests. Among k nearest samples at 1 mm spacing, dense hair always has a near
parallel neighbour when one exists; the estimate can only err low (a parallel sample beyond the
12th-nearest is missed), never high. For very large sets the query side is a seeded random subset of
at most ``max_queries`` samples (the KD-tree always holds the whole other set): at the default of
300,000 the standard error of each share is below 0.001; the report says when it subsampled.

Also: point-cloud accuracy (result → truth distances) and completeness (truth → result), median and
90th percentile in mm; the strand-length histogram distance (1-D earth mover's distance between the
length distributions, mm, and the L1 distance of their normalized 10 mm histograms); the share of
result strands whose root lies within 5 mm of a given scalp surface; the **flyaway share**; and the
**curvature spectrum** of both sets.

The curvature spectrum says whether the result keeps the hair's waviness, wave by wave length. Both sets
are cut into windows of ``spectrum_window`` samples (64 mm at 1 mm), seeded at most ``spectrum_windows``
of them; each window's unit tangents ``t(s)`` are tapered (Hann) and Fourier transformed, and the power of
``dt/ds`` (the curvature vector) at spatial frequency ``f`` is ``(2πf)² |T(f)|²``, averaged over the windows.
It is reported per octave of wave length, 4–8, 8–16, 16–32 and 32–64 mm, as the result's power over the
truth's (``curvature_power_ratio@16-32mm``; 1: the same waviness, below 1: smoother, above: kinkier).

The flyaway share is the share of the result's strand length lying more than ``flyaway_mm`` (10 mm)
outside the truth's hair volume. The volume is the union of ``flyaway_mm`` balls around the truth's
samples (at ``spacing``): a result sample is outside when its nearest truth sample is farther than
``flyaway_mm``. Dense hair has strands a few mm apart, so the balls merge into the hair's solid shape
and nothing inside the hair counts, while a wisp sticking out of it counts from where it leaves by more
than ``flyaway_mm``. Each result sample stands for half of each polyline segment next to it, so the
share is of length, exact up to one segment at each crossing. It is computed over every result sample
(one nearest-neighbour query each, no subsampling).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import wasserstein_distance

from hairfit.errors import ParameterError
from hairfit.mesh import TriangleMesh, surface_distance
from hairfit.strands import StrandSet

__all__ = ["DEFAULT_THRESHOLDS", "SPECTRUM_BANDS", "EvalConfig", "curvature_spectrum", "evaluate", "evaluate_flagged",
           "flyaway_share", "format_report", "match_fraction"]

log = logging.getLogger(__name__)

#: (distance mm, angle degrees) pairs reported by default.
DEFAULT_THRESHOLDS: tuple[tuple[float, float], ...] = ((2.0, 20.0), (3.0, 30.0), (4.0, 40.0))

#: Wave-length octaves (mm) of the curvature spectrum's report.
SPECTRUM_BANDS: tuple[tuple[float, float], ...] = ((4.0, 8.0), (8.0, 16.0), (16.0, 32.0), (32.0, 64.0))


@dataclass(frozen=True)
class EvalConfig:
    """Options of :func:`evaluate`.

    Attributes:
        spacing: resampling step for both sets, mm.
        thresholds: (distance mm, angle degrees) pairs.
        neighbours: samples of the other set examined per query sample.
        max_queries: at most this many query samples per direction (seeded subset beyond).
        root_tolerance: a root "lies on the scalp" within this many mm.
        seed: seed of the query subset.
        workers: threads for KD-tree queries (-1: all cores).
        histogram_bin: bin width of the strand-length histograms, mm.
        flyaway_mm: a result sample farther than this from every truth sample is outside the hair, mm.
        spectrum_window: samples per window of the curvature spectrum (at ``spacing``; >= 16).
        spectrum_windows: at most this many windows per set (a seeded subset beyond).
    """

    spacing: float = 1.0
    thresholds: tuple[tuple[float, float], ...] = DEFAULT_THRESHOLDS
    neighbours: int = 12
    max_queries: int = 300_000
    root_tolerance: float = 5.0
    seed: int = 0
    workers: int = -1
    histogram_bin: float = 10.0
    flyaway_mm: float = 10.0
    spectrum_window: int = 64
    spectrum_windows: int = 20_000

    def __post_init__(self) -> None:
        if not (self.spacing > 0 and np.isfinite(self.spacing)):
            raise ParameterError(f"spacing must be a positive number of mm, got {self.spacing}")
        if not self.thresholds or any(not (d > 0 and 0 < a <= 90) for d, a in self.thresholds):
            raise ParameterError("thresholds need distances > 0 mm and angles in (0, 90] degrees")
        if self.neighbours < 1 or self.max_queries < 1:
            raise ParameterError("neighbours and max_queries must be >= 1")
        if not (self.flyaway_mm > 0 and np.isfinite(self.flyaway_mm)):
            raise ParameterError(f"flyaway_mm must be a positive number of mm, got {self.flyaway_mm}")
        if int(self.spectrum_window) < 16 or int(self.spectrum_windows) < 1:
            raise ParameterError(f"spectrum_window must be >= 16 samples and spectrum_windows >= 1, got "
                                 f"{self.spectrum_window} and {self.spectrum_windows}")


@dataclass
class _Samples:
    points: np.ndarray  # (M, 3) float64
    tangents: np.ndarray  # (M, 3) float64 unit (zero for bare roots)
    tree: cKDTree = field(repr=False)
    dense: StrandSet = field(repr=False)  # the resampled strands the rows come from


def _samples(strands: StrandSet, spacing: float) -> _Samples:
    multi = strands.select(strands.counts >= 2)
    dense = multi.resample(spacing=spacing) if multi.n_strands else multi
    pts = dense.points.astype(np.float64)
    return _Samples(pts, dense.tangents().astype(np.float64), cKDTree(pts, balanced_tree=False, compact_nodes=False), dense)


def _outside(query: _Samples, ref: _Samples, distance_mm: float, workers: int) -> np.ndarray:
    """``(M,)`` bool: ``query`` samples with no ``ref`` sample within ``distance_mm``."""
    if len(query.points) == 0:
        return np.zeros(0, bool)
    if len(ref.points) == 0:
        return np.ones(len(query.points), bool)
    bound = distance_mm * (1.0 + 1e-9) + 1e-9  # the query's bound is exclusive; test "farther than" below
    d = ref.tree.query(query.points, k=1, distance_upper_bound=bound, workers=workers)[0]
    return np.asarray(d > distance_mm)


def flyaway_share(dense: StrandSet, outside: np.ndarray) -> float:
    """Length share of polylines ``dense`` carried by the samples flagged ``outside`` ``(M,)``.

    Each sample carries half of each segment next to it on its strand; 0 for an empty set.
    """
    if outside.shape != (dense.n_points,):
        raise ParameterError(f"need one flag per sample ({dense.n_points}), got shape {outside.shape}")
    if dense.n_points < 2:
        return 0.0
    pts = dense.points.astype(np.float64)
    same = dense.strand_index[1:] == dense.strand_index[:-1]
    half = 0.5 * np.linalg.norm(np.diff(pts, axis=0), axis=1) * same
    w = np.zeros(dense.n_points)
    w[:-1] += half
    w[1:] += half
    total = w.sum()
    return float(w[outside].sum() / total) if total > 0 else 0.0


def curvature_spectrum(dense: StrandSet, *, spacing: float, window: int = 64, max_windows: int = 20_000,
                       rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean curvature power spectrum of polylines ``dense`` resampled at ``spacing`` mm.

    Returns ``(frequencies (window // 2 + 1,) 1/mm, power (same,) mm⁻² per bin, windows used)``: each strand
    is cut into whole windows of ``window`` samples from its root (the rest of its tip is left out), at most
    ``max_windows`` of all windows are kept (seeded by ``rng``), and the power of the curvature vector
    ``dt/ds`` is ``(2πf)²`` times that of the Hann-tapered unit tangents. All zeros when no strand holds a
    whole window.
    """
    freqs = np.fft.rfftfreq(window, d=spacing)
    per = dense.counts // window
    if not per.sum():
        return freqs, np.zeros_like(freqs), 0
    strand = np.repeat(np.arange(dense.n_strands), per)
    k = np.arange(strand.size) - np.repeat(np.cumsum(per) - per, per)
    starts = dense.offsets[:-1][strand] + k * window
    if starts.size > max_windows:
        starts = np.sort((rng or np.random.default_rng(0)).choice(starts, size=max_windows, replace=False))
    t = dense.tangents()[starts[:, None] + np.arange(window)].astype(np.float64)  # (W, window, 3)
    taper = np.hanning(window)[None, :, None]
    spec = np.fft.rfft((t - t.mean(axis=1, keepdims=True)) * taper, axis=1)
    power = (np.abs(spec) ** 2).sum(axis=2).mean(axis=0) * (2 * np.pi * freqs) ** 2
    return freqs, power / (taper**2).sum(), int(starts.size)


def _band_powers(freqs: np.ndarray, power: np.ndarray) -> np.ndarray:
    """Summed power of each :data:`SPECTRUM_BANDS` octave (wave length ``1 / f`` in ``[lo, hi)`` mm)."""
    with np.errstate(divide="ignore"):
        wave = np.where(freqs > 0, 1.0 / np.maximum(freqs, 1e-300), np.inf)
    return np.array([power[(wave >= lo) & (wave < hi)].sum() for lo, hi in SPECTRUM_BANDS])


def match_fraction(query: _Samples, ref: _Samples, thresholds: tuple[tuple[float, float], ...], *, neighbours: int,
                   max_queries: int, rng: np.random.Generator, workers: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Share of ``query`` samples matched in ``ref`` per threshold, the nearest distances, and the query count used."""
    m = len(query.points)
    if m == 0 or len(ref.points) == 0:
        return np.zeros(len(thresholds)), np.full(m, np.inf), m
    idx = np.sort(rng.choice(m, size=max_queries, replace=False)) if m > max_queries else np.arange(m)
    k = min(neighbours, len(ref.points))
    dist, nb = ref.tree.query(query.points[idx], k=k, workers=workers)
    dist = dist.reshape(len(idx), k)
    nb = nb.reshape(len(idx), k)
    cos = np.abs(np.einsum("qj,qkj->qk", query.tangents[idx], ref.tangents[nb]))
    fractions = np.empty(len(thresholds))
    for i, (d, a) in enumerate(thresholds):
        ok = (dist <= d) & (cos >= np.cos(np.radians(a)) - 1e-9)
        fractions[i] = ok.any(axis=1).mean()
    return fractions, dist[:, 0], len(idx)


def _key(d: float, a: float) -> str:
    return f"{d:g}mm/{a:g}deg"


def evaluate(result: StrandSet, truth: StrandSet, *, scalp: TriangleMesh | None = None,
             config: EvalConfig | None = None) -> dict[str, float | int | str]:
    """Compare ``result`` with ``truth``; returns a flat dict (keys like ``"f1@3mm/30deg"``)."""
    return evaluate_flagged(result, truth, scalp=scalp, config=config)[0]


def evaluate_flagged(result: StrandSet, truth: StrandSet, *, scalp: TriangleMesh | None = None,
                     config: EvalConfig | None = None) -> tuple[dict[str, float | int | str], StrandSet, np.ndarray]:
    """:func:`evaluate`'s figures, plus ``result`` resampled at ``config.spacing`` and, per sample, whether it lies
    outside the truth's hair volume (farther than ``config.flyaway_mm`` from every truth sample): what the
    ``flyaway_share`` was computed from, for a picture of it (:func:`hairfit.drawing.draw_flagged`)."""
    cfg = config or EvalConfig()
    rng = np.random.default_rng(cfg.seed)
    res = _samples(result, cfg.spacing)
    tru = _samples(truth, cfg.spacing)
    prec, d_res, n_rq = match_fraction(res, tru, cfg.thresholds, neighbours=cfg.neighbours,
                                       max_queries=cfg.max_queries, rng=rng, workers=cfg.workers)
    rec, d_tru, n_tq = match_fraction(tru, res, cfg.thresholds, neighbours=cfg.neighbours,
                                      max_queries=cfg.max_queries, rng=rng, workers=cfg.workers)
    out: dict[str, float | int | str] = {
        "result_strands": result.n_strands, "truth_strands": truth.n_strands,
        "result_samples": len(res.points), "truth_samples": len(tru.points),
        "result_samples_queried": n_rq, "truth_samples_queried": n_tq,
        "spacing_mm": cfg.spacing,
    }  # fmt: skip
    for (d, a), p, r in zip(cfg.thresholds, prec, rec, strict=True):
        f1 = 0.0 if p + r == 0 else 2 * p * r / (p + r)
        out[f"precision@{_key(d, a)}"] = float(p)
        out[f"recall@{_key(d, a)}"] = float(r)
        out[f"f1@{_key(d, a)}"] = float(f1)
    for name, dist in (("accuracy", d_res), ("completeness", d_tru)):
        finite = dist[np.isfinite(dist)]
        out[f"{name}_median_mm"] = float(np.median(finite)) if finite.size else float("inf")
        out[f"{name}_p90_mm"] = float(np.percentile(finite, 90)) if finite.size else float("inf")
    lr, lt = result.lengths(), truth.lengths()
    out["length_mean_result_mm"] = float(lr.mean()) if lr.size else 0.0
    out["length_mean_truth_mm"] = float(lt.mean()) if lt.size else 0.0
    if lr.size and lt.size:
        out["length_emd_mm"] = float(wasserstein_distance(lr, lt))
        top = max(lr.max(), lt.max()) + cfg.histogram_bin
        bins = np.arange(0.0, top + cfg.histogram_bin, cfg.histogram_bin)
        hr = np.histogram(lr, bins)[0] / lr.size
        ht = np.histogram(lt, bins)[0] / lt.size
        out["length_hist_l1"] = float(np.abs(hr - ht).sum())
    out["flyaway_mm"] = cfg.flyaway_mm
    outside = _outside(res, tru, cfg.flyaway_mm, cfg.workers)
    out["flyaway_share"] = flyaway_share(res.dense, outside)
    bands = []
    for dense in (res.dense, tru.dense):
        freqs, power, _ = curvature_spectrum(dense, spacing=cfg.spacing, window=int(cfg.spectrum_window),
                                             max_windows=int(cfg.spectrum_windows), rng=rng)
        bands.append(_band_powers(freqs, power))
    for (lo, hi), pr, pt in zip(SPECTRUM_BANDS, bands[0], bands[1], strict=True):
        if 2 * cfg.spacing <= lo and hi <= cfg.spectrum_window * cfg.spacing and pt > 0:
            out[f"curvature_power_ratio@{lo:g}-{hi:g}mm"] = float(pr / pt)
    if scalp is not None and result.n_strands:
        root_d = surface_distance(scalp, result.roots)
        out[f"roots_on_scalp@{cfg.root_tolerance:g}mm"] = float((root_d <= cfg.root_tolerance).mean())
        out["root_scalp_distance_median_mm"] = float(np.median(root_d))
    return out, res.dense, outside


def format_report(metrics: dict[str, float | int | str]) -> str:
    """A readable table of :func:`evaluate`'s output."""
    lines = [f"result {metrics['result_strands']} strands ({metrics['result_samples']} samples) vs "
             f"truth {metrics['truth_strands']} strands ({metrics['truth_samples']} samples), "
             f"resampled at {metrics['spacing_mm']} mm"]
    subsampled = (metrics["result_samples_queried"], metrics["truth_samples_queried"]) != (
        metrics["result_samples"], metrics["truth_samples"])
    if subsampled:
        lines.append(f"(estimated from {metrics['result_samples_queried']} / {metrics['truth_samples_queried']} query samples)")
    keys = [k[len("f1@"):] for k in metrics if k.startswith("f1@")]
    lines.append(f"{'threshold':>14} {'precision':>10} {'recall':>10} {'F1':>10}")
    for k in keys:
        lines.append(f"{k:>14} {metrics['precision@' + k]:10.4f} {metrics['recall@' + k]:10.4f} {metrics['f1@' + k]:10.4f}")
    lines.append(f"accuracy      median {metrics['accuracy_median_mm']:.3f} mm   p90 {metrics['accuracy_p90_mm']:.3f} mm")
    lines.append(f"completeness  median {metrics['completeness_median_mm']:.3f} mm   p90 {metrics['completeness_p90_mm']:.3f} mm")
    if "length_emd_mm" in metrics:
        lines.append(f"strand length mean {metrics['length_mean_result_mm']:.1f} mm "
                     f"(truth {metrics['length_mean_truth_mm']:.1f}); "
                     f"EMD {metrics['length_emd_mm']:.2f} mm; histogram L1 {metrics['length_hist_l1']:.3f}")
    if "flyaway_share" in metrics:
        lines.append(f"flyaway: {100 * float(metrics['flyaway_share']):.2f} % of the result's length lies more than "
                     f"{metrics['flyaway_mm']:g} mm outside the truth's hair")
    ratios = {k.split("@")[1]: float(v) for k, v in metrics.items() if k.startswith("curvature_power_ratio@")}
    if ratios:
        lines.append("curvature power, result / truth, by wave length: "
                     + ", ".join(f"{band} {r:.2f}" for band, r in ratios.items()) + " (1: the truth's waviness)")
    for k, v in metrics.items():
        if k.startswith("roots_on_scalp@"):
            lines.append(f"roots on scalp within {k.split('@')[1]}: {100 * float(v):.1f} % "
                         f"(median distance {metrics['root_scalp_distance_median_mm']:.2f} mm)")
    return "\n".join(lines)
