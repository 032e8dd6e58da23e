"""What the captured hair explains (hairfit.support): sheets against lone curves, paths with and across the
hair, the clusters dropped and the output strands clipped."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.errors import ParameterError
from hairfit.fitting import Cluster
from hairfit.strands import StrandSet
from hairfit.superhelix import SphereBoundary
from hairfit.support import (
    HairSupport,
    SupportConfig,
    clip_unexplained,
    explained_clusters,
    fit_paths,
    path_coherence,
    sheetness,
)

SHELL_R = 110.0  # the captured outer layer of a cap of hair
HEAD_R = 95.0


def _meridian(r: float, el_from: float, el_to: float, az: float, step: float = 2.0) -> np.ndarray:
    """Points down a meridian of a sphere of radius ``r`` (elevations in degrees, from ``el_from`` to ``el_to``)."""
    n = max(int(abs(np.radians(el_to - el_from)) * r / step), 2)
    el = np.radians(np.linspace(el_from, el_to, n))
    return np.stack([r * np.cos(el) * np.sin(az), r * np.sin(el), r * np.cos(el) * np.cos(az)], axis=1)


def _shell(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A cap of hair combed down every meridian: points on the shell above elevation -10°, ~2 mm apart,
    0.5 mm noise, oriented along the meridian (down the head)."""
    pts, ori = [], []
    for az in np.arange(0.0, 2 * np.pi, 2.0 / SHELL_R):
        m = _meridian(SHELL_R, 89.0, -10.0, az)
        t = np.gradient(m, axis=0)
        pts.append(m)
        ori.append(t / np.linalg.norm(t, axis=1, keepdims=True))
    p = np.concatenate(pts)
    return p + rng.normal(0.0, 0.5, p.shape), np.concatenate(ori)


@pytest.fixture(scope="module")
def cap() -> tuple[np.ndarray, np.ndarray, HairSupport]:
    rng = np.random.default_rng(0)
    p, o = _shell(rng)
    # a floater: a straight 60 mm segment 25 mm outside the cap, along its own direction
    a = np.array([0.0, 40.0, SHELL_R + 25.0])
    d = np.array([1.0, 0.0, 0.0])
    floater = a + np.linspace(-30.0, 30.0, 60)[:, None] * d + rng.normal(0.0, 0.3, (60, 3))
    points = np.concatenate([p, floater])
    orientations = np.concatenate([o, np.tile(d, (60, 1))])
    support = HairSupport.build(points, orientations, body=SphereBoundary(radius=HEAD_R))
    return points, orientations, support


def test_sheetness_tells_a_sheet_from_a_line() -> None:
    rng = np.random.default_rng(1)
    g = np.stack(np.meshgrid(np.arange(0.0, 40.0, 1.5), np.arange(0.0, 40.0, 1.5)), axis=-1).reshape(-1, 2)
    plane = np.column_stack([g, np.zeros(len(g))]) + rng.normal(0.0, 0.3, (len(g), 3))
    line = np.column_stack([np.arange(0.0, 60.0, 1.0), np.zeros(60), np.zeros(60)]) + rng.normal(0.0, 0.3, (60, 3))
    s_plane = sheetness(plane, radius=8.0, neighbours=32)
    s_line = sheetness(line + np.array([500.0, 0.0, 0.0]), radius=8.0, neighbours=32)
    assert np.median(s_plane) > 0.6
    assert np.median(s_line) < 0.05
    assert sheetness(np.zeros((2, 3)), radius=8.0, neighbours=32).tolist() == [0.0, 0.0]


def test_the_floater_is_not_captured_hair(cap) -> None:
    points, _, support = cap
    n_floater = 60
    on = support.on_sheet(points)
    assert on[:-n_floater].mean() > 0.98
    assert not on[-n_floater + 5 : -5].any()  # its ends may touch nothing either; the middle surely not


def test_a_path_with_the_hair_at_or_beneath_it_is_explained(cap) -> None:
    _, _, support = cap
    for r in (SHELL_R, SHELL_R - 12.0):  # on the captured layer and in the hidden layer beneath it
        m = _meridian(r, 70.0, 10.0, 0.5)
        t = np.gradient(m, axis=0)
        assert support.explained(m, t / np.linalg.norm(t, axis=1, keepdims=True)).mean() > 0.95
    inside = _meridian(HEAD_R - 5.0, 70.0, 10.0, 0.5)  # inside the head: anything goes
    assert support.explained(inside, np.tile([1.0, 0.0, 0.0], (len(inside), 1))).all()


