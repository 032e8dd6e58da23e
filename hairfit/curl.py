"""How curly the cover strands are, and example databases for hair curlier than the paper's grid.

The paper's 18 databases (§4) span natural curvatures ``κ1⁰`` of 0.01–0.06 /mm with no natural twist:
planar curls of 17 mm radius and wider, which gravity stretches into waves. Tight ringlets (helices of
5–10 mm radius) lie outside that range: fitted against the grid, every example is smoother than the
hair, and the parts of the output that follow an example (roots, tails, hidden hair) cut straight
through the curls (measurements: ``benchmarks/RESULTS.md``).

The paper names inferring simulation parameters from the cover strands as future work (§8). This module
handles the case the grid cannot represent: it estimates the cover strands' curvature and torsion at a
scale of several millimetres (well above the cloud's noise, well below a ringlet's turn) and, when the
curvature is beyond what the grid's examples show, proposes helical databases (natural curvature and
natural twist of the estimate's order and handedness). Database selection (§5) then ranks them with the
grid; nothing else changes.

Estimator, per sample of the strands resampled at 1 mm: with chords ``a = p(s) − p(s−h)``,
``b = p(s+h) − p(s)``, ``c = p(s+2h) − p(s+h)``, the curvature is the turning angle between ``a`` and
``b`` over the mean chord length, the torsion the signed angle between the binormals ``a × b`` and
``b × c`` over ``|b|`` (positive for a right-handed helix, the sense a positive natural twist ``τ⁰``
gives the Super-Helix model). The medians are reported; the handedness is the share of samples with
positive torsion (0.5: no preferred sense, as for straight or wavy hair).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from hairfit.errors import ParameterError
from hairfit.examples import DatabaseParams
from hairfit.strands import StrandSet

__all__ = ["CurlConfig", "CurlEstimate", "curl_databases", "estimate_curl"]

log = logging.getLogger(__name__)

#: The Super-Helix parameter limits of :class:`~hairfit.examples.DatabaseParams`.
_MAX_CURVATURE = 0.2
_MAX_TWIST = 0.1


@dataclass(frozen=True)
class CurlConfig:
    """Options of :func:`estimate_curl` and :func:`curl_databases`.

    Attributes:
        scale: chord length ``h`` of the estimator, mm: long enough that the cloud's noise does not read as
            curl on straight hair, short enough for a ringlet's turns.
        threshold: curvature (1/mm, the median at ``scale``) from which helical databases are proposed:
            above the grid's largest natural curvature (0.06), between wavy and curly hair.
        min_samples: fewer estimator samples than this (short or few cover strands) propose nothing.
        curvature_factors / twist_factors: the proposed databases' natural curvature and twist, as
            multiples of the estimate (gravity stretches a simulated ringlet, so the natural values lie
            at or above the observed ones); every combination is proposed.
        handedness_margin: a handedness within this of 0.5 counts as undecided: tight planar curls (or a
            mix of senses), for which databases of natural curvature without twist are proposed.
    """

    scale: float = 8.0
    threshold: float = 0.07
    min_samples: int = 200
    curvature_factors: tuple[float, ...] = (1.0, 1.25)
    twist_factors: tuple[float, ...] = (0.6, 1.0)
    handedness_margin: float = 0.15

    def __post_init__(self) -> None:
        if not (np.isfinite(self.scale) and self.scale >= 2.0):
            raise ParameterError(f"curl scale must be at least 2 mm, got {self.scale}")
        if not (np.isfinite(self.threshold) and self.threshold > 0):
            raise ParameterError(f"curl threshold must be a positive curvature (1/mm), got {self.threshold}")
        if not self.curvature_factors or not self.twist_factors:
            raise ParameterError("curl databases need at least one curvature factor and one twist factor")
        for f in (*self.curvature_factors, *self.twist_factors):
            if not (np.isfinite(f) and f > 0):
                raise ParameterError(f"curl database factors must be positive numbers, got {f}")
        if not 0.0 <= self.handedness_margin < 0.5:
            raise ParameterError(f"handedness margin must be in [0, 0.5), got {self.handedness_margin}")


@dataclass(frozen=True)
class CurlEstimate:
    """Median curvature and signed torsion (1/mm) of strands at the estimator's scale, the share of
    samples turning right-handed, and how many samples the medians are over."""

    curvature: float
    torsion: float
    handedness: float
    samples: int
    scale: float

    def to_dict(self) -> dict[str, float | int]:
        return {"curvature_per_mm": round(self.curvature, 4), "torsion_per_mm": round(self.torsion, 4),
                "handedness": round(self.handedness, 3), "samples": self.samples, "scale_mm": self.scale}


def estimate_curl(strands: StrandSet, config: CurlConfig | None = None) -> CurlEstimate:
    """Curvature and torsion of ``strands`` (mm) at ``config.scale``; see the module docstring."""
    cfg = config or CurlConfig()
    h = round(cfg.scale)
    if strands.n_strands == 0:
        return CurlEstimate(0.0, 0.0, 0.5, 0, float(h))
    dense = strands.resample(spacing=1.0)
    p = dense.points.astype(np.float64)
    j = dense.window_indices(h, 2 * h)
    if j.size == 0:
        return CurlEstimate(0.0, 0.0, 0.5, 0, float(h))
    a, b, c = p[j] - p[j - h], p[j + h] - p[j], p[j + 2 * h] - p[j + h]
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    cos_ab = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-12)
    curvature = np.arccos(np.clip(cos_ab, -1.0, 1.0)) / np.maximum(0.5 * (na + nb), 1e-12)
    b1, b2 = np.cross(a, b), np.cross(b, c)
    n1, n2 = np.linalg.norm(b1, axis=1), np.linalg.norm(b2, axis=1)
    bent = (n1 > 1e-9 * na * nb) & (n2 > 1e-9)
    cos_bb = np.einsum("ij,ij->i", b1[bent], b2[bent]) / (n1[bent] * n2[bent])
    sign = np.sign(np.einsum("ij,ij->i", b1[bent], c[bent]))
    torsion = sign * np.arccos(np.clip(cos_bb, -1.0, 1.0)) / np.maximum(nb[bent], 1e-12)
    return CurlEstimate(
        curvature=float(np.median(curvature)),
        torsion=float(np.median(torsion)) if torsion.size else 0.0,
        handedness=float((torsion > 0).mean()) if torsion.size else 0.5,
        samples=int(j.size),
        scale=float(h),
    )


def curl_databases(estimate: CurlEstimate, base: DatabaseParams, config: CurlConfig | None = None) -> list[DatabaseParams]:
    """Helical databases for hair as curly as ``estimate`` (``[]`` below ``config.threshold``).

    Each is ``base`` (its example count, lengths, boundary radius, weights) with natural curvature
    ``f · κ̂`` and natural twist ``± g · |τ̂|`` for every curvature factor ``f`` and twist factor ``g``,
    in the estimate's sense of rotation (no twist when the sense is undecided: planar curls), clamped to
    the model's limits (``κ1⁰ ≤ 0.2``, ``|τ⁰| ≤ 0.1`` /mm) and without duplicates.
    """
    cfg = config or CurlConfig()
    if estimate.samples < cfg.min_samples or estimate.curvature < cfg.threshold:
        return []
    decided = abs(estimate.handedness - 0.5) >= cfg.handedness_margin
    sense = (1.0 if estimate.handedness > 0.5 else -1.0) if decided else 0.0
    twist = abs(estimate.torsion)
    out: list[DatabaseParams] = []
    seen: set[tuple[float, float]] = set()
    for f in cfg.curvature_factors:
        kappa = round(min(f * estimate.curvature, _MAX_CURVATURE), 3)
        for g in cfg.twist_factors:
            tau = round(sense * min(g * twist, _MAX_TWIST), 3) + 0.0  # + 0.0: no negative zero
            if (kappa, tau) in seen:
                continue
            seen.add((kappa, tau))
            out.append(replace(base, curvature=kappa, twist=tau))
    log.info("cover strands curl at %.3f /mm (torsion %.3f, handedness %.2f): %d helical databases proposed",
             estimate.curvature, estimate.torsion, estimate.handedness, len(out))
    return out
