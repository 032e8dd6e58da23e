from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hairfit.errors import ParameterError
from hairfit.fitting import fit_votes
from hairfit.superhelix import SphereBoundary
from hairfit.synthesis import (
    OwnEndConfig,
    RibbonConfig,
    RootConfig,
    SynthesisConfig,
    TailConfig,
    Wisp,
    _interval_schedule,
    _subsets,
    solve_gap,
    synthesize,
)
from tests.hairfit.test_fitting import R, scene  # noqa: F401  (module-scoped fixture reused)


def _arc(n: int = 30) -> np.ndarray:
    t = np.linspace(0, 1.5, n)
    return np.stack([50 * np.cos(t), 50 * np.sin(t), 3 * t], axis=1)


def _line(n: int = 30) -> np.ndarray:
    t = np.linspace(0, 60, n)
    return np.stack([t, -0.5 * t, 0.2 * t], axis=1)


def test_gap_reproduces_a_translated_straight_example() -> None:
    ref = _line()
    moved = ref + np.array([4.0, -2.0, 1.0])
    step = ref[1] - ref[0]
    out = solve_gap(ref, moved[0] - step, moved[-1] + step, alpha=5.0)
    np.testing.assert_allclose(out, moved, atol=1e-6)
    out = solve_gap(ref, None, moved[-1] + step, alpha=5.0)  # one fixed end: the shape is kept
    np.testing.assert_allclose(out, moved, atol=1e-6)


def test_gap_follows_a_curved_example_closely() -> None:
    # Eq. 7's second term penalizes absolute curvature, so a curved example is flattened slightly
    ref = _arc()
    moved = ref + np.array([4.0, -2.0, 1.0])
    out = solve_gap(ref, moved[0] - (ref[1] - ref[0]), moved[-1] + (ref[-1] - ref[-2]), alpha=5.0)
    err = np.linalg.norm(out - moved, axis=1)
    assert err.max() < 1.0
    assert err.max() > 1e-3  # and it is not a copy: the smoothness term acts
    flat = solve_gap(ref, moved[0] - (ref[1] - ref[0]), moved[-1] + (ref[-1] - ref[-2]), alpha=0.0)
    np.testing.assert_allclose(flat, moved, atol=1e-6)  # without it a translation is exact


def test_gap_bridges_inconsistent_ends_smoothly() -> None:
    ref = np.stack([np.arange(20.0), np.zeros(20), np.zeros(20)], axis=1)
    out = solve_gap(ref, np.array([-1.0, 0, 0]), np.array([20.0, 10.0, 0]), alpha=5.0)
    assert np.all(np.diff(out[:, 1]) > 0)  # rises monotonically from 0 to 10
    assert out[0, 1] < 1.0 and out[-1, 1] > 9.0
    second = np.diff(out, 2, axis=0)
    assert np.abs(second).max() < 0.5


