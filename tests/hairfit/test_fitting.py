from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hairfit.errors import ParameterError
from hairfit.fitting import FitConfig, draw_potential_roots, fit_votes
from hairfit.strands import StrandSet

R = 95.0


def _draped(length: float) -> np.ndarray:
    """Over the top of the sphere toward +z, then straight down."""
    s = np.linspace(0, length, 120)
    ang = np.minimum(s / R, np.pi / 2)
    down = np.maximum(s - R * np.pi / 2, 0)
    return np.stack([0 * s, R * np.cos(ang) - down, R * np.sin(ang)], axis=1)


def _curly(length: float) -> np.ndarray:
    """A ringlet hanging from the side of the sphere at +z: helix of radius 12 mm about a vertical axis."""
    s = np.linspace(0, length, 240)
    turns = s / 20.0
    return np.stack([12 * np.sin(turns), R * 0.2 - s * 0.8, R + 14 + 12 * np.cos(turns)], axis=1)


def _scalp(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(30000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v[v[:, 1] > -0.3] * R


def _wisp(curve: np.ndarray, azimuth: float, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    rot = Rotation.from_euler("y", azimuth).as_matrix()
    base = curve @ rot.T
    out = []
    for _ in range(n):
        a = int(rng.integers(10, 60))
        b = a + int(rng.integers(25, 50))
        out.append(base[a:b] + rng.normal(scale=0.4, size=(b - a, 3)) + rng.normal(scale=0.8, size=3))
    return out


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(3)
    examples = StrandSet.from_list([_draped(300), _curly(300), _draped(150)])
    straight = _wisp(_draped(300), 0.9, rng, 12)
    curly = _wisp(_curly(300), -1.2, rng, 12)
    cover = StrandSet.from_list(straight + curly)
    labels = np.array([0] * 12 + [1] * 12)
    return examples, cover, labels, _scalp(rng)


def test_clusters_separate_wisps_and_pick_the_right_example(scene) -> None:
    examples, cover, labels, scalp = scene
    res = fit_votes(cover, examples, scalp)
    assert res.n_votes > 0 and len(res.clusters) >= 2
    piece_labels = labels[res.parent]  # cluster members are pieces; their cover strand carries the label
    top = sorted(res.clusters, key=lambda c: -len(c.strands))[:2]
    for cluster in top:
        own = piece_labels[cluster.strands]
        purity = np.bincount(own, minlength=2).max() / own.size
        assert purity >= 0.9, own
        # the curly wisp is explained by the curly example, the straight one by a draped example
        majority = np.bincount(own).argmax()
        assert (cluster.example == 1) == (majority == 1)
    assert {np.bincount(piece_labels[c.strands]).argmax() for c in top} == {0, 1}


def test_cluster_transform_brings_example_onto_its_strands(scene) -> None:
    examples, cover, _, scalp = scene
    res = fit_votes(cover, examples, scalp)
    best = max(res.clusters, key=lambda c: len(c.strands))
    curve = best.transformed(examples)
    from scipy.spatial import cKDTree

    members = res.strands.select(best.strands)
    d, _ = cKDTree(curve).query(members.points)
    sq = np.bincount(members.strand_index, weights=d**2) / members.counts
    assert (sq <= FitConfig().threshold + 1e-6).all()  # Eq. 4 holds for every member piece


def test_each_piece_keeps_its_own_best_vote(scene) -> None:
    from scipy.spatial import cKDTree

    from hairfit.fitting import fit_direct

    examples, cover, _, scalp = scene
    res = fit_votes(cover, examples, scalp)
    best = res.best
    has = best.example >= 0
    claimed = np.concatenate([c.strands for c in res.clusters])
    assert has[claimed].all()  # every claimed piece voted
    assert (best.error[has] <= FitConfig().threshold + 1e-6).all() and np.isinf(best.error[~has]).all()
    assert all(best.curve(int(i), examples) is None for i in np.flatnonzero(~has))
    for i in np.flatnonzero(has):  # the recorded transform brings the example onto the piece: Eq. 4 holds
        piece = res.strands.strand(int(i)).astype(np.float64)
        d, _ = cKDTree(best.curve(int(i), examples)).query(piece)
        # (the error is ICP's, from the correspondences of its last step and float32 coordinates)
        assert np.mean(d**2) <= 1.05 * best.error[i] + 0.05 <= 1.05 * FitConfig().threshold + 0.05, i
        np.testing.assert_allclose(best.rotation[i] @ best.rotation[i].T, np.eye(3), atol=1e-5)
    # the curly wisp's pieces pick the curly example as their own best fit, the straight ones a draped one
    labels = scene[2][res.parent]
    assert np.mean((best.example[has] == 1) == (labels[has] == 1)) > 0.9
    # the direct baseline's own fit of a piece is its accepted fit, i.e. its one-strand cluster
    direct = fit_direct(cover, examples, scalp)
    for c in direct.clusters:
        (i,) = c.strands
        assert direct.best.example[i] == c.example
        np.testing.assert_allclose(direct.best.curve(int(i), examples), c.transformed(examples), atol=1e-4)
    assert (direct.best.example[direct.unclaimed] == -1).all()


def test_tight_threshold_gives_fewer_votes(scene) -> None:
    examples, cover, _, scalp = scene
    loose = fit_votes(cover, examples, scalp, config=FitConfig(threshold=20.0))
    tight = fit_votes(cover, examples, scalp, config=FitConfig(threshold=0.05))
    assert tight.n_votes < loose.n_votes
    assert tight.unclaimed.size > loose.unclaimed.size


def test_potential_roots_lie_on_scalp_near_strand(scene) -> None:
    _, cover, _, scalp = scene
    roots = draw_potential_roots(cover, scalp, k=5, radius=20.0, rng=np.random.default_rng(0))
    assert roots.shape == (cover.n_strands, 5, 3)
    np.testing.assert_allclose(np.linalg.norm(roots, axis=2), R, rtol=1e-6)
    from scipy.spatial import cKDTree

    near = cKDTree(scalp).query(cover.points)[1]
    sid = cover.strand_index
    for i in range(cover.n_strands):  # few strands: the check itself may loop
        dmin = np.linalg.norm(cover.points[sid == i][:, None] - scalp[near[sid == i]][None], axis=2).min()
        anchor_d = np.linalg.norm(cover.points[sid == i][:, None] - roots[i][None], axis=2).min(axis=0)
        assert (anchor_d <= dmin + 20.0 + 1e-6).all()


def test_bad_parameters() -> None:
    with pytest.raises(ParameterError, match="threshold"):
        FitConfig(threshold=-1)
    with pytest.raises(ParameterError, match="roots_per_strand"):
        FitConfig(roots_per_strand=0)


def test_direct_baseline_fits_each_strand_alone(scene) -> None:
    from hairfit.fitting import fit_direct

    examples, cover, _, scalp = scene
    res = fit_direct(cover, examples, scalp)
    assert all(c.strands.size == 1 for c in res.clusters)
    assert len(res.clusters) + res.unclaimed.size == res.strands.n_strands
    voting = fit_votes(cover, examples, scalp)
    assert len(voting.clusters) < len(res.clusters)  # voting groups strands; the baseline cannot


def test_strand_errors_rank_the_matching_database(scene) -> None:
    from hairfit.fitting import strand_errors

    examples, cover, labels, scalp = scene
    curly_only = examples.select([1])
    straight_only = examples.select([0, 2])
    e_curly = strand_errors(cover, curly_only, scalp)
    e_straight = strand_errors(cover, straight_only, scalp)
    # curly cover strands fit the curly database better, straight ones the straight database
    assert np.median(np.minimum(e_curly[labels == 1], 1e9)) < np.median(np.minimum(e_straight[labels == 1], 1e9))
    assert np.median(np.minimum(e_straight[labels == 0], 1e9)) < np.median(np.minimum(e_curly[labels == 0], 1e9))


def test_potential_roots_are_area_uniform_in_the_disc() -> None:
    rng = np.random.default_rng(5)
    scalp = _scalp(rng)
    top = StrandSet.from_list([np.array([[0.0, R + 5 + i, 0.0], [1.0, R + 6 + i, 0.0]]) for i in range(400)])
    roots = draw_potential_roots(top, scalp, k=5, radius=20.0, rng=rng)
    spread = np.linalg.norm(roots - np.array([0.0, R, 0.0]), axis=2)
    assert spread.max() <= 20.0 + 2.0  # within the disc (plus the anchor's own offset from the apex)
    assert 11.0 < np.median(spread) < 16.5  # area-uniform in a 20 mm disc: median 20 / sqrt(2) ≈ 14 mm


def test_euler_matrix_matches_scipy() -> None:
    from hairfit.fitting import angles_to_matrices, angles_to_matrix

    many = np.random.default_rng(0).uniform(-3.2, 3.2, (50, 3))
    for angles in many:
        # R = R_y(a) R_x(b) R_z(c): scipy's intrinsic "YXZ"
        np.testing.assert_allclose(angles_to_matrix(angles), Rotation.from_euler("YXZ", angles).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(angles_to_matrices(many), Rotation.from_euler("YXZ", many).as_matrix(), atol=1e-12)
    assert angles_to_matrices(np.empty((0, 3))).shape == (0, 3, 3)
