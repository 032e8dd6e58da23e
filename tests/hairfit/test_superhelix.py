"""Super-Helix kinematics, energy gradient and statics (hairfit.superhelix)."""

from __future__ import annotations

import numpy as np
import pytest

from hairfit.errors import ParameterError
from hairfit.strands import StrandSet
from hairfit.superhelix import (
    CylinderBoundary,
    NoBoundary,
    SphereBoundary,
    SuperHelixConfig,
    _element_functions,
    energy_and_gradient,
    forward,
    initial_frame,
    numba_energy,
    solve_statics,
)
from tests.hairfit.statics_oracle import scipy_statics

NO_FORCES = SuperHelixConfig(gravity_weight=0.0, collision_weight=0.0)


def closed_form_helix(s: np.ndarray, natural: np.ndarray, frame0: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Independent helix formula: t rotates about the constant world Darboux vector Ω = F0 ω."""
    omega = frame0 @ natural
    w = np.linalg.norm(omega)
    a = omega / w
    t0 = frame0[:, 2]
    along = (t0 @ a) * a
    perp = t0 - along
    return root + np.outer(s, along) + np.outer(np.sin(w * s) / w, perp) + np.outer((1.0 - np.cos(w * s)) / w, np.cross(a, perp))


def rk4_centreline(
    q: np.ndarray, length: float, frame0: np.ndarray, root: np.ndarray, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force integration of Eq. 1 (dF/ds = F [ω]×, dr/ds = t) — the reference for the closed form."""
    n = q.shape[0]
    h = length / steps
    F, r = frame0.copy(), root.astype(float).copy()
    out = [r.copy()]

    def skew(v: np.ndarray) -> np.ndarray:
        return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])

    for i in range(steps):
        w = skew(q[min(int((i + 0.5) * h / (length / n)), n - 1)])
        k1f, k1r = F @ w, F[:, 2]
        F2 = F + 0.5 * h * k1f
        k2f, k2r = F2 @ w, F2[:, 2]
        F3 = F + 0.5 * h * k2f
        k3f, k3r = F3 @ w, F3[:, 2]
        F4 = F + h * k3f
        k4f, k4r = F4 @ w, F4[:, 2]
        F = F + h / 6 * (k1f + 2 * k2f + 2 * k3f + k4f)
        r = r + h / 6 * (k1r + 2 * k2r + 2 * k3r + k4r)
        out.append(r.copy())
    return np.asarray(out), F


# ----------------------------------------------------------------------------- kinematics
def test_element_functions_series_and_closed_forms_agree_and_derivatives_match() -> None:
    u = np.array([10.0, 10.0, 10.0, 40.0])
    x = np.array([0.0024, 0.0026, 0.01, 1e-3])  # u²x on both sides of the series switch (0.25)
    fs, ds = _element_functions(u, x)
    h = 1e-9
    fp, _ = _element_functions(u, x + h)
    fm, _ = _element_functions(u, x - h)
    for p in range(1, 5):
        np.testing.assert_allclose(ds[p], (fp[p] - fm[p]) / (2 * h), rtol=1e-5)
    th = u * np.sqrt(x)
    np.testing.assert_allclose(fs[1], np.sin(th) / np.sqrt(x), rtol=1e-12)
    np.testing.assert_allclose(fs[2], (1 - np.cos(th)) / x, rtol=1e-10)
    # straight element: exact limits
    f0, _ = _element_functions(np.array([7.0]), np.array([0.0]))
    np.testing.assert_allclose([f0[1][0], f0[2][0], f0[3][0], f0[4][0]], [7.0, 49 / 2, 343 / 6, 2401 / 24])


def test_closed_form_centreline_matches_rk4_integration_of_eq1(rng: np.random.Generator) -> None:
    q = rng.normal(0, 0.05, (4, 3))
    q[1] = 0.0  # a straight element inside
    frame0 = initial_frame(1.1)
    root = np.array([0.0, 95.0, 0.0])
    pts, frames = forward(q[None], lengths=np.array([120.0]), frame0=frame0, root=root, samples_per_element=6)
    ref, ref_frame = rk4_centreline(q, 120.0, frame0[0], root, steps=24 * 40)
    np.testing.assert_allclose(pts[0], ref[::40], atol=1e-6)
    np.testing.assert_allclose(frames[0, -1], ref_frame, atol=1e-8)
    for f in frames[0]:
        np.testing.assert_allclose(f.T @ f, np.eye(3), atol=1e-12)


