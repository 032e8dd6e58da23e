"""The voting fitting's pieces and compiled kernels: split_strands, mean-shift, mode extraction, the direct
baseline and the per-strand errors used for database selection."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hairfit import _fit_kernels as kern
from hairfit.fitting import FitConfig, _cluster_votes, fit_direct, split_strands, strand_errors, vote_index
from hairfit.strands import StrandSet
from tests.hairfit.test_fitting import R, scene  # noqa: F401  (module-scoped fixture reused)

PERIOD = 2 * np.pi * FitConfig().rotation_scale
SIGMA = FitConfig().sigma


def _line(start: np.ndarray, direction: np.ndarray, length: float, spacing: float = 1.0) -> np.ndarray:
    s = np.arange(0.0, length + 1e-9, spacing)
    d = np.asarray(direction, dtype=np.float64)
    return np.asarray(start, dtype=np.float64) + s[:, None] * d / np.linalg.norm(d)


# --------------------------------------------------------------------------------------------- split_strands


def test_split_strands_cuts_long_strands_into_overlapping_pieces() -> None:
    long = _line([0, 0, 0], [0, -1, 0], 130.0)  # 131 samples, 130 mm
    short = _line([5, 0, 0], [1, 0, 0], 40.0)
    two = np.array([[0.0, 0, 0], [0.0, 0, 200.0]])  # one long segment cannot be cut
    pieces, parent = split_strands(StrandSet.from_list([long, short, two]), 60.0)
    np.testing.assert_array_equal(parent, [0, 0, 0, 1, 2])  # ceil(130 / 60) = 3 pieces, then 1 and 1
    assert (pieces.counts >= 2).all()
    assert (pieces.lengths()[:4] <= 60.0 + 1.0).all()  # at most max_length (plus one sample step)
    # the pieces of a strand share their boundary samples and together are the strand, in order
    a, b, c = (pieces.strand(i).astype(np.float64) for i in range(3))
    np.testing.assert_array_equal(a[-1], b[0])
    np.testing.assert_array_equal(b[-1], c[0])
    np.testing.assert_allclose(np.concatenate([a, b[1:], c[1:]]), long, atol=1e-5)
    np.testing.assert_allclose(pieces.strand(3), short, atol=1e-5)
    np.testing.assert_allclose(pieces.strand(4), two, atol=1e-5)


def test_split_strands_keeps_short_strands_whole() -> None:
    strands = StrandSet.from_list([_line([0, 0, i], [0, -1, 0], 20.0 + i) for i in range(5)])
    pieces, parent = split_strands(strands, 60.0)
    np.testing.assert_array_equal(parent, np.arange(5))
    assert pieces.equals(strands)


# --------------------------------------------------------------------------------------------- mean-shift


def _shift(x: np.ndarray, example: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    order, ukeys, ustart = vote_index(x, example, SIGMA)
    xs = np.ascontiguousarray(x[order])
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return kern.mean_shift(xs, np.ones(len(xs), dtype=np.bool_), ukeys, ustart, rank[seeds], example[order].astype(np.int64),
                           SIGMA, PERIOD, 30)


@pytest.mark.parametrize("yaw", [3.0, 0.5 * PERIOD - 0.3])  # an ordinary yaw, and one at the wrap-around
def test_mean_shift_converges_to_the_known_mode(yaw: float) -> None:
    rng = np.random.default_rng(1)
    mode = np.array([10.0, -20.0, 30.0, yaw, -2.0, 1.0])
    blob = mode + rng.normal(scale=0.8, size=(400, 6))
    blob[:, 3] = kern_wrap(blob[:, 3])
    noise = rng.uniform(-30, 30, size=(300, 6))
    other = mode + rng.normal(scale=0.8, size=(400, 6)) + [3.0, 0, 0, 0, 0, 0]  # another example, nearby: kept apart
    x = np.concatenate([blob, noise, other])
    example = np.concatenate([np.zeros(700, np.int64), np.ones(400, np.int64)])
    seeds = np.array([0, 1, 2, 3])
    modes = _shift(x, example, seeds)
    err = modes - mode
    err[:, 3] = kern_wrap(err[:, 3])
    assert np.abs(err).max() < 0.3, modes


def kern_wrap(v: np.ndarray) -> np.ndarray:
    return v - PERIOD * np.floor(v / PERIOD + 0.5)


# --------------------------------------------------------------------------------------------- extraction


def _two_wisps(rng: np.random.Generator):
    """Two examples, two wisps of 6 pieces each (pieces of the examples moved by T_A / T_B), and a stray
    piece far away; votes: 5 per piece near its wisp's transform, plus wrong votes scattered elsewhere."""
    ex0 = _line([0, 0, 0], [0, -1, 0], 100.0, 4.0)
    t = np.linspace(0, 100, 26)
    ex1 = np.stack([15 * np.sin(t / 12), -t, 15 * np.cos(t / 12) - 15], axis=1)
    examples = StrandSet.from_list([ex0, ex1])
    t_a, t_b, t_c = np.array([100.0, 50, 0]), np.array([-100.0, 50, 0]), np.array([0.0, 300, 0])
    strands, votes, ex, owner = [], [], [], []
    for group, (curve, tr) in enumerate(((ex0, t_a), (ex1, t_b))):
        for _ in range(6):
            a = int(rng.integers(0, 8))
            strands.append(curve[a : a + 15] + tr + rng.normal(scale=0.3, size=3))
            owner.append(group)
    strands.append(ex0[:10] + t_c)
    owner.append(2)
    for group in owner:
        e, tr = ((0, t_a), (1, t_b), (0, t_c))[group]
        for _ in range(5):
            votes.append(np.concatenate([tr + rng.normal(scale=0.3, size=3), rng.normal(scale=0.05, size=3)]))
            ex.append(e)
            votes.append(np.concatenate([rng.uniform(-200, 200, 3), rng.uniform(-20, 20, 3)]))  # a wrong vote
            ex.append(int(rng.integers(0, 2)))
    vote_strand = np.repeat(np.arange(len(owner)), 10)
    return examples, StrandSet.from_list(strands), np.array(owner), np.array(votes), np.array(ex), vote_strand, (t_a, t_b)


