"""User-sketched examples (hairfit.sketch): the stroke file, lifting 2D strokes, rooting, mirroring, priority."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hairfit.fitting import FitConfig, fit_votes
from hairfit.sketch import (
    SKETCH_VERSION,
    SketchConfig,
    SketchError,
    lift_stroke,
    parse_strokes,
    read_strokes,
    smooth_polyline,
    strokes_to_world,
    user_examples,
)
from hairfit.strands import StrandSet
from hairfit.synthesis import user_wisps


def _sphere(n: int = 4000, r: float = 90.0) -> np.ndarray:
    v = np.random.default_rng(0).normal(size=(n, 3))
    return r * v / np.linalg.norm(v, axis=1, keepdims=True)


def _line(a, b, n=20) -> list[list[float]]:
    return np.linspace(a, b, n).tolist()


@pytest.mark.parametrize(("data", "words"), [
    ([], "JSON object"),
    ({"version": 2, "strokes": []}, "version 2 is not supported"),
    ({"version": 1, "strokes": []}, "non-empty list"),
    ({"version": 1, "strokes": [{"points": [[0, 0, 0]]}]}, "too few points (1"),
    ({"version": 1, "strokes": [{"points": [[0, 0], [1, 1]]}]}, "points must be [x, y, z]"),
    ({"version": 1, "strokes": [{"view": "a", "points": [[0, 0, 0], [1, 1, 1]]}]}, "pixels on view a"),
    ({"version": 1, "strokes": [{"points": [[0, 0, 0], [0, 0, 0]]}]}, "all coincide"),
    ({"version": 1, "mirror": "yes", "strokes": [{"points": [[0, 0, 0], [1, 0, 0]]}]}, "'mirror' must be true or false"),
])
def test_bad_stroke_files_are_named_in_one_line(data, words) -> None:
    with pytest.raises(SketchError) as exc:
        parse_strokes(data, source="s.json")
    assert words in str(exc.value) and "\n" not in str(exc.value) and str(exc.value).startswith("s.json")


def test_read_strokes_names_bad_json_and_a_missing_file(tmp_path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1,')
    with pytest.raises(SketchError, match="not valid JSON"):
        read_strokes(bad)
    with pytest.raises(SketchError, match="no such stroke file"):
        read_strokes(tmp_path / "none.json")
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"version": SKETCH_VERSION, "strokes": [{"points": _line([0, 90, 0], [0, 0, -150])}]}))
    a = read_strokes(good)
    assert len(a.strokes) == 1 and not a.mirror
    assert parse_strokes(a.to_dict()).digest == a.digest
    good.write_text(json.dumps({"version": SKETCH_VERSION, "strokes": [{"points": _line([0, 90, 0], [0, 0, -151])}]}))
    assert read_strokes(good).digest != a.digest


def test_user_examples_are_rooted_on_the_scalp_resampled_and_mirrored() -> None:
    scalp = _sphere()
    # starts 10 mm off the scalp: extended to it
    stroke = np.array(_line([30, 80, -30], [40, -60, -140], 8))
    ex = user_examples([stroke], scalp, np.zeros(3), mirror=True, config=SketchConfig(spacing=2.0))
    assert ex.n_strands == 2
    one, two = ex.strand(0).astype(np.float64), ex.strand(1).astype(np.float64)
    assert np.linalg.norm(one[0]) == pytest.approx(90.0, abs=0.1)
    step = np.linalg.norm(np.diff(one, axis=0), axis=1)
    assert np.allclose(step, step.mean(), rtol=0.2) and step.mean() <= 2.0 + 1e-6
    assert np.allclose(two[:, 0], -one[:, 0], atol=1e-4) and np.allclose(two[:, 1:], one[:, 1:], atol=1e-4)


def test_strokes_outside_the_heads_reach_or_off_the_scalp_are_refused() -> None:
    scalp = _sphere()
    with pytest.raises(SketchError, match="outside the head's reach"):
        user_examples([np.array(_line([0, 90, 0], [0, 90, -2000]))], scalp, np.zeros(3))
    with pytest.raises(SketchError, match="starts 110 mm from the scalp"):
        user_examples([np.array(_line([0, 200, 0], [0, 300, 0]))], scalp, np.zeros(3))


class _Front:
    """A camera at z = +500 looking down -z (pixels = x, y; 1 px per mm)."""

    def __call__(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return pts[:, :2].copy(), 500.0 - pts[:, 2]


def test_a_2d_stroke_is_lifted_onto_the_front_surface() -> None:
    # a front sheet at z = 100 hiding a back sheet at z = 20
    g = np.stack(np.meshgrid(np.arange(-50, 51, 1.0), np.arange(-50, 51, 1.0)), -1).reshape(-1, 2)
    cloud = np.concatenate([np.column_stack([g, np.full(len(g), 100.0)]), np.column_stack([g, np.full(len(g), 20.0)])])
    pix = np.array([[-40.0, 0.0], [0.0, 10.0], [40.0, 0.0]])
    lifted = lift_stroke(pix, _Front(), cloud, config=SketchConfig())
    assert np.allclose(lifted[:, 2], 100.0, atol=0.5)
    assert lifted[0, 0] == pytest.approx(-40.0, abs=1.5) and lifted[-1, 0] == pytest.approx(40.0, abs=1.5)
    with pytest.raises(SketchError, match="no cloud point lies under it"):
        lift_stroke(np.array([[300.0, 300.0], [310.0, 300.0]]), _Front(), cloud, config=SketchConfig())
    sk = parse_strokes({"version": 1, "strokes": [{"view": "left", "points": pix.tolist()}]})
    with pytest.raises(SketchError, match="unknown view 'left'"):
        strokes_to_world(sk, views={"front": _Front()}, cloud_points=cloud)
    with pytest.raises(SketchError, match="no calibration"):
        strokes_to_world(sk)


def test_smoothing_holds_the_root_and_removes_noise() -> None:
    t = np.linspace(0, 100, 51)
    clean = np.column_stack([t, np.zeros_like(t), np.zeros_like(t)])
    noisy = clean + np.random.default_rng(1).normal(scale=1.0, size=clean.shape)
    out = smooth_polyline(noisy, alpha=5.0, position=1.0)
    assert np.allclose(out[0], noisy[0])
    assert np.abs(out - clean)[5:-5].mean() < 0.7 * np.abs(noisy - clean)[5:-5].mean()


def test_a_user_example_weighs_more_in_the_cluster_choice() -> None:
    # cover strands along a hanging curve; two examples explain them equally (the same curve twice):
    # the weighted one takes the cluster
    scalp = _sphere(6000)
    s = np.linspace(0, 1, 40)[:, None]
    curve = np.array([0.0, 90.0, -10.0]) * (1 - s) + np.array([0.0, -40.0, -130.0]) * s
    cover = StrandSet.from_list([curve[5:25] + np.array([dx, 0.0, 0.0]) for dx in (-1.0, 0.0, 1.0)])
    examples = StrandSet.from_list([curve, curve])
    cfg = FitConfig(roots_per_strand=2)
    for weight, want in (([1.0, 3.0], 1), ([3.0, 1.0], 0)):
        res = fit_votes(cover, examples, scalp, config=cfg, example_weight=np.array(weight),
                        in_place=np.array([True, True]))
        assert res.clusters and res.clusters[0].example == want


def test_user_wisps_hold_their_share_of_the_strands() -> None:
    user = StrandSet.from_list([np.column_stack([np.zeros(30), np.linspace(90, -50, 30), np.zeros(30)])])
    wisps = user_wisps(user, 900, share=0.1, radius=5.0, seed=0)
    assert len(wisps) == 1 and wisps[0].n_cover == 100
    off = np.linalg.norm(wisps[0].members, axis=2)
    assert off.max() <= 5.0 + 1e-4 and off.max() > 1.0
