"""Choosing example databases for a hairstyle (Hu et al. 2014, §4–5: "select 1–5 databases").

Each candidate database is scored by how well its examples explain the cover strands: for a seeded
subset of the pieces the fitting uses (cover strands resampled and cut at ``max_piece_length``, so the
cost does not grow with the strands' length and one bad end does not decide a long strand), the
smallest mean squared ICP error (mm²) over all its examples and potential roots, capped at ``cap`` ×
the Eq. 4 bound so that strands no database explains (outlier strands) weigh the same for all. The
databases are ranked by the mean capped error; the best is always kept, and the next ones while their
score stays within ``tolerance`` × the best, up to ``max_keep``. The reason for keeping fewer than
``max_keep`` is reported.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from hairfit.errors import ParameterError
from hairfit.fitting import FitConfig, split_strands, strand_errors
from hairfit.strands import StrandSet

__all__ = ["DatabaseScore", "select_databases"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DatabaseScore:
    index: int
    name: str
    score: float  # mean capped per-sample squared error, mm²
    explained: float  # share of sampled strands under the Eq. 4 bound
    kept: bool


def select_databases(cover: StrandSet, databases: list[tuple[str, StrandSet]], scalp_points: np.ndarray, *,
                     max_keep: int = 5, tolerance: float = 1.25, sample: int = 400, cap: float = 4.0,
                     config: FitConfig | None = None, seed: int = 0) -> tuple[list[DatabaseScore], str]:
    """Rank ``databases`` (``(name, examples)`` pairs) against ``cover``; returns the scores and a reason line.

    ``sample`` is the number of cover pieces scored (all of them when there are fewer).
    """
    if not databases:
        raise ParameterError("no example database to select from")
    if max_keep < 1 or tolerance < 1:
        raise ParameterError("max_keep must be >= 1 and tolerance >= 1")
    max_keep = min(max_keep, len(databases))
    cfg = config or FitConfig()
    rng = np.random.default_rng(seed)
    pieces, _ = split_strands(cover.resample(spacing=cfg.cover_spacing), cfg.max_piece_length)
    pick = np.sort(rng.choice(pieces.n_strands, size=min(sample, pieces.n_strands), replace=False))
    subset = pieces.select(pick)
    bound = cfg.threshold
    rows = []
    for i, (name, examples) in enumerate(databases):
        err = strand_errors(subset, examples, scalp_points, config=cfg, cap=cap)
        capped = np.minimum(err, cap * bound)
        rows.append((i, name, float(capped.mean()), float((err <= bound).mean())))
    rows.sort(key=lambda r: r[2])
    best = rows[0][2]
    scores = []
    for rank, (i, name, score, explained) in enumerate(rows):
        keep = rank == 0 or (rank < max_keep and score <= tolerance * best)
        scores.append(DatabaseScore(i, name, score, explained, keep))
    n_kept = sum(s.kept for s in scores)
    if n_kept == max_keep:
        reason = f"kept the {n_kept} best of {len(databases)} databases"
    elif n_kept == len(databases):
        reason = f"kept all {n_kept} databases (fewer than {max_keep} were given)"
    else:
        nxt = scores[n_kept]
        reason = (f"kept {n_kept} of {len(databases)}: the next best ({nxt.name}, {nxt.score:.2f} mm²) is more than "
                  f"{tolerance:g} x the best ({best:.2f} mm²)")
    log.info("database selection: %s", reason)
    return scores, reason
