from __future__ import annotations

import numpy as np
import pytest

from hairfit.errors import ParameterError
from hairfit.mesh import TriangleMesh
from hairfit.metrics import EvalConfig, evaluate
from hairfit.strands import StrandSet


def _comb(n: int = 40, *, length: float = 100.0, gap: float = 10.0) -> StrandSet:
    """Parallel straight strands hanging down (-y), ``gap`` mm apart along x."""
    x = np.arange(n) * gap
    t = np.linspace(0, length, 21)
    pts = np.stack([np.repeat(x, t.size), -np.tile(t, n), np.zeros(n * t.size)], axis=1)
    return StrandSet.from_counts(pts, np.full(n, t.size))


def test_identical_sets_score_one() -> None:
    s = _comb()
    m = evaluate(s, s)
    for key in ("f1@2mm/20deg", "f1@3mm/30deg", "f1@4mm/40deg"):
        assert m[key] == pytest.approx(1.0)
    assert m["accuracy_median_mm"] == 0 and m["completeness_p90_mm"] == 0
    assert m["length_emd_mm"] == 0 and m["length_hist_l1"] == 0


def test_offset_sets_match_only_at_wider_thresholds() -> None:
    truth = _comb()
    shifted = truth.transform(translation=[2.5, 0, 0])  # 2.5 mm away from every truth strand
    m = evaluate(shifted, truth)
    assert m["f1@2mm/20deg"] == 0.0
    assert m["f1@3mm/30deg"] == pytest.approx(1.0)
    assert m["accuracy_median_mm"] == pytest.approx(2.5, abs=1e-4)


def test_tangent_angle_is_sign_free_and_enforced() -> None:
    truth = _comb()
    flipped = StrandSet.from_list([s[::-1] for s in truth])  # tip-first: same lines
    assert evaluate(flipped, truth)["f1@2mm/20deg"] == pytest.approx(1.0)
    rot = np.array([[np.cos(0.6), -np.sin(0.6), 0], [np.sin(0.6), np.cos(0.6), 0], [0, 0, 1]])  # 34 degrees about z
    tilted = StrandSet.from_list([(s - s[0]) @ rot.T + s[0] for s in truth])
    m = evaluate(tilted, truth, config=EvalConfig(thresholds=((2.0, 30.0), (2.0, 40.0))))
    assert m["precision@2mm/40deg"] > 0.02  # near the shared roots the tilted strands are close and within 40°
    assert m["precision@2mm/30deg"] == 0.0  # 34° apart everywhere


def test_partial_result_has_full_precision_low_recall() -> None:
    truth = _comb()
    half = truth.select(np.arange(truth.n_strands) % 2 == 0)
    m = evaluate(half, truth)
    assert m["precision@3mm/30deg"] == pytest.approx(1.0)
    assert m["recall@3mm/30deg"] == pytest.approx(0.5, abs=0.02)
    assert m["completeness_p90_mm"] == pytest.approx(10.0, abs=0.01)


def test_lengths_and_roots_on_scalp() -> None:
    truth = _comb(length=100.0)
    longer = _comb(length=150.0)
    m = evaluate(longer, truth, scalp=TriangleMesh(
        np.array([[-5, 0, -5], [500, 0, -5], [-5, 0, 5]], float), np.array([[0, 1, 2]])))
    assert m["length_emd_mm"] == pytest.approx(50.0, rel=1e-6)
    assert m["roots_on_scalp@5mm"] == pytest.approx(1.0)
    moved = longer.transform(translation=[0, 20, 0])
    m2 = evaluate(moved, truth, scalp=TriangleMesh(
        np.array([[-5, 0, -5], [500, 0, -5], [-5, 0, 5]], float), np.array([[0, 1, 2]])))
    assert m2["roots_on_scalp@5mm"] == 0.0


def test_subsampled_queries_are_reported_and_close() -> None:
    truth = _comb(200)
    noisy = truth.transform(translation=[1.5, 0, 0])
    full = evaluate(noisy, truth)
    sub = evaluate(noisy, truth, config=EvalConfig(max_queries=2000))
    assert sub["result_samples_queried"] == 2000
    assert abs(sub["f1@2mm/20deg"] - full["f1@2mm/20deg"]) < 0.05


def test_bad_config() -> None:
    with pytest.raises(ParameterError):
        EvalConfig(spacing=0)
    with pytest.raises(ParameterError):
        EvalConfig(thresholds=((2.0, 120.0),))
