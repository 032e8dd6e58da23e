from __future__ import annotations

import numpy as np
import pytest

from hairfit.drawing import draw_flagged, flagged_runs
from hairfit.errors import ParameterError
from hairfit.mesh import TriangleMesh
from hairfit.metrics import EvalConfig, evaluate, evaluate_flagged, flyaway_share, format_report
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


def _line(a: tuple[float, float, float], b: tuple[float, float, float], n: int) -> np.ndarray:
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


def test_flyaway_share_is_zero_inside_the_hair() -> None:
    truth = _comb()
    m = evaluate(truth.transform(translation=[5.0, 0, 0]), truth)  # 5 mm off: inside the 10 mm volume
    assert m["flyaway_share"] == 0.0
    assert m["flyaway_mm"] == 10.0
    assert "flyaway: 0.00 %" in format_report(m)


def test_flyaway_share_is_the_length_outside_the_truth() -> None:
    truth = _comb()  # 40 strands, x = 0..390 mm, y = 0..-100 mm
    # on the first truth strand for 100 mm, then on past its tip for 100 mm more: the part beyond
    # y = -110 (more than 10 mm from the tip) is outside, 90 of its 200 mm
    wisp = _line((0.0, 0.0, 0.0), (0.0, -200.0, 0.0), 41)
    alone = StrandSet.from_list([wisp])
    assert evaluate(alone, truth)["flyaway_share"] == pytest.approx(90.0 / 200.0, abs=0.006)
    both = StrandSet.from_list([*truth, wisp])
    m = evaluate(both, truth)
    assert m["flyaway_share"] == pytest.approx(90.0 / (40 * 100.0 + 200.0), abs=3e-4)
    # a strand entirely far away is all flyaway; the threshold is a setting
    far = StrandSet.from_list([_line((0.0, 50.0, 0.0), (100.0, 50.0, 0.0), 11)])
    assert evaluate(far, truth)["flyaway_share"] == 1.0
    assert evaluate(far, truth, config=EvalConfig(flyaway_mm=60.0))["flyaway_share"] == 0.0
    with pytest.raises(ParameterError, match="flyaway_mm"):
        EvalConfig(flyaway_mm=0.0)


def test_flyaway_samples_flag_the_outside_part_and_draw_it(tmp_path) -> None:
    truth = _comb()
    wisp = StrandSet.from_list([_line((0.0, 0.0, 0.0), (0.0, -200.0, 0.0), 41)])
    _, dense, outside = evaluate_flagged(wisp, truth)
    assert outside.shape == (dense.n_points,)
    y = dense.points[:, 1]
    assert np.all(outside[y < -110.5]) and not np.any(outside[y > -109.5])
    assert flyaway_share(dense, outside) == pytest.approx(evaluate(wisp, truth)["flyaway_share"])
    runs = flagged_runs(dense, outside)
    assert runs.n_strands == 1 and runs.lengths()[0] == pytest.approx(89.0, abs=1.0)
    img = draw_flagged(dense, outside, size=120)
    assert img.shape == (120, 240, 3)
    red = img[:, :, 2].astype(int) - img[:, :, 0] > 80
    assert red.any()  # the flyaway part is drawn red
    with pytest.raises(ParameterError, match="one flag per"):
        flyaway_share(dense, outside[:-1])


def test_flagged_runs_split_at_gaps_and_strands() -> None:
    s = StrandSet.from_counts(np.arange(24, dtype=np.float32).reshape(8, 3), np.array([5, 3]))
    flags = np.array([1, 1, 0, 1, 1, 1, 1, 0], bool)  # runs: [0,1], [3,4] (strand 0), [5,6] (strand 1)
    runs = flagged_runs(s, flags)
    assert list(runs.counts) == [2, 2, 2]
    np.testing.assert_array_equal(runs.points, s.points[[0, 1, 3, 4, 5, 6]])
    assert flagged_runs(s, np.zeros(8, bool)).n_strands == 0
    assert flagged_runs(s, np.array([0, 0, 1, 0, 0, 0, 0, 1], bool)).n_strands == 0  # single points have no length


def _waves(wavelength: float, amplitude: float, n: int = 20, length: float = 300.0) -> StrandSet:
    """``n`` parallel planar sine strands hanging along -y, 1 mm apart in x, waving in z."""
    y = -np.arange(0.0, length, 0.25)
    z = amplitude * np.sin(2 * np.pi * -y / wavelength)
    return StrandSet.from_list([np.column_stack([np.full_like(y, float(i)), y, z]) for i in range(n)])


def test_curvature_spectrum_peaks_at_the_wave_length() -> None:
    from hairfit.metrics import SPECTRUM_BANDS, _band_powers, curvature_spectrum

    for wavelength, band in ((12.0, 1), (24.0, 2), (45.0, 3)):
        dense = _waves(wavelength, 2.0).resample(spacing=1.0)
        freqs, power, used = curvature_spectrum(dense, spacing=1.0)
        assert used == (dense.counts // 64).sum() >= 20 * (300 // 64)
        bands = _band_powers(freqs, power)
        assert int(np.argmax(bands)) == band, (wavelength, SPECTRUM_BANDS[band], bands)
    straight = _waves(24.0, 0.0).resample(spacing=1.0)
    assert curvature_spectrum(straight, spacing=1.0)[1].max() < 1e-12
    short = _waves(24.0, 2.0, length=40.0).resample(spacing=1.0)  # no strand holds a 64-sample window
    assert curvature_spectrum(short, spacing=1.0)[2] == 0


def test_curvature_power_ratio_tells_smoothed_from_kept_waviness() -> None:
    truth = _waves(24.0, 1.0)
    same = evaluate(truth, truth)
    assert same["curvature_power_ratio@16-32mm"] == pytest.approx(1.0)
    smooth = evaluate(_waves(24.0, 1.0 / 3.0), truth)
    # gentle waves: the power goes with the amplitude squared, a third of it gives about a ninth
    assert 0.09 < smooth["curvature_power_ratio@16-32mm"] < 0.13
    assert "curvature power" in format_report(smooth)
    with pytest.raises(ParameterError, match="spectrum_window"):
        EvalConfig(spectrum_window=8)