def _gap_reference(ref: np.ndarray, before: np.ndarray | None, after: np.ndarray | None, alpha: float) -> np.ndarray:
    """Eq. 7 as a sparse least-squares problem: the two terms' rows stacked, the fixed ends moved to the right,
    the normal equations solved by a general sparse solver (the banded kernel's reference)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    n = len(ref)
    step0 = ref[1] - ref[0] if n > 1 else np.zeros(3)
    step1 = ref[-1] - ref[-2] if n > 1 else np.zeros(3)
    pref = np.concatenate([[ref[0] - step0]] * (before is not None) + [ref] + [[ref[-1] + step1]] * (after is not None))
    m = len(pref)
    d1 = sp.diags([np.ones(m - 1), -np.ones(m - 1)], [0, 1], shape=(m - 1, m))
    blocks, rhs = [d1], [d1 @ pref]
    if m >= 3 and alpha > 0:
        blocks.append(sp.diags([np.ones(m - 2), -2 * np.ones(m - 2), np.ones(m - 2)], [0, 1, 2], shape=(m - 2, m))
                      * np.sqrt(alpha))
        rhs.append(np.zeros((m - 2, 3)))
    a = sp.vstack(blocks).tocsc()
    known = [0] * (before is not None) + [m - 1] * (after is not None)
    values = [v for v in (before, after) if v is not None]
    b = np.concatenate(rhs) - a[:, known] @ np.stack(values)
    au = a[:, np.setdiff1d(np.arange(m), known)]
    return np.asarray(spsolve((au.T @ au).tocsc(), au.T @ b)).reshape(n, 3)


@pytest.mark.parametrize(("n", "ends", "alpha"), [(1, "both", 5.0), (1, "before", 5.0), (2, "after", 5.0), (2, "both", 0.0),
                                                  (7, "both", 5.0), (40, "before", 5.0), (40, "after", 0.5)])
def test_gap_kernel_equals_the_sparse_least_squares_solution(n: int, ends: str, alpha: float) -> None:
    rng = np.random.default_rng(n)
    ref = np.cumsum(rng.normal(size=(n, 3)) * 2.0, axis=0)
    before = ref[0] + rng.normal(size=3) * 5 if ends in ("both", "before") else None
    after = ref[-1] + rng.normal(size=3) * 5 if ends in ("both", "after") else None
    np.testing.assert_allclose(solve_gap(ref, before, after, alpha=alpha), _gap_reference(ref, before, after, alpha),
                               rtol=0, atol=1e-9)


def test_transported_normals_equal_the_step_by_step_projection() -> None:
    from hairfit._synthesis_kernels import transport_normals

    rng = np.random.default_rng(3)
    t = rng.normal(size=(50, 3))
    t[20] = t[19]  # a repeated tangent
    t[30] = [1.0, 0.0, 0.0]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    u = np.cross(t[0], [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    want = [u]
    for i in range(1, len(t)):  # the plain loop it replaces
        v = want[-1] - np.dot(want[-1], t[i]) * t[i]
        want.append(v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else want[-1])
    got = transport_normals(t, u)
    np.testing.assert_allclose(got, np.array(want), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", got, t), 0.0, atol=1e-12)  # normal to each tangent


@pytest.mark.parametrize("seed", range(20))
def test_interval_schedule_is_optimal(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 7
    s = rng.integers(0, 30, n)
    e = s + rng.integers(0, 12, n)
    w = (e - s + 1).astype(float)
    best = 0.0
    for mask in itertools.product([0, 1], repeat=n):
        pick = [i for i in range(n) if mask[i]]
        if all(e[a] < s[b] or e[b] < s[a] for a, b in itertools.combinations(pick, 2)):
            best = max(best, w[pick].sum())
    chosen = _interval_schedule(s, e, w)
    assert w[chosen].sum() == best
    for part in _subsets(s, e):
        assert all(e[a] < s[b] or e[b] < s[a] for a, b in itertools.combinations(part, 2))
    assert set(itertools.chain(*_subsets(s, e))) == set(range(n))


def test_synthesis_roots_on_scalp_outside_head_near_cover(scene) -> None:  # noqa: F811
    examples, cover, _, scalp = scene
    fit = fit_votes(cover, examples, scalp)
    cfg = SynthesisConfig(n_strands=3000)
    boundary = SphereBoundary(radius=R)
    hair, wisps = synthesize(fit.clusters, examples, fit.strands, scalp, boundary=boundary, config=cfg)
    assert hair.n_strands == 3000 and len(wisps) >= len(fit.clusters)
    d_root, _ = cKDTree(scalp).query(hair.roots)
    assert np.percentile(d_root, 99) < 1.0  # rooted on the scalp (pushed out by the clearance at most)
    d, _ = boundary.signed_distance(hair.points)
    assert d.min() >= cfg.roots.clearance - 1e-3  # nothing inside the head
    # the claimed cover strands are explained by the output: most cover samples have hair within 5 mm
    claimed = np.concatenate([c.strands for c in fit.clusters])
    near, _ = cKDTree(hair.points).query(fit.strands.select(np.unique(claimed)).points)
    assert np.median(near) < 5.0


def test_bad_config() -> None:
    with pytest.raises(ParameterError, match=r"n_strands|output strands"):
        SynthesisConfig(n_strands=0)
    with pytest.raises(ParameterError, match="alpha"):
        SynthesisConfig(alpha=-1)
    with pytest.raises(ParameterError, match=r"ribbons\.gap"):
        RibbonConfig(gap=0.0)
    with pytest.raises(ParameterError, match=r"roots\.blend"):
        RootConfig(blend=-1.0)
    with pytest.raises(ParameterError, match=r"own_ends\.joint_gap"):
        OwnEndConfig(joint_gap=float("nan"))


def test_a_wisp_holds_one_joint_root_side_and_tail_per_member() -> None:
    centre = np.zeros((10, 3))
    members = np.zeros((2, 10, 3), dtype=np.float32)
    assert _wisp(centre, members).first.tolist() == [0, 0]
    with pytest.raises(ParameterError, match="one sample index per member"):
        Wisp(centre, np.ones(10, dtype=bool), 2, 0, members, np.array(0), np.array([9, 9]), [np.empty((0, 3))] * 2,
             [None, None])
    with pytest.raises(ParameterError, match="one root side and one tail entry per member"):
        _wisp(centre, members, tails=[None])
    with pytest.raises(ParameterError, match="members of shape"):
        _wisp(centre, np.zeros((2, 9, 3), dtype=np.float32))


def test_roots_are_bent_onto_their_nearest_scalp_sample_over_the_blend_length() -> None:
    from hairfit.strands import StrandSet
    from hairfit.synthesis import _root_and_clear

    scalp = np.stack(np.meshgrid(np.arange(-50.0, 51.0), np.arange(-50.0, 51.0)), axis=-1).reshape(-1, 2)
    scalp = np.column_stack([scalp[:, 0], np.zeros(len(scalp)), scalp[:, 1]])  # the plane y = 0, 1 mm samples
    s = np.arange(0.0, 60.0, 2.0)
    far = np.column_stack([0.2 + s, np.full_like(s, 12.0), 0.3 + 0 * s])  # 12 mm above the scalp, sideways
    near = np.column_stack([10.2 + s, np.full_like(s, 3.0), 5.3 + 0 * s])  # 3 mm above
    cfg = SynthesisConfig()
    out = _root_and_clear(StrandSet.from_list([far, near]), scalp, cKDTree(scalp), None, cfg)
    assert out.counts.tolist() == [len(far), len(near)]  # bent, not lengthened
    for got, given, root in ((out.strand(0), far, [0.0, 0.0, 0.0]), (out.strand(1), near, [10.0, 0.0, 5.0])):
        got = got.astype(np.float64)
        assert np.linalg.norm(got[0] - root) < 1e-6
        # the displacement fades out over roots.blend
        np.testing.assert_allclose(got[s >= cfg.roots.blend], given[s >= cfg.roots.blend], atol=1e-5)
        moved = np.linalg.norm(got - given, axis=1)
        assert (np.diff(moved[s < cfg.roots.blend]) < 0).all()


def test_side_by_side_strands_keep_their_own_wisps() -> None:
    """Two bundles 2.5 mm apart along one example: the default ribbon gap (1 mm) keeps them apart, so each
    wisp centre runs through its own bundle; a 4 mm gap merges them into one ribbon midway between."""
    from hairfit.strands import StrandSet
    from hairfit.synthesis import build_wisps

    example = np.stack([np.zeros(60), -2.0 * np.arange(60), np.zeros(60)], axis=1)  # 2 mm steps, hanging down
    strands = []
    for x0 in (0.0, 2.5):
        for dz in (-0.3, 0.0, 0.3):
            y = -np.arange(10.0, 90.0, 1.0)
            strands.append(np.stack([np.full_like(y, x0), y, np.full_like(y, dz)], axis=1))
    cover = StrandSet.from_counts(np.concatenate(strands).astype(np.float32), [len(s) for s in strands])
    members = np.arange(cover.n_strands)
    wisps = build_wisps(0, example, cover, members, SynthesisConfig())
    assert len(wisps) == 2
    xs = sorted(float(np.median(w.centre[w.matched, 0])) for w in wisps)
    np.testing.assert_allclose(xs, [0.0, 2.5], atol=0.05)
    merged = build_wisps(0, example, cover, members, SynthesisConfig(ribbons=RibbonConfig(gap=4.0)))
    assert len(merged) == 1 and abs(float(np.median(merged[0].centre[merged[0].matched, 0])) - 1.25) < 0.05


def test_a_tail_stops_where_the_hair_around_it_runs_across_it() -> None:
    """A wisp's unmatched tail follows its example through captured hair only while some cover strand
    near it runs along it (``tails.angle``): across short hair lying crosswise it stops; beside hair
    running the same way it goes on."""
    from hairfit.strands import StrandSet
    from hairfit.synthesis import build_wisps

    example = np.stack([np.zeros(60), -2.0 * np.arange(60), np.zeros(60)], axis=1)  # hanging down to y = -118
    own = np.stack([np.zeros(41), -np.arange(10.0, 51.0), np.zeros(41)], axis=1)
    x = np.arange(-20.0, 21.0)
    across = [np.stack([x, np.full_like(x, y), np.zeros_like(x)], axis=1) for y in np.arange(-54.0, -120.0, -3.0)]
    y = -np.arange(54.0, 119.0)
    along = [np.stack([np.full_like(y, 3.0), y, np.zeros_like(y)], axis=1)]

    def tail_end(others: list[np.ndarray], angle: float) -> float:
        cover = StrandSet.from_list([own, *others])
        pts = cover.points.astype(np.float64)
        cfg = SynthesisConfig(tails=TailConfig(angle=angle))
        wisps = build_wisps(0, example, cover, np.array([0]), cfg, cover_tree=cKDTree(pts),
                            cover_tangents=cover.tangents().astype(np.float64))
        assert len(wisps) == 1
        return float(wisps[0].centre[-1, 1])

    assert tail_end(across, 90.0) < -115.0  # the gap test alone: hair is near all the way
    assert -60.0 < tail_end(across, 40.0) < -50.0  # ... but it runs across: stop after the matched part
    assert tail_end(along, 40.0) < -115.0
    with pytest.raises(ParameterError, match=r"tails\.angle"):
        TailConfig(angle=0.0)


class _Floor:
    """The scalp as the plane y = 0 (signed distance y)."""

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return p[:, 1].copy(), np.tile([0.0, 1.0, 0.0], (len(p), 1))


def _lying_wisp(height: float, n_cover: int, flat_mm: float = 150.0):
    """A wisp lying ``height`` mm over the floor for ``flat_mm`` along +x, then hanging down 100 mm (2 mm steps)."""
    x = np.arange(0.0, flat_mm, 2.0)
    flat = np.stack([x, np.full_like(x, height), np.zeros_like(x)], axis=1)
    y = height - np.arange(2.0, 102.0, 2.0)
    hang = np.stack([np.full_like(y, flat_mm), y, np.zeros_like(y)], axis=1)
    centre = np.concatenate([flat, hang])
    n = len(centre)
    members = np.zeros((n_cover, n, 3), dtype=np.float32)
    return _wisp(centre, members)


def _wisp(centre: np.ndarray, members: np.ndarray, first: np.ndarray | None = None, last: np.ndarray | None = None,
          roots: list[np.ndarray] | None = None, tails: list[np.ndarray | None] | None = None) -> Wisp:
    """A wisp along ``centre`` of ``members`` (default: joined at its ends, without own root sides or tails)."""
    n, m = len(centre), len(members)
    return Wisp(centre, np.ones(n, dtype=bool), m, 0, members,
                np.zeros(m, dtype=np.int64) if first is None else np.asarray(first, dtype=np.int64),
                np.full(m, n - 1, dtype=np.int64) if last is None else np.asarray(last, dtype=np.int64),
                [np.empty((0, 3))] * m if roots is None else roots, [None] * m if tails is None else tails)


def test_strands_of_a_wisp_lying_on_the_scalp_root_all_along_its_first_part() -> None:
    """Hair lying on the scalp covers the roots of the hair under it: a wisp of several cover strands
    roots its strands anywhere over its first ``roots.spread`` mm there; a single strand's fit does not."""
    from hairfit.synthesis import synthesize_strands

    scalp = np.stack(np.meshgrid(np.arange(-10.0, 200.0), np.arange(-30.0, 31.0)), axis=-1).reshape(-1, 2)
    scalp = np.column_stack([scalp[:, 0], np.zeros(len(scalp)), scalp[:, 1]])
    cfg = SynthesisConfig(n_strands=400, roots=RootConfig(spread=60.0, reach=6.0), strand_jitter=0.0, fill_bundles=False)
    full = len(_lying_wisp(3.0, 5).centre)
    out = synthesize_strands([_lying_wisp(3.0, 5)], scalp, boundary=None, cfg=cfg, body=_Floor())
    root_x = out.roots[:, 0]
    assert root_x.min() < 3.0 and root_x.max() > 55.0 and root_x.max() < 62.0
    assert 0.35 < (root_x < 30.0).mean() < 0.65  # uniform over the first 60 mm
    counts = out.counts
    assert counts.max() == full and counts.min() >= full - 31  # at most 60 mm (30 steps) shorter
    np.testing.assert_allclose(out.tips, np.broadcast_to(out.tips[0], out.tips.shape), atol=1e-5)  # one tip
    for wisp in (_lying_wisp(3.0, 1), _lying_wisp(12.0, 5)):  # one strand's fit; a wisp 12 mm over the scalp
        same = synthesize_strands([wisp], scalp, boundary=None, cfg=cfg, body=_Floor())
        assert (same.counts == full).all()
    short = synthesize_strands([_lying_wisp(3.0, 5, flat_mm=40.0)], scalp, boundary=None, body=_Floor(),
                               cfg=SynthesisConfig(n_strands=200, roots=RootConfig(spread=60.0, min_strand=130.0),
                                                   fill_bundles=False))
    # 40 + 100 mm: strands start within its first 10 mm (5 steps), never leaving less than min_strand
    n_short = len(_lying_wisp(3.0, 5, flat_mm=40.0).centre)
    assert (short.counts >= n_short - 5).all() and short.counts.min() < n_short