def test_initial_frame_rotates_about_fixed_tangent_at_80_degrees() -> None:
    f = initial_frame(np.array([0.0, 0.7]))
    for m in f:
        np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-12)
        assert np.linalg.det(m) == pytest.approx(1.0)
        assert np.degrees(np.arccos(m[1, 2])) == pytest.approx(80.0)
    np.testing.assert_allclose(f[0][:, 2], f[1][:, 2])
    np.testing.assert_allclose(f[1][:, 0], np.cos(0.7) * f[0][:, 0] + np.sin(0.7) * f[0][:, 1], atol=1e-12)


# ----------------------------------------------------------------------------- energy and gradient
@pytest.mark.parametrize("boundary", [NoBoundary(), SphereBoundary(95.0), CylinderBoundary(90.0)], ids=type)
def test_gradient_matches_finite_differences(rng: np.random.Generator, boundary) -> None:
    s, n = 3, 5
    q = rng.normal(0, 0.04, (s, n, 3))
    q[0, 1] *= 1e-4  # nearly straight element (series branch)
    lengths = np.array([120.0, 260.0, 380.0])
    kw = {"lengths": lengths, "frame0": initial_frame(rng.uniform(0, 2 * np.pi, s)), "natural": (0.03, 0.0, 0.01),
          "stiffness": np.array([1.0, 1.5, 2.0]), "boundary": boundary,
          "config": SuperHelixConfig(n_elements=n, gravity_weight=4.1e-3)}  # fmt: skip
    e, g, parts = energy_and_gradient(q, **kw)
    if not isinstance(boundary, NoBoundary):
        assert parts["collision"].max() > 0  # the check covers the collision term too
    h = 1e-6
    num = np.zeros_like(q)
    for idx in np.ndindex(q.shape):
        qp, qm = q.copy(), q.copy()
        qp[idx] += h
        qm[idx] -= h
        num[idx] = (energy_and_gradient(qp, **kw)[0][idx[0]] - energy_and_gradient(qm, **kw)[0][idx[0]]) / (2 * h)
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-6 * np.abs(g).max())
    # the compiled kernel is the same function
    e2, g2, pen2, _ = numba_energy(q, **kw)
    np.testing.assert_allclose(e2, e, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g2, g, rtol=1e-10, atol=1e-10 * np.abs(g).max())
    np.testing.assert_allclose(pen2, parts["penetration"], atol=1e-12)


def test_gravity_energy_is_the_exact_integral() -> None:
    """E_g = -B ∫ g·(r(s) - r(0)) ds (closed form) against a fine trapezoid rule on the centreline."""
    q = np.array([[[0.03, -0.01, 0.02], [0.0, 0.05, -0.01], [0.08, 0.0, 0.0]]])
    cfg = SuperHelixConfig(n_elements=3, samples_per_element=2000, collision_weight=0.0)
    kw = {"lengths": np.array([150.0]), "frame0": initial_frame(0.4), "natural": q[0, 0], "stiffness": 1.0}
    _, _, parts = energy_and_gradient(q, config=cfg, **kw)
    pts, _ = forward(q, lengths=[150.0], frame0=initial_frame(0.4), root=[0, 95.0, 0], samples_per_element=2000)
    y = pts[0, :, 1] - 95.0
    ds = 150.0 / (y.size - 1)
    expect = 4.1e-5 * np.sum((y[1:] + y[:-1]) / 2) * ds
    assert parts["gravity"][0] == pytest.approx(expect, rel=1e-6)