def test_a_path_across_the_hair_or_outside_it_is_not(cap) -> None:
    _, _, support = cap
    # along a parallel (across the combed hair), just beneath the captured layer
    az = np.linspace(0.0, 1.0, 50)
    el = np.radians(40.0)
    r = SHELL_R - 5.0
    across = np.stack([r * np.cos(el) * np.sin(az), np.full_like(az, r * np.sin(el)), r * np.cos(el) * np.cos(az)], axis=1)
    t = np.gradient(across, axis=0)
    assert support.explained(across, t / np.linalg.norm(t, axis=1, keepdims=True)).mean() < 0.05
    # with the hair's direction but 50 mm out in the air
    out = _meridian(SHELL_R + 50.0, 70.0, 10.0, 0.5)
    t = np.gradient(out, axis=0)
    assert support.explained(out, t / np.linalg.norm(t, axis=1, keepdims=True)).mean() < 0.05


CURL_PERIOD = 20.0  # mm of arc per turn of a curl's orientation


def _curled(m: np.ndarray, phase: float) -> np.ndarray:
    """Unit orientations along a meridian ``m`` that turn in the hair's surface once every CURL_PERIOD mm
    (the captured orientations of curled hair, or a curled strand's tangents), starting at ``phase``."""
    down = np.gradient(m, axis=0)
    down /= np.linalg.norm(down, axis=1, keepdims=True)
    side = np.cross(m / np.linalg.norm(m, axis=1, keepdims=True), down)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(m, axis=0), axis=1))])
    a = 2.0 * np.pi * s / CURL_PERIOD + phase
    return np.cos(a)[:, None] * down + np.sin(a)[:, None] * side


def test_path_coherence_is_one_on_a_straight_path_and_about_half_around_a_flat_curl() -> None:
    s = np.linspace(0.0, 200.0, 101)
    line = np.column_stack([np.zeros_like(s), -s, np.zeros_like(s)])
    curl = np.column_stack([8.0 * np.cos(s / 8.0), -0.2 * s, 8.0 * np.sin(s / 8.0)])
    paths = StrandSet.from_list([line, curl])
    c = path_coherence(paths, paths.tangents(), half_window=20.0)
    assert np.allclose(c[:101], 1.0)
    assert 0.45 < np.median(c[101:]) < 0.6
    assert path_coherence(StrandSet.from_list([]), np.zeros((0, 3)), half_window=20.0).shape == (0,)


def test_a_curled_path_through_curled_hair_is_explained_a_straight_one_not() -> None:
    rng = np.random.default_rng(3)
    pts, ori = [], []
    for az in np.arange(0.0, 2 * np.pi, 2.0 / SHELL_R):  # a cap of curls, each at its own phase
        m = _meridian(SHELL_R, 89.0, -10.0, az)
        pts.append(m)
        ori.append(_curled(m, rng.uniform(0.0, 2.0 * np.pi)))
    p = np.concatenate(pts)
    support = HairSupport.build(p + rng.normal(0.0, 0.5, p.shape), np.concatenate(ori),
                                body=SphereBoundary(radius=HEAD_R))
    for r in (SHELL_R, SHELL_R - 12.0):
        m = _meridian(r, 70.0, 10.0, 0.5)
        curled = _curled(m, 1.0)
        c = path_coherence(StrandSet.from_list([m]), curled, half_window=20.0)
        assert support.explained(m, curled).mean() < 0.5  # one tangent against the whole curl: too strict
        assert support.explained(m, curled, c).mean() > 0.95
        straight = np.gradient(m, axis=0)
        straight /= np.linalg.norm(straight, axis=1, keepdims=True)
        c = path_coherence(StrandSet.from_list([m]), straight, half_window=20.0)
        assert c.min() > 0.97  # its bar is lowered by the meridian's own bend only
        assert support.explained(m, straight, c).mean() < 0.6


def test_path_gaps_measure_the_longest_unexplained_run(cap) -> None:
    _, _, support = cap
    along = _meridian(SHELL_R, 70.0, 30.0, 0.0)
    # then straight out into the air, 40 mm (the junction's sample, whose tangent turns, may count too)
    jump = along[-1] + np.linspace(0.0, 40.0, 21)[1:, None] * (along[-1] / np.linalg.norm(along[-1]))
    back = _meridian(SHELL_R, 28.0, 10.0, 0.0)
    paths = StrandSet.from_list([along, np.concatenate([along, jump])])
    gaps = support.path_gaps(paths)
    assert gaps[0] < 5.0
    assert 38.0 <= gaps[1] <= 44.5
    assert support.path_gaps(StrandSet.from_list([back])).item() < 5.0