def test_a_wisp_member_takes_its_own_fits_root_side() -> None:
    """The hidden root side of a wisp (scalp to first captured sample) follows each member's own best fit
    where that fit passes the member's first wisp sample; a fit that passes farther than ``own_ends.joint_gap``
    leaves the wisp's own root side."""
    from hairfit.strands import StrandSet
    from hairfit.synthesis import build_wisps

    scalp = np.stack(np.meshgrid(np.arange(-30.0, 31.0), np.arange(-30.0, 31.0)), axis=-1).reshape(-1, 2)
    scalp = np.column_stack([scalp[:, 0], np.zeros(len(scalp)), scalp[:, 1]])  # the plane y = 0
    example = np.stack([np.zeros(60), -2.0 * np.arange(60), np.zeros(60)], axis=1)  # hanging from the scalp
    y = -np.arange(40.0, 101.0)
    cover = StrandSet.from_list([np.stack([np.zeros_like(y), y, np.zeros_like(y)], axis=1)])  # captured from y = -40
    # its own fit comes down from a root 10 mm to the side, then hangs through the captured part
    s = np.linspace(0.0, 1.0, 21)[:, None]
    slant = np.array([10.0, 0.0, 0.0]) * (1 - s) + np.array([0.0, -40.0, 0.0]) * s
    own = np.concatenate([slant, np.stack([np.zeros(30), -40.0 - 2.0 * np.arange(1, 31), np.zeros(30)], axis=1)])
    cfg = SynthesisConfig()
    (wisp,) = build_wisps(0, example, cover, np.array([0]), cfg, scalp_tree=cKDTree(scalp), own=[own])
    assert wisp.first.tolist() == [20] and np.allclose(wisp.centre[0], [0.0, 0.0, 0.0])  # its root side: 40 mm up
    (root,) = wisp.roots
    joint = wisp.centre[20] + wisp.members[0, 20]
    np.testing.assert_allclose(root[0], [10.0, 0.0, 0.0], atol=1e-6)  # starts on the scalp, at the fit's root
    assert len(root) == 20 and np.linalg.norm(root[-1] + (slant[1] - slant[0]) - joint) < 0.5  # and meets the wisp
    far = own + np.array([0.0, 0.0, cfg.own_ends.joint_gap + 2.0])  # never within joint_gap of the joint
    (kept,) = build_wisps(0, example, cover, np.array([0]), cfg, scalp_tree=cKDTree(scalp), own=[far])
    assert len(kept.roots[0]) == 0
    (plain,) = build_wisps(0, example, cover, np.array([0]), cfg, scalp_tree=cKDTree(scalp))  # no own fits
    assert plain.first.tolist() == [20] and len(plain.roots[0]) == 0 and plain.tails == [None]