def test_extraction_claims_each_wisp_with_its_example() -> None:
    examples, cover, owner, x, ex, vote_strand, (t_a, t_b) = _two_wisps(np.random.default_rng(2))
    clusters, claimed, stats = _cluster_votes(x, ex, vote_strand, cover, examples, FitConfig())
    assert claimed.all()
    by_example_size = {(c.example, c.strands.size): c for c in clusters}
    a, b = by_example_size[(0, 6)], by_example_size[(1, 6)]
    np.testing.assert_array_equal(np.sort(a.strands), np.flatnonzero(owner == 0))
    np.testing.assert_array_equal(np.sort(b.strands), np.flatnonzero(owner == 1))
    np.testing.assert_allclose(a.translation, t_a, atol=0.6)
    np.testing.assert_allclose(b.translation, t_b, atol=0.6)
    members = np.concatenate([c.strands for c in clusters])
    assert np.unique(members).size == members.size == cover.n_strands  # every piece in exactly one cluster
    assert stats["active_votes_left"] < len(x)


def test_extraction_with_no_votes_claims_nothing() -> None:
    examples, cover, _, x, ex, vote_strand, _ = _two_wisps(np.random.default_rng(3))
    clusters, claimed, _ = _cluster_votes(x[:0], ex[:0], vote_strand[:0], cover, examples, FitConfig())
    assert clusters == [] and not claimed.any()


def test_min_cluster_strands_rejects_small_modes() -> None:
    examples, cover, owner, x, ex, vote_strand, _ = _two_wisps(np.random.default_rng(4))
    clusters, claimed, _ = _cluster_votes(x, ex, vote_strand, cover, examples, FitConfig(min_cluster_strands=2))
    assert all(c.strands.size >= 2 for c in clusters)
    assert not claimed[owner == 2].any()  # the stray piece alone cannot make a cluster
    assert claimed[owner < 2].all()


# --------------------------------------------------------------------------------------------- direct / errors


def test_direct_fits_meet_eq4_and_pick_the_curly_example(scene) -> None:  # noqa: F811
    examples, cover, labels, scalp = scene
    res = fit_direct(cover, examples, scalp)
    assert res.strands.n_strands == res.parent.size and len(res.clusters) > 0.5 * res.strands.n_strands
    curly_votes = []
    for c in res.clusters:
        piece = res.strands.strand(int(c.strands[0])).astype(np.float64)
        d, _ = cKDTree(c.transformed(examples)).query(piece)
        assert np.mean(d**2) <= FitConfig().threshold + 1e-6  # Eq. 4 with the nearest-sample matching of Eq. 3
        curly_votes.append((labels[res.parent[c.strands[0]]], c.example == 1))
    pairs = np.array(curly_votes)
    assert pairs[pairs[:, 0] == 1, 1].mean() > 0.8  # curly pieces are explained by the curly example
    assert pairs[pairs[:, 0] == 0, 1].mean() < 0.2