def _cluster(curve_len: int, members: np.ndarray) -> Cluster:
    return Cluster(0, np.eye(3), np.zeros(3), members, 1.0, curve_len)


def test_clusters_reaching_their_cover_across_empty_space_or_on_lone_curves_are_dropped(cap) -> None:
    _, _, support = cap
    # one example: down the meridian at azimuth 0 from the crown, in the hair
    example = StrandSet.from_list([_meridian(SHELL_R, 89.0, -10.0, 0.0)])
    on_hair = _meridian(SHELL_R, 30.0, 10.0, 0.0)
    # a second example leaves the cap at 60° elevation and runs 25 mm out to the floater's height
    base = _meridian(SHELL_R, 89.0, 60.0, 0.0)
    out = base[-1] + np.linspace(0.0, 45.0, 23)[1:, None] * np.array([0.0, -0.5, 1.0]) / np.sqrt(1.25)
    floater_piece = np.array([0.0, 40.0, SHELL_R + 25.0]) + np.linspace(-20.0, 20.0, 11)[:, None] * [1.0, 0.0, 0.0]
    examples = StrandSet.from_list([example.strand(0), np.concatenate([base, out, floater_piece])])
    pieces = StrandSet.from_list([on_hair, floater_piece])
    clusters = [_cluster(len(example.strand(0)), np.array([0])), Cluster(1, np.eye(3), np.zeros(3), np.array([1]), 1.0, 11)]
    keep, gap, share = explained_clusters(clusters, examples, pieces, support)
    assert keep.tolist() == [True, False]
    assert gap[0] < support.config.max_gap < gap[1]
    assert share[0] > 0.95 and share[1] < 0.05
    paths = fit_paths(clusters, examples, pieces, body=support.body)
    # the path stops where the cover strand begins, and starts at the example's sample nearest the scalp
    assert np.linalg.norm(paths.strand(0)[-1] - on_hair[0]) < 2.5
    assert np.linalg.norm(paths.strand(0)[0]) == pytest.approx(SHELL_R, abs=1.0)


def test_clip_cuts_a_strand_where_it_leaves_the_hair(cap) -> None:
    _, _, support = cap
    inside = _meridian(SHELL_R - 4.0, 85.0, 0.0, 1.0)
    along = _meridian(SHELL_R - 4.0, 85.0, 40.0, 2.0)
    away = along[-1] + np.linspace(0.0, 80.0, 41)[1:, None] * (along[-1] / np.linalg.norm(along[-1]))
    stub = away[:4]  # 6 mm in the air: shorter than a gap
    root_out = away[10:] - away[10] + away[0] + 200.0 * away[0] / np.linalg.norm(away[0])  # 60 mm, all in the air
    strands = StrandSet.from_list([inside, np.concatenate([along, away]), stub, root_out])
    out, removed = clip_unexplained(strands, support, min_length=10.0)
    assert out.n_strands == strands.n_strands  # every strand stays
    assert np.allclose(out.strand(0), inside, atol=1e-4)
    assert np.allclose(out.strand(2), stub, atol=1e-4)
    cut = out.strand(1)
    assert len(along) <= len(cut) <= len(along) + 2
    assert out.lengths()[3] == pytest.approx(10.0, abs=2.1)  # never shorter than min_length
    lost = np.linalg.norm(away[-1] - away[0]) + strands.lengths()[3] - out.lengths()[3]
    assert removed == pytest.approx(lost / strands.lengths().sum(), rel=0.1)


@pytest.mark.parametrize("kwargs", [{"angle": 90.0}, {"max_gap": 0.0}, {"min_sheet": 1.5}, {"sheet_neighbours": 2},
                                    {"angle_bin": 0.0}, {"depth": float("nan")}])
def test_bad_settings_are_named(kwargs) -> None:
    with pytest.raises(ParameterError, match=r"support\."):
        SupportConfig(**kwargs)


def test_an_empty_cloud_is_refused() -> None:
    with pytest.raises(ParameterError, match="non-empty cloud"):
        HairSupport.build(np.zeros((0, 3)), np.zeros((0, 3)))