def test_strands_following_a_member_start_on_its_own_root_side() -> None:
    from hairfit.synthesis import synthesize_strands

    scalp = np.stack(np.meshgrid(np.arange(-10.0, 120.0), np.arange(-20.0, 21.0)), axis=-1).reshape(-1, 2)
    scalp = np.column_stack([scalp[:, 0], np.zeros(len(scalp)), scalp[:, 1]])  # the plane y = 0, 1 mm samples
    n, first = 50, 10
    centre = np.stack([2.0 * np.arange(n), np.full(n, 10.0), np.zeros(n)], axis=1)  # 10 mm over the scalp
    members = np.zeros((2, n, 3), dtype=np.float32)
    members[1, :, 2] = 4.0
    root = np.stack([np.linspace(10.0, 18.0, 5), np.linspace(0.0, 8.0, 5), np.zeros(5)], axis=1)  # from the scalp
    last = 39  # the wisp's last matched sample; its samples 40..49 are its tail
    tail = centre[last] + np.stack([np.zeros(3), np.full(3, -1.0), np.zeros(3)], axis=1) * np.arange(1, 4)[:, None]
    wisp = _wisp(centre, members, [first, first], [last, last], [root, np.empty((0, 3))], [tail, None])
    cfg = SynthesisConfig(n_strands=10, strand_jitter=0.0, roots=RootConfig(spread=0.0), fill_bundles=False, smooth=0.0)
    out = synthesize_strands([wisp], scalp, boundary=None, cfg=cfg)
    assert sorted(out.counts.tolist()) == [5 + (last + 1 - first) + 3] * 5 + [n] * 5
    for i in range(out.n_strands):
        pts = out.strand(i).astype(np.float64)
        if len(pts) == n:  # member 1 has no own root side or tail: the wisp's, bent onto the scalp over root_blend
            np.testing.assert_allclose(pts[0], [0.0, 0.0, 4.0], atol=1e-5)
            np.testing.assert_allclose(pts[20:], centre[20:] + np.array([0.0, 0.0, 4.0]), atol=1e-5)
        else:  # member 0: its own root side, the wisp from its first to its last captured sample, its own tail
            np.testing.assert_allclose(pts[:5], root, atol=1e-5)
            np.testing.assert_allclose(pts[20:-3], centre[first + 15 : last + 1], atol=1e-5)
            np.testing.assert_allclose(pts[-3:], tail, atol=1e-5)
    same = synthesize_strands([_wisp(centre, members)], scalp, boundary=None, cfg=cfg)  # no own ends: the wisp's
    assert (same.counts == n).all()