def test_strand_errors_are_small_for_exact_pieces_and_capping_only_drops_fits(scene) -> None:  # noqa: F811
    examples, _, _, scalp = scene
    # rigidly placed pieces of the straight example, rooted on the scalp: an exact fit exists
    base = examples.strand(0).astype(np.float64)
    exact = [base[5:40] @ np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]).T
             for a in (0.3, 1.7, -2.0)]
    rng = np.random.default_rng(0)
    junk = [rng.uniform(-150, 150, size=(12, 3))]
    cover = StrandSet.from_list(exact + junk)
    full = strand_errors(cover, examples, scalp)
    capped = strand_errors(cover, examples, scalp, cap=4.0)
    assert full.shape == (4,)
    # exact pieces meet Eq. 4 (what is left is the 4 mm sampling of both curves and the drawn root's pull)
    assert (full[:3] <= FitConfig().threshold).all()
    assert full[3] > 4 * FitConfig().threshold
    assert (capped >= full - 1e-9).all()  # the cap only abandons fits, so the minimum can only grow
    np.testing.assert_allclose(capped[:3], full[:3], atol=1e-9)


def test_strand_errors_take_the_worst_piece(scene) -> None:  # noqa: F811
    examples, _, _, scalp = scene
    base = examples.strand(0).astype(np.float64)[5:40]
    rng = np.random.default_rng(1)
    bent = np.concatenate([base, base[-1] + np.cumsum(rng.normal(scale=6.0, size=(40, 3)), axis=0)])
    cfg = FitConfig(max_piece_length=60.0)
    whole = strand_errors(StrandSet.from_list([bent]), examples, scalp, config=cfg)
    first = strand_errors(StrandSet.from_list([base]), examples, scalp, config=cfg)
    assert whole[0] > first[0]


# --------------------------------------------------------------------------------------------- ICP internals