def test_boundary_signed_distance_and_gradient() -> None:
    pts = np.array([[0, 100.0, 0], [0, 90.0, 0], [100.0, -50, 0], [30.0, -200, 40.0], [60, 10.0, -20]])
    d_s, _ = SphereBoundary(95.0).signed_distance(pts)
    d_c, _ = CylinderBoundary(95.0).signed_distance(pts)
    np.testing.assert_allclose(d_s[:2], [5.0, -5.0])
    np.testing.assert_allclose(d_c[:3], [5.0, -5.0, 5.0])
    assert d_c[3] == pytest.approx(50.0 - 95.0)
    for b in (SphereBoundary(95.0), CylinderBoundary(95.0)):
        d, g = b.signed_distance(pts)
        h = 1e-6
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            num = (b.signed_distance(pts + e)[0] - b.signed_distance(pts - e)[0]) / (2 * h)
            np.testing.assert_allclose(g[:, k], num, atol=1e-6)
    # continuity across the equator of the extruded sphere
    eq = np.array([[70.0, 1e-9, 10.0], [70.0, -1e-9, 10.0]])
    d, g = CylinderBoundary(95.0).signed_distance(eq)
    np.testing.assert_allclose(d[0], d[1], atol=1e-8)
    np.testing.assert_allclose(g[0], g[1], atol=1e-8)


# ----------------------------------------------------------------------------- statics: physics
@pytest.mark.parametrize("natural", [(0.03, 0.0, 0.0), (0.05, 0.0, 0.02), (0.02, 0.01, -0.03)])
def test_without_gravity_and_collision_the_natural_helix_is_returned(natural) -> None:
    natural = np.asarray(natural)
    phi = np.array([0.0, 1.3, 4.0])
    lengths = np.array([100.0, 230.0, 400.0])
    frame0 = initial_frame(phi)
    res = solve_statics(lengths=lengths, frame0=frame0, natural=natural, stiffness=1.0, config=NO_FORCES)
    assert res.converged.all()
    np.testing.assert_allclose(res.q, np.broadcast_to(natural, res.q.shape), atol=1e-8)
    root = np.array([0.0, 95.0, 0.0])
    for i in range(3):
        s = np.linspace(0, lengths[i], res.points.shape[1])
        np.testing.assert_allclose(res.points[i], closed_form_helix(s, natural, frame0[i], root), atol=1e-5)
    # and the polyline has the helix's curvature and torsion
    strands = StrandSet.from_list(list(res.points))
    kappa = np.hypot(natural[0], natural[1])
    inner = np.concatenate([np.arange(o + 2, e - 2) for o, e in zip(strands.offsets[:-1], strands.offsets[1:], strict=True)])
    np.testing.assert_allclose(strands.curvature()[inner], kappa, rtol=0.01)
    if kappa > 0 and abs(natural[2]) > 0:
        np.testing.assert_allclose(strands.torsion()[inner[:-1]], natural[2], rtol=0.05, atol=1e-3)


def test_very_stiff_strands_keep_their_natural_shape() -> None:
    phi = np.array([0.0, 2.0, 3.5])
    lengths = np.array([150.0, 300.0, 400.0])
    frame0 = initial_frame(phi)
    natural = np.array([0.04, 0.0, 0.0])
    res = solve_statics(lengths=lengths, frame0=frame0, natural=natural, stiffness=1e5, boundary=NoBoundary())
    ref = solve_statics(lengths=lengths, frame0=frame0, natural=natural, stiffness=1.0, config=NO_FORCES)
    assert np.abs(res.points - ref.points).max() < 0.5
    soft = solve_statics(lengths=lengths, frame0=frame0, natural=natural, stiffness=1.0, boundary=NoBoundary())
    assert np.abs(soft.points - ref.points).max() > 20.0  # gravity matters for a normal strand


@pytest.mark.parametrize("boundary", [NoBoundary(), CylinderBoundary(95.0)], ids=type)
def test_very_soft_long_strands_hang(boundary) -> None:
    phi = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    res = solve_statics(lengths=np.full(6, 400.0), frame0=initial_frame(phi), natural=(0.03, 0.0, 0.0), stiffness=0.02,
                        boundary=boundary)  # fmt: skip
    drop = res.points[:, 0, 1] - res.points[:, -1, 1]
    assert (drop > 0.8 * 400.0).all(), drop
    assert res.parts["penetration"].max() < 0.5