def test_a_wisp_member_takes_its_own_fits_tail_cut_as_a_wisps_tail_is() -> None:
    from hairfit.strands import StrandSet
    from hairfit.synthesis import build_wisps

    example = np.stack([np.zeros(80), -2.0 * np.arange(80), np.zeros(80)], axis=1)  # hanging straight down
    y = -np.arange(0.0, 101.0)
    cover = StrandSet.from_list([np.stack([np.zeros_like(y), y, np.zeros_like(y)], axis=1)])  # captured to y = -100
    # its own fit runs down through the captured part, swings out to +x, then climbs back (turned against gravity)
    down = np.stack([np.zeros(51), -2.0 * np.arange(51), np.zeros(51)], axis=1)
    t = np.linspace(0.0, np.pi, 40)[1:]
    swing = np.stack([20.0 * np.sin(t / 2) ** 2, -100.0 - 30.0 * np.sin(t), np.zeros_like(t)], axis=1)
    climb = np.arange(-98.0, -79.0, 2.0)
    swing = np.concatenate([swing, np.stack([np.full_like(climb, 20.0), climb, np.zeros_like(climb)], axis=1)])
    own = np.concatenate([down, swing])
    cfg = SynthesisConfig(tails=TailConfig(gap=np.inf))
    (wisp,) = build_wisps(0, example, cover, np.array([0]), cfg, own=[own])
    (tail,) = wisp.tails
    (last,) = wisp.last
    joint = wisp.centre[last] + wisp.members[0, last]
    assert np.allclose(joint, [0.0, -100.0, 0.0], atol=1e-6) and len(wisp.centre) == 80  # the wisp's tail: straight on
    assert np.linalg.norm(tail[0] - joint) < 3.0 and tail[:, 0].max() > 19.0  # its own tail swings out...
    assert tail[-1, 1] <= -100.0 + cfg.tails.rise and tail[:, 1].min() < -125.0  # ... and stops before it climbs back
    stop = np.flatnonzero(swing[:, 1] > -100.0 + cfg.tails.rise)[0]
    np.testing.assert_allclose(tail, swing[:stop], atol=1e-6)
    (far,) = build_wisps(0, example, cover, np.array([0]), cfg,
                         own=[own + np.array([0.0, 0.0, cfg.own_ends.joint_gap + 2.0])])
    assert far.tails == [None]  # a fit that does not pass the member's end leaves the wisp's tail