def _horn(h: np.ndarray) -> np.ndarray:
    """Horn's symmetric, traceless 4×4 matrix of a cross-covariance ``h`` (3×3)."""
    (sxx, sxy, sxz), (syx, syy, syz), (szx, szy, szz) = h
    return np.array([[sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
                     [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
                     [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
                     [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz]])


@pytest.mark.parametrize("case", ["general", "collinear", "exact", "zero"])
def test_top_eigenvector_equals_lapack(case: str) -> None:
    rng = np.random.default_rng(["general", "collinear", "exact", "zero"].index(case))
    for _ in range(50):
        src = rng.normal(size=(12, 3)) * 10
        if case == "collinear":  # the spin about the line is free: the top eigenvalue is (nearly) double
            src = np.outer(rng.normal(size=12), rng.normal(size=3)) + 1e-7 * rng.normal(size=(12, 3))
        rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        rot *= np.linalg.det(rot)
        dst = src @ rot.T + (0 if case == "exact" else rng.normal(size=(12, 3)))
        h = (src - src.mean(0)).T @ (dst - dst.mean(0))
        n = _horn(h) if case != "zero" else np.zeros((4, 4))
        q0 = rng.normal(size=4)
        q0 /= np.linalg.norm(q0)
        q = q0.copy()
        kern._top_eigvec(n.copy(), q, np.empty((4, 4)))
        w, v = np.linalg.eigh(n)
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and q @ q0 >= 0  # unit, and the sign agreeing with q0
        if case in ("collinear", "zero"):  # any unit vector of the top eigenspace
            assert q @ n @ q >= w[-1] - 1e-9 * max(1.0, abs(w).max())
        else:
            np.testing.assert_allclose(abs(q @ v[:, -1]), 1.0, atol=1e-10)


def test_nearest_is_the_first_minimum_of_a_full_scan() -> None:
    rng = np.random.default_rng(0)
    src = np.round(rng.normal(size=(40, 3)) * 3)  # integer points: exact ties happen
    r = np.eye(3)
    p = np.empty((3, 40))
    kern._rotate(src, 0, 40, r, p)
    dist = np.empty(40)
    for _ in range(200):
        x = np.round(rng.normal(size=3) * 3)
        lo, hi = sorted(rng.integers(0, 41, size=2))
        if hi == lo:
            continue
        d = ((src[lo:hi] - x) ** 2).sum(axis=1)
        bd, bj = kern._nearest(p, lo, hi, x[0], x[1], x[2], dist)
        assert bd == d.min() and bj == lo + int(np.argmin(d))


def _icp_reference(target: np.ndarray, src: np.ndarray, th: float, n_iter: int, pull: float) -> tuple[float, int]:
    """Point-to-point ICP as the kernel's documentation states it, in plain numpy (eigh for Horn's rotation)."""
    m, ne = len(target), len(src)
    r = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    j = int(np.argmin(((src @ r.T - target[-1]) ** 2).sum(1)))
    t = target[-1] - r @ src[j]
    corr = np.zeros(m, dtype=np.int64)
    it = 0
    while True:
        moved = src @ r.T + t
        d2 = ((target[:, None] - moved[None]) ** 2).sum(axis=2)
        if it % 10:
            idx = np.arange(ne)[None, :]
            d2 = np.where(np.abs(idx - corr[:, None]) <= kern.WINDOW, d2, np.inf)
        new = np.argmin(d2, axis=1)
        changed = it == 0 or bool((new != corr).any())
        corr = new
        e_val = float(d2[np.arange(m - 1), corr[:-1]].sum())
        it += 1
        if it >= n_iter or not changed:
            return e_val, it
        pairs = src[corr]
        cs, cd = pairs.mean(0), target.mean(0)
        h = (pairs - cs).T @ (target - cd)
        h += (pull * ((pairs - cs) ** 2).sum() + 1e-12) * r.T
        q = np.linalg.eigh(_horn(h))[1][:, -1]
        w, x, y, z = q
        r = np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])
        t = cd - r @ cs


def test_icp_fits_equal_a_plain_numpy_icp(scene) -> None:  # noqa: F811
    examples, cover, _, _ = scene
    e_rs = examples.resample(spacing=4.0)
    c_rs = split_strands(cover.resample(spacing=4.0), 60.0)[0].select(np.arange(0, 40, 7))
    rng = np.random.default_rng(0)
    roots = c_rs.roots[:, None, :].astype(np.float64) + rng.normal(scale=8.0, size=(c_rs.n_strands, 2, 3))
    jitter = rng.uniform(-np.pi, np.pi, size=roots.shape[:2])
    az = np.arctan2(*(e_rs.tips - e_rs.roots).astype(np.float64)[:, [0, 2]].T)
    e_pts = np.ascontiguousarray(e_rs.points, dtype=np.float64)
    err, _, _, _, iters = kern.icp_fits(np.ascontiguousarray(c_rs.points, dtype=np.float64), c_rs.offsets, roots, jitter,
                                        e_pts, e_rs.offsets, az, np.full(e_rs.n_strands, 1e9), 30, 1e9, np.zeros(0, np.int64),
                                        np.zeros(0), 1e-3, kern.MODE_VOTES, 10.0, 1,
                                        np.ones(e_rs.n_strands))
    n_k, n_e = roots.shape[1], e_rs.n_strands
    total_iters = np.zeros(c_rs.n_strands, dtype=np.int64)
    for ci in range(c_rs.n_strands):
        piece = c_rs.strand(ci).astype(np.float64)
        for kk in range(n_k):
            target = np.vstack([piece, roots[ci, kk]])
            th = np.arctan2(roots[ci, kk, 0], roots[ci, kk, 2]) - az
            for ei in range(n_e):
                want, used = _icp_reference(target, e_rs.strand(ei).astype(np.float64), th[ei] + jitter[ci, kk], 30, 1e-3)
                total_iters[ci] += used
                np.testing.assert_allclose(err[(ci * n_k + kk) * n_e + ei], want, rtol=1e-8, atol=1e-9)
    np.testing.assert_array_equal(iters, total_iters)


# --------------------------------------------------------------------------------------------- bounds


@pytest.mark.slow
def test_kernels_stay_in_bounds(tmp_path: Path) -> None:
    """Every kernel path under NUMBA_BOUNDSCHECK=1 (a fresh cache), edge cases included: a one-sample cover
    strand, a strand far outside the head, a two-sample example."""
    script = textwrap.dedent("""
        import numpy as np
        from hairfit.fitting import FitConfig, fit_direct, fit_votes, strand_errors
        from hairfit.strands import StrandSet
        rng = np.random.default_rng(0)
        v = rng.normal(size=(4000, 3)); v /= np.linalg.norm(v, axis=1, keepdims=True); scalp = 95 * v[v[:, 1] > -0.3]
        s = np.linspace(0, 120, 40)
        ex = StrandSet.from_list([np.stack([0 * s, 95 - s, 0 * s], 1), np.array([[0.0, 95, 0], [0.0, 90, 0]]),
                                  np.stack([10 * np.sin(s / 9), 95 - s, 10 * np.cos(s / 9)], 1)])
        cover = StrandSet.from_list([np.stack([0 * s[:20] + 3, 97 - s[:20], 0 * s[:20]], 1), np.array([[1.0, 96, 2]]),
                                     np.array([[5000.0, 0, 0], [5004.0, 0, 0]]), np.stack([s, 50 + 0 * s, 90 + 0 * s], 1)])
        cfg = FitConfig(max_piece_length=30.0, icp_iterations=12)
        r = fit_votes(cover, ex, scalp, config=cfg)
        d = fit_direct(cover, ex, scalp, config=cfg)
        e = strand_errors(cover, ex, scalp, config=cfg, cap=4.0)
        assert r.parent.size == r.strands.n_strands and e.shape == (4,)
        print("ok", len(r.clusters), len(d.clusters))
    """)
    # no LLVM optimisation: the check needs correct code, not fast code, and compiles in half the time
    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_OPT": "0", "NUMBA_CACHE_DIR": str(tmp_path)}
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", script], cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("ok")