def test_energy_never_increases_and_no_deep_penetration() -> None:
    phi = np.repeat(np.linspace(0, 2 * np.pi, 6, endpoint=False), 3)
    lengths = np.tile([100.0, 150.0, 140.0], 6)
    frame0 = initial_frame(phi)
    for boundary in (SphereBoundary(95.0), CylinderBoundary(95.0)):
        res = solve_statics(lengths=lengths, frame0=frame0, natural=(0.06, 0, 0), stiffness=1.0, boundary=boundary)
        assert res.history.shape[1] == len(lengths)
        assert (np.diff(res.history, axis=0) <= 0).all()
        assert res.history[-1] == pytest.approx(res.energy)
        assert res.parts["penetration"].max() < 0.5
        # a strand whose natural curl points into the head does touch it
        assert res.parts["collision"].max() > 0


@pytest.mark.slow
def test_solver_agrees_with_the_scipy_oracle() -> None:
    lengths = np.array([100.0, 150.0, 140.0])
    kw = {"lengths": lengths, "frame0": initial_frame([0.0, 0.0, 1.0]), "natural": (0.03, 0, 0), "stiffness": 2.0,
          "boundary": SphereBoundary(95.0)}  # fmt: skip
    sp_energy, sp_history = scipy_statics(**kw)
    ref = solve_statics(**kw)
    assert (np.diff(sp_history.sum(axis=1)) <= 1e-12).all()
    np.testing.assert_allclose(sp_energy, ref.energy, atol=1e-5)


def test_phi_changes_the_result_and_equal_phi_is_deterministic() -> None:
    phi = np.array([0.3, 0.3, 2.5, 0.3 + 2 * np.pi])
    kw = {"lengths": np.full(4, 250.0), "natural": (0.04, 0.0, 0.0), "stiffness": 1.5, "boundary": CylinderBoundary()}
    res = solve_statics(frame0=initial_frame(phi), **kw)
    assert np.array_equal(res.points[0], res.points[1])
    np.testing.assert_allclose(res.points[0], res.points[3], atol=0.01)  # same start up to rounding: same minimum
    assert np.abs(res.points[0] - res.points[2]).max() > 2.0
    assert np.abs(res.frames[0, 0] - res.frames[2, 0]).max() > 0.5  # the initial frame is rotated
    again = solve_statics(frame0=initial_frame(phi), **kw)
    assert np.array_equal(again.points, res.points) and np.array_equal(again.q, res.q)


# ----------------------------------------------------------------------------- parameters
class ShiftedSphere:
    """A :class:`hairfit.superhelix.Boundary` the numpy energy accepts but the compiled solver does not know."""

    top = np.array([0.0, 100.0, 0.0])

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = points - [0.0, 5.0, 0.0]
        r = np.linalg.norm(d, axis=-1)
        return r - 95.0, d / r[..., None]


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"lengths": [-10.0]}, "length"),
        ({"lengths": [float("nan")]}, "length"),
        ({"stiffness": 0.0}, "stiffness"),
        ({"stiffness": float("nan")}, "stiffness"),
        ({"natural": (float("nan"), 0, 0)}, "natural"),
        ({"boundary": ShiftedSphere()}, "supports sphere, cylinder or no boundary"),
    ],
)
def test_bad_parameters_raise_parameter_error(kwargs, word) -> None:
    base = {"lengths": [100.0], "frame0": initial_frame(0.0), "natural": (0.03, 0, 0), "stiffness": 1.0}
    with pytest.raises(ParameterError, match=word):
        solve_statics(**{**base, **kwargs})


@pytest.mark.parametrize(("field", "value"), [("n_elements", 0), ("gravity_weight", -1.0), ("gravity", (0, -2.0, 0))])
def test_bad_config_raises(field, value) -> None:
    with pytest.raises(ParameterError, match=field):
        SuperHelixConfig(**{field: value})
    with pytest.raises(ParameterError, match="radius"):
        SphereBoundary(-1.0)