def _vertical(x: float, y0: float, y1: float, step: float = 1.0) -> np.ndarray:
    y = np.arange(y0, y1 - 1e-9, -step)
    return np.stack([np.full_like(y, x), y, np.zeros_like(y)], axis=1)


def test_a_member_stopping_inside_its_wisp_goes_on_along_its_own_fit_where_that_runs_along_the_hair() -> None:
    """A member captured over part of its wisp's range goes on past its segment's end along its own fit where
    that runs along as much captured hair as the wisp's stretch does, and along the wisp where its fit
    leaves the hair; likewise toward the root."""
    from hairfit.strands import StrandSet
    from hairfit.synthesis import build_wisps

    example = _vertical(0.0, 0.0, -159.0, 2.0)  # 80 samples hanging straight down
    # A captured from y = 0 to -100; B beside it from 0 to -50; C beside it from -50 to -100
    cover = StrandSet.from_list([_vertical(0.0, 0.0, -100.0), _vertical(0.6, 0.0, -50.0), _vertical(-0.6, -50.0, -100.0)])
    tree, tangents = cKDTree(cover.points.astype(np.float64)), cover.tangents().astype(np.float64)
    cfg = SynthesisConfig()
    straight_b, straight_c = _vertical(0.6, 0.0, -159.0, 2.0), _vertical(-0.6, 0.0, -159.0, 2.0)
    out = np.stack([np.arange(30.0) * 1.5, -50.0 - np.arange(30.0) * 1.5, np.zeros(30)], axis=1)  # B's fit leaves at 45°
    away_b = np.concatenate([_vertical(0.6, 0.0, -48.0, 2.0), out + np.array([0.6, 0.0, 0.0])])
    away_c = np.concatenate([out[::-1] * [-1, -1, 1] + [-0.6, -100.0, 0], _vertical(-0.6, -52.0, -159.0, 2.0)])

    def wisp(own: list[np.ndarray]):
        (w,) = build_wisps(0, example, cover, np.array([0, 1, 2]), cfg, cover_tree=tree, cover_tangents=tangents,
                           own=own)
        return w

    w = wisp([_vertical(0.0, 0.0, -159.0, 2.0), straight_b, straight_c])
    assert w.last.tolist() == [50, 25, 50] and w.first.tolist() == [0, 0, 25]  # B's tail and C's root: their own
    (c_root, tail_b) = w.roots[2], w.tails[1]
    np.testing.assert_allclose(c_root, straight_c[:25] + (w.centre[25] + w.members[2, 25] - straight_c[25]), atol=1e-6)
    assert np.linalg.norm(tail_b[0] - (w.centre[25] + w.members[1, 25]) - [0.0, -2.0, 0.0]) < 1e-6
    assert np.ptp(tail_b[:, 0]) < 1e-6 and len(tail_b) >= 25  # straight on down B's own line, into A's hair
    w = wisp([_vertical(0.0, 0.0, -159.0, 2.0), away_b, away_c])
    assert w.last.tolist() == [50, 50, 50] and w.first.tolist() == [0, 0, 0]  # fits leaving the hair: the wisp's
    w = wisp([_vertical(0.0, 0.0, -159.0, 2.0), away_b, straight_c])
    assert w.last[1] == 50 and w.first[2] == 25
    plain = build_wisps(0, example, cover, np.array([0, 1, 2]), cfg, cover_tree=tree, cover_tangents=tangents)[0]
    assert plain.last.tolist() == [50] * 3 and plain.first.tolist() == [0] * 3  # without own fits: the wisp's


