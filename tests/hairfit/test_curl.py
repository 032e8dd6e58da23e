"""Curl estimation from cover strands and the helical databases it proposes."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.curl import CurlConfig, CurlEstimate, curl_databases, estimate_curl
from hairfit.errors import ParameterError
from hairfit.examples import DatabaseParams, simulate_database
from hairfit.strands import StrandSet


def _helices(radius: float, pitch: float, *, sense: float = 1.0, n: int = 40, length: float = 120.0,
             noise: float = 0.3, seed: int = 0) -> StrandSet:
    """``n`` helices about random axes, ``length`` mm of arc each, with ``noise`` mm of jitter."""
    rng = np.random.default_rng(seed)
    c = pitch / (2 * np.pi)
    arc = np.sqrt(radius**2 + c**2)
    t = np.arange(0.0, length, 0.5) / arc
    local = np.stack([radius * np.cos(t), sense * radius * np.sin(t), c * t], axis=1)
    parts = []
    for _ in range(n):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        if np.linalg.det(q) < 0:  # a proper rotation keeps the handedness
            q[:, 0] *= -1
        parts.append(local @ q.T + rng.normal(scale=noise, size=local.shape) + rng.uniform(-100, 100, 3))
    return StrandSet.from_counts(np.concatenate(parts), np.full(n, len(t)))


def _waves(amplitude: float, wavelength: float, *, n: int = 40, length: float = 200.0, noise: float = 0.3) -> StrandSet:
    rng = np.random.default_rng(1)
    y = np.arange(0.0, length, 0.5)
    parts = [np.stack([amplitude * np.sin(2 * np.pi * y / wavelength + rng.uniform(0, 6)), -y, np.full_like(y, 3.0 * i)], axis=1)
             + rng.normal(scale=noise, size=(len(y), 3)) for i in range(n)]
    return StrandSet.from_counts(np.concatenate(parts), np.full(n, len(y)))


@pytest.mark.parametrize("sense", [1.0, -1.0])
def test_ringlets_measure_their_curvature_torsion_and_sense(sense: float) -> None:
    radius, pitch = 7.0, 22.0
    c = pitch / (2 * np.pi)
    est = estimate_curl(_helices(radius, pitch, sense=sense, noise=0.15))
    # chords of 8 mm on a 7 mm ringlet see a little less turning than the tangent does
    assert est.curvature == pytest.approx(radius / (radius**2 + c**2), rel=0.12)
    assert est.torsion == pytest.approx(sense * c / (radius**2 + c**2), rel=0.2)
    assert (est.handedness > 0.75) if sense > 0 else (est.handedness < 0.25)
    assert est.samples > 1000 and est.scale == 8.0


def test_waves_and_straight_hair_stay_below_the_threshold_without_a_sense() -> None:
    for strands in (_waves(6.0, 80.0), _waves(0.0, 80.0)):
        est = estimate_curl(strands)
        assert est.curvature < CurlConfig().threshold * 0.75
        assert 0.35 < est.handedness < 0.65
        assert curl_databases(est, DatabaseParams()) == []


def test_tight_planar_curls_get_planar_databases() -> None:
    est = estimate_curl(_waves(8.0, 30.0))  # no sense of rotation: natural curvature without twist
    assert est.curvature > CurlConfig().threshold and 0.35 < est.handedness < 0.65
    dbs = curl_databases(est, DatabaseParams())
    assert len(dbs) == 2 and all(d.twist == 0.0 for d in dbs)


def test_positive_natural_twist_is_a_right_handed_estimate() -> None:
    """Pins the sign convention of the proposed twist to the simulation's."""
    db = simulate_database(DatabaseParams(curvature=0.11, twist=0.05, n_phi=2, n_lengths=2, length_min=150.0))
    est = estimate_curl(db.strands)
    assert est.torsion > 0 and est.handedness > 0.9
    assert est.curvature > CurlConfig().threshold


def test_proposed_databases_follow_the_estimate() -> None:
    base = DatabaseParams(n_phi=4, n_lengths=5, radius=92.0)
    est = CurlEstimate(curvature=0.11, torsion=-0.066, handedness=0.1, samples=5000, scale=8.0)
    dbs = curl_databases(est, base)
    assert len(dbs) == 4
    assert {d.curvature for d in dbs} == {0.11, 0.138}
    assert {d.twist for d in dbs} == {-0.04, -0.066}
    assert all((d.n_phi, d.n_lengths, d.radius) == (4, 5, 92.0) for d in dbs)
    assert len({d.key() for d in dbs}) == 4
    # out-of-range estimates are clamped to the model's limits
    steep = curl_databases(CurlEstimate(0.19, 0.3, 0.9, 5000, 8.0), base)
    assert max(d.curvature for d in steep) == 0.2 and max(d.twist for d in steep) == 0.1
    # too few samples: nothing
    assert curl_databases(CurlEstimate(0.11, 0.06, 0.9, 10, 8.0), base) == []


def test_empty_and_short_strands_estimate_nothing() -> None:
    assert estimate_curl(StrandSet.from_counts(np.zeros((0, 3)), np.zeros(0, dtype=np.int64))).samples == 0
    short = StrandSet.from_counts(np.cumsum(np.ones((10, 3)), axis=0), [10])
    assert estimate_curl(short).samples == 0


@pytest.mark.parametrize("kwargs", [{"scale": 1.0}, {"threshold": 0.0}, {"twist_factors": ()},
                                    {"curvature_factors": (-1.0,)}, {"handedness_margin": 0.5}])
def test_bad_options_are_refused(kwargs) -> None:
    with pytest.raises(ParameterError):
        CurlConfig(**kwargs)