def test_strands_take_their_members_own_joints() -> None:
    """Each strand joins its member's own root side and tail at that member's own first / last sample."""
    from hairfit.synthesis import synthesize_strands

    scalp = np.stack(np.meshgrid(np.arange(-10.0, 120.0), np.arange(-20.0, 21.0)), axis=-1).reshape(-1, 2)
    scalp = np.column_stack([scalp[:, 0], np.zeros(len(scalp)), scalp[:, 1]])
    n = 50
    centre = np.stack([2.0 * np.arange(n), np.full(n, 10.0), np.zeros(n)], axis=1)
    members = np.zeros((2, n, 3), dtype=np.float32)
    members[1, :, 2] = 4.0
    root = np.stack([np.linspace(10.0, 18.0, 5), np.linspace(0.0, 8.0, 5), np.zeros(5)], axis=1)
    tails = [centre[i] + np.stack([np.zeros(3), -np.arange(1.0, 4.0), np.zeros(3)], axis=1) for i in (39, 20)]
    dz = np.array([0.0, 0.0, 4.0])  # member 1's offset
    tails[1] = tails[1] + dz
    wisp = _wisp(centre, members, [10, 4], [39, 20], [root, root + dz], tails)
    cfg = SynthesisConfig(n_strands=10, strand_jitter=0.0, roots=RootConfig(spread=0.0), fill_bundles=False, smooth=0.0)
    out = synthesize_strands([wisp], scalp, boundary=None, cfg=cfg)
    assert sorted(out.counts.tolist()) == [5 + 17 + 3] * 5 + [5 + 30 + 3] * 5
    for i in range(out.n_strands):
        pts = out.strand(i).astype(np.float64)
        if len(pts) == 25:  # member 1: its own root side, the wisp from sample 4 to 20, its own tail
            np.testing.assert_allclose(pts[5 + 15 : 5 + 17], centre[19:21] + dz, atol=1e-5)
            np.testing.assert_allclose(pts[-3:], tails[1], atol=1e-5)
        else:
            np.testing.assert_allclose(pts[5 + 20 : 5 + 30], centre[30:40], atol=1e-5)
            np.testing.assert_allclose(pts[-3:], tails[0], atol=1e-5)


def test_root_spread_leaves_a_strand_with_its_own_root_side_on_it() -> None:
    """Strands spread along a wisp's first ``roots.spread`` mm only where their member has no own root side."""
    from hairfit.synthesis import synthesize_strands

    scalp = np.stack(np.meshgrid(np.arange(-10.0, 120.0), np.arange(-20.0, 21.0)), axis=-1).reshape(-1, 2)
    scalp = np.column_stack([scalp[:, 0], np.zeros(len(scalp)), scalp[:, 1]])
    n, first = 50, 10
    centre = np.stack([2.0 * np.arange(n), np.full(n, 10.0), np.zeros(n)], axis=1)
    members = np.zeros((2, n, 3), dtype=np.float32)
    members[1, :, 2] = 4.0
    root = np.stack([np.linspace(10.0, 18.0, 5), np.linspace(0.0, 8.0, 5), np.zeros(5)], axis=1)
    wisp = _wisp(centre, members, [first, first], None, [root, np.empty((0, 3))])
    cfg = SynthesisConfig(n_strands=40, strand_jitter=0.0, roots=RootConfig(spread=60.0), fill_bundles=False)
    out = synthesize_strands([wisp], scalp, boundary=None, cfg=cfg)
    own = np.abs(out.points[out.offsets[:-1] + 1, 2]) < 1e-6  # member 0's strands (member 1 runs at z = 4)
    assert own.sum() == 20 and (out.counts[own] == 5 + n - first).all()  # all on their own root side
    spread = out.counts[~own]
    assert len(np.unique(spread)) > 5 and spread.max() <= n  # member 1's start along the wisp's first 48 mm


def test_low_pass_removes_kinks_keeps_waves_roots_and_tips() -> None:
    from hairfit.strands import StrandSet
    from hairfit.synthesis import low_pass

    rng = np.random.default_rng(3)
    y = -np.arange(0.0, 200.0, 2.0)
    wave = 4.0 * np.sin(2 * np.pi * y / 60.0)  # a 60 mm wave: hair's own shape
    kinks = rng.normal(0.0, 0.5, size=(2, len(y)))  # the cover strands' jitter
    strands = StrandSet.from_list([np.column_stack([kinks[0], y, wave + kinks[1]]),
                                   np.column_stack([np.zeros(3), [0.0, -2.0, -4.0], [0.0, 1.0, 0.0]])])
    out = low_pass(strands, 3.0)
    a, b = strands.strand(0), out.strand(0)
    assert np.array_equal(a[[0, -1]], b[[0, -1]]) and np.array_equal(strands.strand(1)[[0, -1]], out.strand(1)[[0, -1]])
    inner = slice(10, -10)
    assert np.std(b[inner, 0]) < 0.5 * np.std(a[inner, 0])  # the jitter across the wave is mostly gone
    assert np.abs(b[inner, 2] - wave[inner]).max() < 1.0  # ... while the wave stays
    assert low_pass(strands, 0.0) is strands
    with pytest.raises(ParameterError, match="smooth"):
        SynthesisConfig(smooth=-1.0)


def _fits(curves: list[np.ndarray | None]):
    """A PieceFits whose piece k fits example k (``curves[k]`` in place, identity transform); None: no fit."""
    from hairfit.fitting import PieceFits
    from hairfit.strands import StrandSet

    n = len(curves)
    ex = StrandSet.from_list([c if c is not None else np.zeros((2, 3)) for c in curves])
    fits = PieceFits(np.array([k if c is not None else -1 for k, c in enumerate(curves)], dtype=np.int64),
                     np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), np.zeros(n))
    return fits, ex


def test_continued_fits_run_along_the_rest_of_the_cover_strand_then_on_along_its_last_pieces_fit() -> None:
    from hairfit.fitting import split_strands
    from hairfit.strands import StrandSet
    from hairfit.synthesis import continued_fits

    # one cover strand hanging 0 -> -150 mm, bent towards +z below -60 (captured), cut into pieces of <= 60 mm
    y = np.arange(0.0, -150.5, -1.0)
    strand = np.stack([np.zeros_like(y), y, np.where(y < -60.0, 0.6 * (-60.0 - y), 0.0)], axis=1)
    pieces, parent = split_strands(StrandSet.from_list([strand, _vertical(40.0, 0.0, -50.0)]), 60.0)
    assert pieces.n_strands == 4 and parent.tolist() == [0, 0, 0, 1]
    first_end = pieces.strand(0)[-1].astype(np.float64)
    tip = pieces.strand(2)[-1].astype(np.float64)
    # piece 0's own fit goes straight on down past its end (not the way the hair bends); piece 2's own fit
    # follows piece 2 and hangs on 40 mm below the strand's tip; piece 1 has no fit; piece 3's hangs on
    own0 = _vertical(0.0, 0.0, -200.0)
    own2 = np.concatenate([pieces.strand(2).astype(np.float64), tip + _vertical(0.0, 0.0, -40.0)[1:]])
    own3 = _vertical(40.0, 0.0, -90.0)
    fits, ex = _fits([own0, None, own2, own3])
    (c0, c1, c2, c3), seen = continued_fits(fits, pieces, parent, ex, 1.0)
    assert c1 is None and seen[1:] == [-1, -1, -1]  # no fit; strands' last pieces
    # piece 0: its own fit to its end, then the captured bend, then piece 2's fit beyond the tip
    j = int(np.argmin(np.linalg.norm(c0 - first_end, axis=1)))
    assert np.linalg.norm(c0[j] - first_end) < 1e-6 and np.allclose(c0[: j + 1], own0[: j + 1], atol=1e-6)
    d_cover, _ = cKDTree(strand).query(c0[j:])
    k = seen[0]
    assert np.linalg.norm(c0[k] - tip) < 1.0 and d_cover[: k - j + 1].max() < 1.0  # along the captured hair (1 mm samples)
    np.testing.assert_allclose(c0[-1], tip + np.array([0.0, -40.0, 0.0]), atol=1e-6)
    assert np.allclose(np.linalg.norm(np.diff(c0, axis=0), axis=1)[:-1], 1.0, atol=0.05)  # resampled
    # the last piece of a strand keeps its own fit; a strand of one piece too
    np.testing.assert_allclose(c2[-1], tip + np.array([0.0, -40.0, 0.0]), atol=1e-6)
    np.testing.assert_allclose(c3[-1], own3[-1], atol=1e-6)
    with pytest.raises(ParameterError, match="one parent per piece"):
        continued_fits(fits, pieces, parent[:2], ex, 1.0)


def test_a_wisp_member_cut_from_a_longer_cover_strand_goes_on_along_it() -> None:
    from hairfit.fitting import split_strands
    from hairfit.strands import StrandSet
    from hairfit.synthesis import build_wisps, continued_fits

    y = np.arange(0.0, -150.5, -1.0)
    strand = np.stack([np.zeros_like(y), y, np.where(y < -60.0, 0.6 * (-60.0 - y), 0.0)], axis=1)
    pieces, parent = split_strands(StrandSet.from_list([strand]), 60.0)
    example = _vertical(0.0, 0.0, -200.0, step=2.0)  # fitted to piece 0, it runs straight on: off the hair
    own0 = _vertical(0.0, 0.0, -200.0, step=2.0)
    fits, ex = _fits([own0, own0.copy(), own0.copy()])
    cfg = SynthesisConfig()
    cover_tree = cKDTree(pieces.points.astype(np.float64))
    tangents = pieces.tangents().astype(np.float64)
    plain = build_wisps(0, example, pieces, np.array([0]), cfg, cover_tree=cover_tree, cover_tangents=tangents,
                        own=[fits.curve(0, ex)])
    (c0, *_), (seen0, *_) = continued_fits(fits, pieces, parent, ex, cfg.spacing)
    along = build_wisps(0, example, pieces, np.array([0]), cfg, cover_tree=cover_tree, cover_tangents=tangents,
                        own=[c0], own_captured=[seen0])
    # without the exemption the spread rule (40 mm out from the head's axis) cuts the captured bend
    cut = build_wisps(0, example, pieces, np.array([0]), cfg, cover_tree=cover_tree, cover_tangents=tangents,
                      own=[c0])
    assert -cut[0].tails[0][:, 1].min() < 130.0
    (t_plain,), (t_along,) = plain[0].tails, along[0].tails
    # the piece's own fit leaves the bending hair soon after the piece's end; the continued one runs along it
    # to the strand's tip (150 mm), where the hair ends and the tail is cut
    reach_plain = 0.0 if t_plain is None else -t_plain[:, 1].min()
    assert reach_plain < 85.0
    assert t_along is not None and -t_along[:, 1].min() > 140.0
    d = cKDTree(strand).query(t_along)[0]
    on = t_along[:, 1] >= -150.0
    assert d[on].max() < 1.0 and d.max() <= cfg.tails.gap + 1.0  # beyond the tip: its last piece's fit, cut as a tail
