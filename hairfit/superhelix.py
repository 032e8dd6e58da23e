"""Super-Helix strand statics (Hu et al. 2014, §4; Bertails et al. 2006): closed-form kinematics, energy, gradient, solver.

A strand of length ``L`` (mm) is ``N`` helical elements of equal length ``ℓ = L / N``. Element ``j`` has constant
material curvatures and twist ``q_j = (κ1, κ2, τ)`` (1/mm). With the material frame ``F = [m1 m2 t]`` (columns) and
``ω = q_j`` the Darboux vector in material coordinates, Eq. 1 (``de_i/ds = Ω × e_i``, ``Ω = κ1 m1 + κ2 m2 + τ t``)
reads ``dF/ds = F [ω]×`` and is solved in closed form inside an element (Rodrigues, ``x = |ω|²``, ``W = [ω]×``)::

    F(s_j + u) = F_j R(u),     R(u) = I + f1(u) W + f2(u) W²
    r(s_j + u) = r_j + F_j P(u),  P(u) = ∫₀ᵘ R e3 = u e3 + f2(u) ω×e3 + f3(u) (ω ω3 − x e3)

with ``f_p(u) = Σ_n (−1)ⁿ u^(2n+p) xⁿ / (2n+p)!`` (``f1 = sin(u√x)/√x``, ``f2 = (1 − cos)/x``, ``f3 = (u − f1)/x``,
``f4 = (u²/2 − f2)/x``); a Taylor series is used where ``u²x < 1`` so that ``x → 0`` (straight elements) is exact.
Frames and positions are chained exactly across elements (continuous centreline and frame); no ODE stepping.

Energy (paper Eq. 2, units mm; the paper's constants are the defaults of :class:`SuperHelixConfig`)::

    E_e = k Σ_j ℓ [(κ1 − κ1⁰)² + (κ2 − κ2⁰)² + A (τ − τ⁰)²]            (exact: curvatures are piecewise constant)
    E_g = −B ∫₀ᴸ g·(r(s) − r(0)) ds = −B Σ_j [ℓ g·(r_j − r(0)) + g·F_j ∫₀ˡ P]   (exact, closed form with f3, f4)
    E_c = D Σ_i max(0, −d(r_i))²                                           (collision, discretized)

Collision discretization: ``d`` is the boundary's signed distance (negative inside); the sum runs over the
``M`` sample points of every element at ``u = ℓ m / M``, ``m = 1..M`` (``N·M`` points per strand; the root is on
the boundary and is excluded). Those sample points, with the root, are also the output polyline (``N·M + 1``
points). The gradient is the exact reverse-mode derivative of this (discretized) energy, hand-derived; it is
checked against finite differences in the tests.

Statics are solved by L-BFGS per strand in compiled code (numba; one quasi-Newton history and Armijo
backtracking line search per strand, strands spread over threads), so every strand's energy is non-increasing
across iterations. The numpy :func:`energy_and_gradient` is the reference the compiled kernels are tested
against (and that the tests' scipy L-BFGS-B oracle minimizes).
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Protocol

import numba as nb
import numpy as np

from hairfit.errors import ParameterError

__all__ = [
    "Boundary",
    "CylinderBoundary",
    "NoBoundary",
    "SphereBoundary",
    "StaticsResult",
    "SuperHelixConfig",
    "energy_and_gradient",
    "forward",
    "initial_frame",
    "numba_energy",
    "solve_statics",
]

log = logging.getLogger(__name__)

_E3 = np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- configuration
@dataclass(frozen=True, slots=True)
class SuperHelixConfig:
    """Model and solver parameters.

    Attributes:
        n_elements: helical elements per strand (``N``).
        samples_per_element: sample points per element (``M``) for collision and the output polyline.
        twist_weight: ``A`` in the elastic energy (0.6: constant Poisson ratio of hair).
        gravity_weight: ``B`` (4.1e-5 per mm², paper).
        collision_weight: ``D`` (0.1 per mm², paper).
        gravity: unit gravity direction in the world frame (``-y``).
        max_iter: solver iteration cap.
        gtol: stop a strand when the max-abs gradient in the scaled variables drops below this.
        history: L-BFGS memory (pairs).
    """

    n_elements: int = 10
    samples_per_element: int = 8
    twist_weight: float = 0.6
    gravity_weight: float = 4.1e-5
    collision_weight: float = 0.1
    gravity: tuple[float, float, float] = (0.0, -1.0, 0.0)
    max_iter: int = 3000
    gtol: float = 1e-7
    history: int = 30

    def __post_init__(self) -> None:
        for name in ("n_elements", "samples_per_element", "max_iter", "history"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or v < 1:
                raise ParameterError(f"{name} must be a positive integer, got {v!r}")
        for name in ("twist_weight", "gravity_weight", "collision_weight", "gtol"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0:
                raise ParameterError(f"{name} must be a finite number >= 0, got {v!r}")
        g = np.asarray(self.gravity, dtype=float)
        if g.shape != (3,) or not np.isfinite(g).all() or abs(np.linalg.norm(g) - 1.0) > 1e-6:
            raise ParameterError(f"gravity must be a unit 3-vector, got {self.gravity!r}")


# ----------------------------------------------------------------------------- boundaries
class Boundary(Protocol):
    """A rigid body strands must stay outside of (world frame, mm)."""

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``points (..., 3)`` → ``(d (...), grad (..., 3))``: signed distance (mm, < 0 inside) and its gradient."""
        ...

    @property
    def top(self) -> np.ndarray:
        """``(3,)`` the top point (where example strands are rooted), mm."""
        ...


@dataclass(frozen=True, slots=True)
class NoBoundary:
    """No collision at all (``d = +inf``); ``top`` is ``(0, radius, 0)``."""

    radius: float = 95.0

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(points, dtype=np.float64)
        return np.full(p.shape[:-1], np.inf), np.zeros_like(p)

    @property
    def top(self) -> np.ndarray:
        return np.array([0.0, self.radius, 0.0])


def _check_radius(radius: float) -> None:
    if not np.isfinite(radius) or radius <= 0:
        raise ParameterError(f"boundary radius must be a positive number of mm, got {radius!r}")


@dataclass(frozen=True, slots=True)
class SphereBoundary:
    """The scalp as a sphere of ``radius`` mm centred at ``center`` (Fig. 5c)."""

    radius: float = 95.0
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _check_radius(self.radius)

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(points, dtype=np.float64) - np.asarray(self.center)
        n = np.linalg.norm(v, axis=-1)
        safe = np.where(n > 1e-12, n, 1.0)
        grad = np.where((n > 1e-12)[..., None], v / safe[..., None], _E3[[2, 0, 1]])
        return n - self.radius, grad

    @property
    def top(self) -> np.ndarray:
        return np.asarray(self.center, dtype=np.float64) + np.array([0.0, self.radius, 0.0])


@dataclass(frozen=True, slots=True)
class CylinderBoundary:
    """The sphere extruded downward into a vertical cylinder of the same radius (neck/shoulders/back, Fig. 5b).

    Above the centre (``y ≥ y_c``) the distance is the sphere's; below it, the distance to the vertical axis
    minus the radius. The two agree (value and gradient) on the equator, so ``d`` is C¹.
    """

    radius: float = 95.0
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _check_radius(self.radius)

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(points, dtype=np.float64) - np.asarray(self.center)
        below = v[..., 1] < 0
        w = v.copy()
        w[..., 1] = np.where(below, 0.0, v[..., 1])
        n = np.linalg.norm(w, axis=-1)
        safe = np.where(n > 1e-12, n, 1.0)
        grad = np.where((n > 1e-12)[..., None], w / safe[..., None], np.array([1.0, 0.0, 0.0]))
        return n - self.radius, grad

    @property
    def top(self) -> np.ndarray:
        return np.asarray(self.center, dtype=np.float64) + np.array([0.0, self.radius, 0.0])


# ----------------------------------------------------------------------------- initial conditions
def initial_frame(phi: np.ndarray | float, *, theta_deg: float = 80.0) -> np.ndarray:
    """Material frames at the root, ``(S, 3, 3)`` float64 with columns ``m1, m2, t``.

    ``t(0) = (sin θ, cos θ, 0)``: ``θ`` from the top normal ``+y``, leaning toward ``+x`` (the subject's left).
    At ``φ = 0`` ``m1 = +z``; ``φ`` rotates ``m1, m2`` about ``t(0)`` (right-handed).
    """
    phi = np.atleast_1d(np.asarray(phi, dtype=np.float64))
    th = np.deg2rad(theta_deg)
    t = np.array([np.sin(th), np.cos(th), 0.0])
    a = np.array([0.0, 0.0, 1.0])
    b = np.cross(t, a)
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    m1 = c * a + s * b
    m2 = -s * a + c * b
    return np.stack([m1, m2, np.broadcast_to(t, m1.shape)], axis=-1)


# ----------------------------------------------------------------------------- element functions
_NTERMS = 10
_SERIES_BELOW = 0.25  # series where (u√x)² < this; closed forms (cancellation ≲ 1e4 ε) elsewhere
_FACT = np.array([float(np.prod(np.arange(1, n + 1))) for n in range(2 * _NTERMS + 6)])


def _element_functions(u: np.ndarray, x: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``f_p(u, x)`` and ``∂f_p/∂x`` for ``p = 1..4`` (index 0 unused), broadcast over ``u`` and ``x``."""
    u, x = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(x, dtype=np.float64))
    t2 = u * u * x
    series = t2 < _SERIES_BELOW
    # closed forms (evaluated with a safe x; replaced by the series where series is True)
    xs = np.where(series, 1.0, x)
    sx = np.sqrt(xs)
    th = u * sx
    f0 = np.cos(th)
    f1 = np.sin(th) / sx
    f2 = (1.0 - f0) / xs
    f3 = (u - f1) / xs
    f4 = (0.5 * u * u - f2) / xs
    d1 = (u * f0 - f1) / (2.0 * xs)
    d2 = (0.5 * u * f1 - f2) / xs
    d3 = (-d1 - f3) / xs
    d4 = (-d2 - f4) / xs
    closed_f = [None, f1, f2, f3, f4]
    closed_d = [None, d1, d2, d3, d4]
    fs: list[np.ndarray] = [np.empty(0)]
    ds: list[np.ndarray] = [np.empty(0)]
    if series.any():
        tt = np.where(series, t2, 0.0)
        for p in range(1, 5):
            # Horner in t2 for Σ_n (-1)^n t2^n / (2n+p)!  and  Σ_{n≥1} n (-1)^n t2^(n-1) / (2n+p)!
            sf = np.zeros_like(tt)
            sd = np.zeros_like(tt)
            for n in range(_NTERMS - 1, -1, -1):
                c = (-1.0) ** n / _FACT[2 * n + p]
                sf = sf * tt + c
                if n >= 1:
                    sd = sd * tt + n * c
            up = u**p
            fs.append(np.where(series, up * sf, closed_f[p]))
            ds.append(np.where(series, up * u * u * sd, closed_d[p]))
    else:
        fs += closed_f[1:]
        ds += closed_d[1:]
    return fs, ds


def _vec(omega: np.ndarray, x: np.ndarray, alpha: np.ndarray, beta: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """``α e3 + β ω×e3 + γ (ω ω3 − x e3)`` with scalars ``(...)`` and ``ω (..., 3)``."""
    w1, w2, w3 = omega[..., 0], omega[..., 1], omega[..., 2]
    out = np.empty(np.broadcast_shapes(omega.shape, (*alpha.shape, 3), (*beta.shape, 3)))
    out[..., 0] = beta * w2 + gamma * w1 * w3
    out[..., 1] = -beta * w1 + gamma * w2 * w3
    out[..., 2] = alpha + gamma * (w3 * w3 - x)
    return out


def _vec_grad(vbar: np.ndarray, omega: np.ndarray, x: np.ndarray, beta, gamma, dbeta, dgamma) -> np.ndarray:
    """``∂(V̄·V)/∂ω`` for ``V = α(u) e3 + β(x) ω×e3 + γ(x)(ω ω3 − x e3)`` (``α`` independent of ω)."""
    w3 = omega[..., 2]
    b1, b2, b3 = vbar[..., 0], vbar[..., 1], vbar[..., 2]
    v_wxe = b1 * omega[..., 1] - b2 * omega[..., 0]
    v_w = np.einsum("...i,...i->...", vbar, omega)
    v_wwe = v_w * w3 - x * b3
    s = 2.0 * (dbeta * v_wxe + dgamma * v_wwe)
    g = s[..., None] * omega
    g[..., 0] += -beta * b2 + gamma * (b1 * w3 - 2.0 * omega[..., 0] * b3)
    g[..., 1] += beta * b1 + gamma * (b2 * w3 - 2.0 * omega[..., 1] * b3)
    g[..., 2] += gamma * (b3 * w3 + v_w - 2.0 * w3 * b3)
    return g


def _rot(omega: np.ndarray, x: np.ndarray, f1: np.ndarray, f2: np.ndarray) -> np.ndarray:
    """``R = I + f1 W + f2 (ω ωᵀ − x I)``, ``(..., 3, 3)``."""
    w1, w2, w3 = omega[..., 0], omega[..., 1], omega[..., 2]
    r = f2[..., None, None] * (omega[..., :, None] * omega[..., None, :])
    diag = 1.0 - f2 * x
    for i in range(3):
        r[..., i, i] += diag
    r[..., 0, 1] -= f1 * w3
    r[..., 1, 0] += f1 * w3
    r[..., 0, 2] += f1 * w2
    r[..., 2, 0] -= f1 * w2
    r[..., 1, 2] -= f1 * w1
    r[..., 2, 1] += f1 * w1
    return r


def _rot_grad(rbar: np.ndarray, omega: np.ndarray, x: np.ndarray, f1, f2, d1, d2) -> np.ndarray:
    """``∂⟨R̄, R⟩/∂ω`` for :func:`_rot`."""
    vee = np.stack([rbar[..., 2, 1] - rbar[..., 1, 2], rbar[..., 0, 2] - rbar[..., 2, 0], rbar[..., 1, 0] - rbar[..., 0, 1]], -1)
    tr = np.trace(rbar, axis1=-2, axis2=-1)
    sym_w = np.einsum("...ij,...j->...i", rbar + np.swapaxes(rbar, -1, -2), omega)
    wrw = 0.5 * np.einsum("...i,...i->...", omega, sym_w)
    s = 2.0 * (d1 * np.einsum("...i,...i->...", omega, vee) + d2 * (wrw - x * tr))
    return s[..., None] * omega + f1[..., None] * vee + f2[..., None] * (sym_w - 2.0 * tr[..., None] * omega)


# ----------------------------------------------------------------------------- forward kinematics
@dataclass(frozen=True, slots=True)
class _Forward:
    omega: np.ndarray  # (S, N, 3)
    x: np.ndarray  # (S, N)
    ell: np.ndarray  # (S,)
    fs: list[np.ndarray]  # f_p at samples (S, N, M)
    ds: list[np.ndarray]
    P: np.ndarray  # (S, N, M, 3) local sample offsets
    R: np.ndarray  # (S, N, 3, 3) element rotations
    Iint: np.ndarray  # (S, N, 3) ∫ P over the element
    F: np.ndarray  # (S, N + 1, 3, 3) frames at element starts (and the tip)
    p: np.ndarray  # (S, N + 1, 3) positions at element starts (and the tip)
    r: np.ndarray  # (S, N, M, 3) sample points


def _forward(q: np.ndarray, lengths: np.ndarray, frame0: np.ndarray, root: np.ndarray, m: int) -> _Forward:
    s_count, n, _ = q.shape
    ell = lengths / n
    u = ell[:, None, None] * (np.arange(1, m + 1) / m)[None, None, :]
    x = np.einsum("snk,snk->sn", q, q)
    fs, ds = _element_functions(u, x[:, :, None])
    P = _vec(q[:, :, None, :], x[:, :, None], u, fs[2], fs[3])
    fe = [f[:, :, -1] if f.ndim == 3 else f for f in fs]  # each f_p at the element end; fs[0] is a placeholder
    R = _rot(q, x, fe[1], fe[2])
    Iint = _vec(q, x, np.broadcast_to(0.5 * ell[:, None] ** 2, x.shape), fe[3], fe[4])
    F = np.empty((s_count, n + 1, 3, 3))
    p = np.empty((s_count, n + 1, 3))
    F[:, 0] = frame0
    p[:, 0] = root
    for j in range(n):
        p[:, j + 1] = p[:, j] + np.einsum("sab,sb->sa", F[:, j], P[:, j, -1])
        F[:, j + 1] = F[:, j] @ R[:, j]
    r = p[:, :n, None, :] + np.einsum("snab,snmb->snma", F[:, :n], P)
    return _Forward(q, x, ell, fs, ds, P, R, Iint, F, p, r)


def forward(
    q: np.ndarray, *, lengths: np.ndarray, frame0: np.ndarray, root: np.ndarray, samples_per_element: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Centrelines and element frames of a batch of Super-Helices.

    Args:
        q: ``(S, N, 3)`` float64 per-element ``(κ1, κ2, τ)``, 1/mm.
        lengths: ``(S,)`` strand lengths, mm.
        frame0: ``(S, 3, 3)`` root material frames (columns ``m1, m2, t``).
        root: ``(S, 3)`` or ``(3,)`` root positions, mm.
        samples_per_element: ``M``.

    Returns:
        ``points (S, N·M + 1, 3)`` float64 (root first) and ``frames (S, N + 1, 3, 3)`` at element starts and the tip.
    """
    q = np.asarray(q, dtype=np.float64)
    lengths = np.broadcast_to(np.asarray(lengths, dtype=np.float64), q.shape[:1])
    root = np.broadcast_to(np.asarray(root, dtype=np.float64), (q.shape[0], 3))
    fw = _forward(q, lengths, np.asarray(frame0, dtype=np.float64), root, samples_per_element)
    pts = np.concatenate([root[:, None, :], fw.r.reshape(q.shape[0], -1, 3)], axis=1)
    return pts, fw.F


# ----------------------------------------------------------------------------- energy and gradient
@dataclass(frozen=True, slots=True)
class _Problem:
    lengths: np.ndarray  # (S,)
    frame0: np.ndarray  # (S, 3, 3)
    root: np.ndarray  # (S, 3)
    natural: np.ndarray  # (S, 3)
    stiffness: np.ndarray  # (S,)
    boundary: Boundary
    config: SuperHelixConfig

    def energy(self, q: np.ndarray, *, want_grad: bool = True) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
        cfg = self.config
        n, m = q.shape[1], cfg.samples_per_element
        fw = _forward(q, self.lengths, self.frame0, self.root, m)
        ell = fw.ell
        g = np.asarray(cfg.gravity, dtype=np.float64)
        wts = np.array([1.0, 1.0, cfg.twist_weight])
        dq = q - self.natural[:, None, :]
        e_el = self.stiffness * ell * np.einsum("snk,k->s", dq * dq, wts)
        B, D = cfg.gravity_weight, cfg.collision_weight
        gp = np.einsum("snk,k->sn", fw.p[:, :n] - self.root[:, None, :], g)
        fi = np.einsum("snab,snb->sna", fw.F[:, :n], fw.Iint)
        e_g = -B * (ell * gp.sum(axis=1) + np.einsum("sna,a->s", fi, g))
        d, dgrad = self.boundary.signed_distance(fw.r)
        pen = np.maximum(0.0, -d)
        e_c = D * np.einsum("snm,snm->s", pen, pen)
        total = e_el + e_g + e_c
        parts = {"elastic": e_el, "gravity": e_g, "collision": e_c, "penetration": pen.max(axis=(1, 2))}
        if not want_grad:
            return total, None, parts
        # ---- reverse mode
        rbar = (-2.0 * D) * pen[..., None] * dgrad  # (S, N, M, 3)
        F = fw.F[:, :n]
        pbar_direct = rbar.sum(axis=2) - B * ell[:, None, None] * g  # (S, N, 3)
        Fbar_direct = np.einsum("snma,snmb->snab", rbar, fw.P) - B * g[None, None, :, None] * fw.Iint[:, :, None, :]
        Pbar = np.einsum("snab,snma->snmb", F, rbar)  # F_jᵀ r̄
        Ibar = -B * np.einsum("snab,a->snb", F, g)
        pacc = np.zeros((q.shape[0], 3))
        facc = np.zeros((q.shape[0], 3, 3))
        pnext = np.empty((q.shape[0], n, 3))
        fnext = np.empty((q.shape[0], n, 3, 3))
        for j in range(n - 1, -1, -1):
            pnext[:, j] = pacc  # adjoint of p_{j+1}
            fnext[:, j] = facc  # adjoint of F_{j+1}
            facc = Fbar_direct[:, j] + pacc[:, :, None] * fw.P[:, j, -1][:, None, :] + facc @ np.swapaxes(fw.R[:, j], -1, -2)
            pacc = pbar_direct[:, j] + pacc
        Pbar[:, :, -1] += np.einsum("snab,sna->snb", F, pnext)
        Rbar = np.einsum("snab,snac->snbc", F, fnext)
        fs, ds = fw.fs, fw.ds
        x3 = fw.x[:, :, None]
        grad = _vec_grad(Pbar, q[:, :, None, :], x3, fs[2], fs[3], ds[2], ds[3]).sum(axis=2)
        fe = [None if f.size == 0 else f[:, :, -1] for f in fs]
        de = [None if f.size == 0 else f[:, :, -1] for f in ds]
        grad += _vec_grad(Ibar, q, fw.x, fe[3], fe[4], de[3], de[4])
        grad += _rot_grad(Rbar, q, fw.x, fe[1], fe[2], de[1], de[2])
        grad += 2.0 * (self.stiffness * ell)[:, None, None] * dq * wts
        return total, grad, parts


def _make_problem(
    *,
    lengths: np.ndarray,
    frame0: np.ndarray,
    natural: np.ndarray,
    stiffness: np.ndarray | float,
    boundary: Boundary | None,
    root: np.ndarray | None,
    config: SuperHelixConfig,
) -> _Problem:
    lengths = np.atleast_1d(np.asarray(lengths, dtype=np.float64))
    s = lengths.shape[0]
    bad = ~(np.isfinite(lengths) & (lengths > 0))
    if lengths.ndim != 1 or bad.any():
        raise ParameterError(f"length must be a positive finite number of mm, got {lengths[bad][:3].tolist()!r}")
    stiff = np.broadcast_to(np.asarray(stiffness, dtype=np.float64), (s,)).copy()
    if not np.isfinite(stiff).all() or (stiff <= 0).any():
        raise ParameterError(f"stiffness must be a positive number, got {stiffness!r}")
    nat = np.broadcast_to(np.asarray(natural, dtype=np.float64), (s, 3)).copy()
    if not np.isfinite(nat).all():
        raise ParameterError(f"natural curvature/twist must be finite, got {natural!r}")
    frame0 = np.broadcast_to(np.asarray(frame0, dtype=np.float64), (s, 3, 3)).copy()
    bnd: Boundary = NoBoundary() if boundary is None else boundary
    r0 = bnd.top if root is None else np.asarray(root, dtype=np.float64)
    r0 = np.broadcast_to(r0, (s, 3)).copy()
    return _Problem(lengths, frame0, r0, nat, stiff, bnd, config)


def energy_and_gradient(
    q: np.ndarray,
    *,
    lengths: np.ndarray,
    frame0: np.ndarray,
    natural: np.ndarray,
    stiffness: np.ndarray | float,
    boundary: Boundary | None = None,
    root: np.ndarray | None = None,
    config: SuperHelixConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Per-strand potential energy and its exact gradient.

    Args:
        q: ``(S, N, 3)`` element parameters ``(κ1, κ2, τ)``, 1/mm.
        lengths: ``(S,)`` mm. frame0: ``(S, 3, 3)`` root frames. natural: ``(3,)`` or ``(S, 3)`` ``(κ1⁰, κ2⁰, τ⁰)``.
        stiffness: ``k``, scalar or ``(S,)``. boundary: collision body (``None``: no collision).
        root: ``(3,)``/``(S, 3)`` root positions (default: ``boundary.top``).

    Returns:
        ``energy (S,)``, ``gradient (S, N, 3)`` and a dict of per-strand parts
        (``elastic``, ``gravity``, ``collision``, ``penetration`` = deepest sample penetration in mm).
    """
    cfg = config or SuperHelixConfig(n_elements=np.asarray(q).shape[1])
    prob = _make_problem(
        lengths=lengths, frame0=frame0, natural=natural, stiffness=stiffness, boundary=boundary, root=root, config=cfg
    )
    e, g, parts = prob.energy(np.asarray(q, dtype=np.float64))
    assert g is not None
    return e, g, parts


# ----------------------------------------------------------------------------- solver
@dataclass(frozen=True, slots=True)
class StaticsResult:
    """Static equilibria of a batch of strands.

    Attributes:
        q: ``(S, N, 3)`` float64 element ``(κ1, κ2, τ)`` at equilibrium, 1/mm.
        points: ``(S, N·M + 1, 3)`` float64 centrelines, mm (root first).
        frames: ``(S, N + 1, 3, 3)`` material frames at element starts and the tip.
        energy: ``(S,)`` final energies; ``parts``: per-strand energy parts (see :func:`energy_and_gradient`).
        iterations: ``(S,)`` iterations each strand took; ``converged``: ``(S,)`` bool.
        history: ``(iterations + 1, S)`` energies per iteration (one column per strand).
    """

    q: np.ndarray
    points: np.ndarray
    frames: np.ndarray
    energy: np.ndarray
    parts: dict[str, np.ndarray]
    iterations: np.ndarray
    converged: np.ndarray
    history: np.ndarray = field(repr=False)


def solve_statics(
    *,
    lengths: np.ndarray,
    frame0: np.ndarray,
    natural: np.ndarray,
    stiffness: np.ndarray | float,
    boundary: Boundary | None = None,
    root: np.ndarray | None = None,
    config: SuperHelixConfig | None = None,
) -> StaticsResult:
    """Minimize ``E = E_e + E_g + E_c`` for every strand of a batch (see the module docstring).

    The optimization runs in scaled variables ``z = (q − q⁰) √(2 k ℓ w)`` (``w = (1, 1, A)``) in which the elastic
    Hessian is the identity. It starts from a straight strand (``κ = 0``, ``τ = τ⁰``), which never starts inside
    the boundary. The boundary is a sphere, a cylinder or none (the compiled kernels know these three).
    """
    cfg = config or SuperHelixConfig()
    prob = _make_problem(
        lengths=lengths, frame0=frame0, natural=natural, stiffness=stiffness, boundary=boundary, root=root, config=cfg
    )
    s, n = prob.lengths.shape[0], cfg.n_elements
    ell = prob.lengths / n
    w = np.array([1.0, 1.0, max(cfg.twist_weight, 1e-3)])
    scale = np.sqrt(2.0 * prob.stiffness * ell)[:, None, None] * np.sqrt(w)
    q0 = prob.natural[:, None, :]
    q_init = np.zeros((s, n, 3))
    q_init[..., 2] = prob.natural[:, None, 2]
    z0 = ((q_init - q0) * scale).reshape(s, -1)

    code = _boundary_code(prob.boundary)
    if code is None:
        raise ParameterError(f"solve_statics supports sphere, cylinder or no boundary, got {type(prob.boundary).__name__}")
    z, iters, conv, hist = _numba_lbfgs(prob, z0, scale, code, gtol=cfg.gtol, max_iter=cfg.max_iter, history=cfg.history)
    q = z.reshape(s, n, 3) / scale + q0
    e, _, parts = prob.energy(q, want_grad=False)
    pts, frames = forward(
        q, lengths=prob.lengths, frame0=prob.frame0, root=prob.root, samples_per_element=cfg.samples_per_element
    )
    log.debug("statics: %d strands, iterations max %d, converged %d", s, int(iters.max(initial=0)), int(conv.sum()))
    return StaticsResult(q, pts, frames, e, parts, iters, conv, hist)


def _boundary_code(boundary: Boundary) -> tuple[int, float, np.ndarray] | None:
    """``(kind, radius, centre)`` for the numba kernels, or ``None`` for a boundary they do not know."""
    if isinstance(boundary, NoBoundary):
        return _BOUNDARY_NONE, 1.0, np.zeros(3)
    if isinstance(boundary, SphereBoundary):
        return _BOUNDARY_SPHERE, float(boundary.radius), np.asarray(boundary.center, dtype=np.float64)
    if isinstance(boundary, CylinderBoundary):
        return _BOUNDARY_CYLINDER, float(boundary.radius), np.asarray(boundary.center, dtype=np.float64)
    return None


def _threads() -> int:
    """Worker threads for the per-strand solver: ``$NUMBA_NUM_THREADS`` if set, else the CPU count."""
    return int(getattr(nb.config, "NUMBA_NUM_THREADS", 0)) or (os.cpu_count() or 1)


def _numba_lbfgs(
    prob: _Problem,
    z0: np.ndarray,
    scale: np.ndarray,
    code: tuple[int, float, np.ndarray],
    *,
    gtol: float,
    max_iter: int,
    history: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-strand L-BFGS inside numba, strands spread over worker threads (the kernel releases the GIL)."""
    cfg = prob.config
    s = z0.shape[0]
    z = np.ascontiguousarray(z0, dtype=np.float64).copy()
    hist = np.empty((s, max_iter + 1))
    iters = np.zeros(s, dtype=np.int64)
    conv = np.zeros(s, dtype=np.bool_)
    kind, radius, centre = code
    args = (
        z,
        np.ascontiguousarray(scale.reshape(s, -1, 3) * np.ones((1, cfg.n_elements, 1))),
        np.ascontiguousarray(prob.natural),
        prob.lengths / cfg.n_elements,
        prob.frame0,
        prob.root,
        prob.natural,
        prob.stiffness,
        cfg.twist_weight,
        cfg.gravity_weight,
        cfg.collision_weight,
        np.asarray(cfg.gravity, dtype=np.float64),
        cfg.samples_per_element,
        kind,
        radius,
        centre,
        max_iter,
        gtol,
        1e-13,
        history,
        hist,
        iters,
        conv,
    )
    workers = max(1, min(_threads(), s))
    if workers == 1:
        _nb_solve_batch(0, 1, *args)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for f in [pool.submit(_nb_solve_batch, w, workers, *args) for w in range(workers)]:
                f.result()
    used = int(iters.max(initial=0)) + 1
    return z, iters, conv, np.ascontiguousarray(hist[:, :used].T)


def numba_energy(
    q: np.ndarray,
    *,
    lengths: np.ndarray,
    frame0: np.ndarray,
    natural: np.ndarray,
    stiffness: np.ndarray | float,
    boundary: Boundary | None = None,
    root: np.ndarray | None = None,
    config: SuperHelixConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The compiled twin of :func:`energy_and_gradient`: ``energy (S,)``, ``grad (S, N, 3)``, ``penetration (S,)``, ``points``."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    cfg = config or SuperHelixConfig(n_elements=q.shape[1])
    prob = _make_problem(
        lengths=lengths, frame0=frame0, natural=natural, stiffness=stiffness, boundary=boundary, root=root, config=cfg
    )
    code = _boundary_code(prob.boundary)
    if code is None:
        raise ParameterError(f"numba_energy supports sphere, cylinder or no boundary, got {type(prob.boundary).__name__}")
    s, n = q.shape[:2]
    e, pen = np.empty(s), np.empty(s)
    grad = np.empty((s, n, 3))
    pts = np.empty((s, n * cfg.samples_per_element + 1, 3))
    _nb_energy_batch(
        q,
        prob.lengths / n,
        prob.frame0,
        prob.root,
        prob.natural,
        prob.stiffness,
        cfg.twist_weight,
        cfg.gravity_weight,
        cfg.collision_weight,
        np.asarray(cfg.gravity, dtype=np.float64),
        cfg.samples_per_element,
        code[0],
        code[1],
        code[2],
        e,
        pen,
        grad,
        pts,
        True,
    )
    return e, grad, pen, pts


# ----------------------------------------------------------------------------- numba kernels (per strand)
# The same mathematics as :meth:`_Problem.energy`, written as scalar loops over one strand so that a whole
# L-BFGS run per strand happens inside compiled code (strands in parallel). The numpy version is the
# reference; the tests check that both agree and that both match finite differences.
_SERIES = np.zeros((5, _NTERMS))
for _p in range(1, 5):
    for _n in range(_NTERMS):
        _SERIES[_p, _n] = (-1.0) ** _n / _FACT[2 * _n + _p]

_BOUNDARY_NONE, _BOUNDARY_SPHERE, _BOUNDARY_CYLINDER = 0, 1, 2
#: largest turning angle of one element in one solver step, radians
_MAX_TURN = 0.3


@nb.njit(cache=True)
def _nb_funcs(u: float, x: float, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out[0:4] = f1..f4``, ``out[4:8] = ∂f1/∂x .. ∂f4/∂x`` at ``(u, x)``."""
    t2 = u * u * x
    if t2 < _SERIES_BELOW:
        up = u
        for p in range(1, 5):
            sf = 0.0
            sd = 0.0
            for n in range(_NTERMS - 1, -1, -1):
                c = _SERIES[p, n]
                sf = sf * t2 + c
                if n >= 1:
                    sd = sd * t2 + n * c
            out[p - 1] = up * sf
            out[p + 3] = up * u * u * sd
            up *= u
    else:
        sx = np.sqrt(x)
        th = u * sx
        f0 = np.cos(th)
        f1 = np.sin(th) / sx
        f2 = (1.0 - f0) / x
        f3 = (u - f1) / x
        f4 = (0.5 * u * u - f2) / x
        d1 = (u * f0 - f1) / (2.0 * x)
        d2 = (0.5 * u * f1 - f2) / x
        out[0] = f1
        out[1] = f2
        out[2] = f3
        out[3] = f4
        out[4] = d1
        out[5] = d2
        out[6] = (-d1 - f3) / x
        out[7] = (-d2 - f4) / x


@nb.njit(cache=True)
def _nb_sdf(kind: int, radius: float, cen: np.ndarray, pt: np.ndarray, grad: np.ndarray) -> float:  # pragma: no cover
    v0 = pt[0] - cen[0]
    v1 = pt[1] - cen[1]
    v2 = pt[2] - cen[2]
    if kind == _BOUNDARY_CYLINDER and v1 < 0.0:
        v1 = 0.0
    n = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if n > 1e-12:
        grad[0] = v0 / n
        grad[1] = v1 / n
        grad[2] = v2 / n
    else:
        grad[0] = 1.0
        grad[1] = 0.0
        grad[2] = 0.0
    return n - radius


@nb.njit(cache=True)
def _nb_energy(
    q: np.ndarray,
    ell: float,
    F0: np.ndarray,
    r0: np.ndarray,
    nat: np.ndarray,
    k: float,
    A: float,
    B: float,
    D: float,
    g: np.ndarray,
    M: int,
    bkind: int,
    brad: float,
    bcen: np.ndarray,
    grad: np.ndarray,
    pts: np.ndarray,
    want_grad: bool,
) -> tuple[float, float]:  # pragma: no cover - compiled
    """One strand: energy and (if ``want_grad``) ``grad (N, 3)``; fills ``pts (N·M + 1, 3)``; returns (E, max penetration)."""
    N = q.shape[0]
    buf = np.empty(8)
    Pl = np.empty((N, M, 3))
    fsm = np.empty((N, M, 4))  # f2, f3, df2, df3 at samples
    fe = np.empty((N, 8))
    R = np.empty((N, 3, 3))
    Ii = np.empty((N, 3))
    F = np.empty((N + 1, 3, 3))
    p = np.empty((N + 1, 3))
    rbar = np.zeros((N, M, 3))
    sg = np.empty(3)
    rr = np.empty(3)
    for j in range(N):
        w0, w1, w2 = q[j, 0], q[j, 1], q[j, 2]
        x = w0 * w0 + w1 * w1 + w2 * w2
        for m in range(M):
            u = ell * (m + 1) / M
            _nb_funcs(u, x, buf)
            f2, f3 = buf[1], buf[2]
            Pl[j, m, 0] = f2 * w1 + f3 * w0 * w2
            Pl[j, m, 1] = -f2 * w0 + f3 * w1 * w2
            Pl[j, m, 2] = u + f3 * (w2 * w2 - x)
            fsm[j, m, 0] = f2
            fsm[j, m, 1] = f3
            fsm[j, m, 2] = buf[5]
            fsm[j, m, 3] = buf[6]
        for t in range(8):
            fe[j, t] = buf[t]
        f1, f2, f3, f4 = buf[0], buf[1], buf[2], buf[3]
        ww = (w0, w1, w2)
        for a in range(3):
            for b in range(3):
                R[j, a, b] = f2 * ww[a] * ww[b]
            R[j, a, a] += 1.0 - f2 * x
        R[j, 0, 1] -= f1 * w2
        R[j, 1, 0] += f1 * w2
        R[j, 0, 2] += f1 * w1
        R[j, 2, 0] -= f1 * w1
        R[j, 1, 2] -= f1 * w0
        R[j, 2, 1] += f1 * w0
        Ii[j, 0] = f3 * w1 + f4 * w0 * w2
        Ii[j, 1] = -f3 * w0 + f4 * w1 * w2
        Ii[j, 2] = 0.5 * ell * ell + f4 * (w2 * w2 - x)
    for a in range(3):
        p[0, a] = r0[a]
        pts[0, a] = r0[a]
        for b in range(3):
            F[0, a, b] = F0[a, b]
    e_el = 0.0
    e_g = 0.0
    e_c = 0.0
    maxpen = 0.0
    for j in range(N):
        for a in range(3):
            acc = p[j, a]
            for b in range(3):
                acc += F[j, a, b] * Pl[j, M - 1, b]
            p[j + 1, a] = acc
            for b in range(3):
                acc2 = 0.0
                for c in range(3):
                    acc2 += F[j, a, c] * R[j, c, b]
                F[j + 1, a, b] = acc2
        d0 = q[j, 0] - nat[0]
        d1 = q[j, 1] - nat[1]
        d2 = q[j, 2] - nat[2]
        e_el += k * ell * (d0 * d0 + d1 * d1 + A * d2 * d2)
        gp = 0.0
        gfi = 0.0
        for a in range(3):
            gp += g[a] * (p[j, a] - r0[a])
            fi = 0.0
            for b in range(3):
                fi += F[j, a, b] * Ii[j, b]
            gfi += g[a] * fi
        e_g -= B * (ell * gp + gfi)
        for m in range(M):
            for a in range(3):
                acc = p[j, a]
                for b in range(3):
                    acc += F[j, a, b] * Pl[j, m, b]
                rr[a] = acc
                pts[1 + j * M + m, a] = acc
            if bkind != _BOUNDARY_NONE:
                d = _nb_sdf(bkind, brad, bcen, rr, sg)
                if d < 0.0:
                    e_c += D * d * d
                    if -d > maxpen:
                        maxpen = -d
                    for a in range(3):
                        rbar[j, m, a] = 2.0 * D * d * sg[a]  # = -2 D pen ∇d
    E = e_el + e_g + e_c
    if not want_grad:
        return E, maxpen
    # ---------------- reverse mode (see _Problem.energy)
    pacc = np.zeros(3)
    facc = np.zeros((3, 3))
    Pbar = np.empty(3)
    Rbar = np.empty((3, 3))
    nfacc = np.empty((3, 3))
    for j in range(N - 1, -1, -1):
        w0, w1, w2 = q[j, 0], q[j, 1], q[j, 2]
        x = w0 * w0 + w1 * w1 + w2 * w2
        gj0 = 0.0
        gj1 = 0.0
        gj2 = 0.0
        # R̄ = F_jᵀ F̄_{j+1}
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for c in range(3):
                    acc += F[j, c, a] * facc[c, b]
                Rbar[a, b] = acc
        # sample points and the element end (adjoint p̄_{j+1} enters P_{j,M})
        for m in range(M):
            rb0, rb1, rb2 = rbar[j, m, 0], rbar[j, m, 1], rbar[j, m, 2]
            if m == M - 1:
                rb0 += pacc[0]
                rb1 += pacc[1]
                rb2 += pacc[2]
            for a in range(3):
                Pbar[a] = F[j, 0, a] * rb0 + F[j, 1, a] * rb1 + F[j, 2, a] * rb2
            if Pbar[0] == 0.0 and Pbar[1] == 0.0 and Pbar[2] == 0.0:
                continue
            beta, gamma, dbeta, dgamma = fsm[j, m, 0], fsm[j, m, 1], fsm[j, m, 2], fsm[j, m, 3]
            b1, b2, b3 = Pbar[0], Pbar[1], Pbar[2]
            v_wxe = b1 * w1 - b2 * w0
            v_w = b1 * w0 + b2 * w1 + b3 * w2
            s = 2.0 * (dbeta * v_wxe + dgamma * (v_w * w2 - x * b3))
            gj0 += s * w0 - beta * b2 + gamma * (b1 * w2 - 2.0 * w0 * b3)
            gj1 += s * w1 + beta * b1 + gamma * (b2 * w2 - 2.0 * w1 * b3)
            gj2 += s * w2 + gamma * (b3 * w2 + v_w - 2.0 * w2 * b3)
        # gravity through ∫P: Ī = -B F_jᵀ g
        for a in range(3):
            Pbar[a] = -B * (F[j, 0, a] * g[0] + F[j, 1, a] * g[1] + F[j, 2, a] * g[2])
        beta, gamma, dbeta, dgamma = fe[j, 2], fe[j, 3], fe[j, 6], fe[j, 7]
        b1, b2, b3 = Pbar[0], Pbar[1], Pbar[2]
        v_wxe = b1 * w1 - b2 * w0
        v_w = b1 * w0 + b2 * w1 + b3 * w2
        s = 2.0 * (dbeta * v_wxe + dgamma * (v_w * w2 - x * b3))
        gj0 += s * w0 - beta * b2 + gamma * (b1 * w2 - 2.0 * w0 * b3)
        gj1 += s * w1 + beta * b1 + gamma * (b2 * w2 - 2.0 * w1 * b3)
        gj2 += s * w2 + gamma * (b3 * w2 + v_w - 2.0 * w2 * b3)
        # rotation
        f1, f2, d1r, d2r = fe[j, 0], fe[j, 1], fe[j, 4], fe[j, 5]
        v0 = Rbar[2, 1] - Rbar[1, 2]
        v1 = Rbar[0, 2] - Rbar[2, 0]
        v2 = Rbar[1, 0] - Rbar[0, 1]
        tr = Rbar[0, 0] + Rbar[1, 1] + Rbar[2, 2]
        sw0 = (Rbar[0, 0] + Rbar[0, 0]) * w0 + (Rbar[0, 1] + Rbar[1, 0]) * w1 + (Rbar[0, 2] + Rbar[2, 0]) * w2
        sw1 = (Rbar[1, 0] + Rbar[0, 1]) * w0 + (Rbar[1, 1] + Rbar[1, 1]) * w1 + (Rbar[1, 2] + Rbar[2, 1]) * w2
        sw2 = (Rbar[2, 0] + Rbar[0, 2]) * w0 + (Rbar[2, 1] + Rbar[1, 2]) * w1 + (Rbar[2, 2] + Rbar[2, 2]) * w2
        wrw = 0.5 * (w0 * sw0 + w1 * sw1 + w2 * sw2)
        s = 2.0 * (d1r * (w0 * v0 + w1 * v1 + w2 * v2) + d2r * (wrw - x * tr))
        gj0 += s * w0 + f1 * v0 + f2 * (sw0 - 2.0 * tr * w0)
        gj1 += s * w1 + f1 * v1 + f2 * (sw1 - 2.0 * tr * w1)
        gj2 += s * w2 + f1 * v2 + f2 * (sw2 - 2.0 * tr * w2)
        # elastic
        grad[j, 0] = gj0 + 2.0 * k * ell * (q[j, 0] - nat[0])
        grad[j, 1] = gj1 + 2.0 * k * ell * (q[j, 1] - nat[1])
        grad[j, 2] = gj2 + 2.0 * k * ell * A * (q[j, 2] - nat[2])
        # accumulate F̄_j and p̄_j
        for a in range(3):
            for b in range(3):
                acc = pacc[a] * Pl[j, M - 1, b] - B * g[a] * Ii[j, b]
                for c in range(3):
                    acc += facc[a, c] * R[j, b, c]
                for m in range(M):
                    acc += rbar[j, m, a] * Pl[j, m, b]
                nfacc[a, b] = acc
        for a in range(3):
            for b in range(3):
                facc[a, b] = nfacc[a, b]
            acc = pacc[a] - B * ell * g[a]
            for m in range(M):
                acc += rbar[j, m, a]
            pacc[a] = acc
    return E, maxpen


@nb.njit(cache=True)
def _nb_fg(z, scale, q0, ell, F0, r0, nat, k, A, B, D, g, M, bkind, brad, bcen, q, gq, gz, pts):  # pragma: no cover
    n = q.shape[0]
    for j in range(n):
        for a in range(3):
            q[j, a] = z[3 * j + a] / scale[j, a] + q0[a]
    E, _ = _nb_energy(q, ell, F0, r0, nat, k, A, B, D, g, M, bkind, brad, bcen, gq, pts, True)
    for j in range(n):
        for a in range(3):
            gz[3 * j + a] = gq[j, a] / scale[j, a]
    return E


@nb.njit(cache=True)
def _nb_lbfgs_one(
    z,
    scale,
    q0,
    ell,
    F0,
    r0,
    nat,
    k,
    A,
    B,
    D,
    g,
    M,
    bkind,
    brad,
    bcen,
    max_iter,
    gtol,
    ftol,
    mh,
    hist,
):  # pragma: no cover - compiled
    """L-BFGS with Armijo backtracking for one strand, in place on ``z``; ``hist[i]`` = energy after iteration i."""
    dim = z.shape[0]
    n = dim // 3
    q = np.empty((n, 3))
    gq = np.empty((n, 3))
    pts = np.empty((n * M + 1, 3))
    gz = np.empty(dim)
    gn = np.empty(dim)
    zt = np.empty(dim)
    d = np.empty(dim)
    Sh = np.zeros((mh, dim))
    Yh = np.zeros((mh, dim))
    rho = np.zeros(mh)
    alpha = np.zeros(mh)
    E = _nb_fg(z, scale, q0, ell, F0, r0, nat, k, A, B, D, g, M, bkind, brad, bcen, q, gq, gz, pts)
    hist[0] = E
    npairs = 0
    head = 0
    gamma = 1.0
    it = 0
    quiet = 0
    converged = False
    while it < max_iter:
        gmax = 0.0
        for i in range(dim):
            if abs(gz[i]) > gmax:
                gmax = abs(gz[i])
        if gmax <= gtol:
            converged = True
            break
        for i in range(dim):
            d[i] = -gz[i]
        for kk in range(npairs):
            slot = (head - 1 - kk) % mh
            a = 0.0
            for i in range(dim):
                a += Sh[slot, i] * d[i]
            a *= rho[slot]
            alpha[slot] = a
            for i in range(dim):
                d[i] -= a * Yh[slot, i]
        for i in range(dim):
            d[i] *= gamma
        for kk in range(npairs - 1, -1, -1):
            slot = (head - 1 - kk) % mh
            b = 0.0
            for i in range(dim):
                b += Yh[slot, i] * d[i]
            b *= rho[slot]
            for i in range(dim):
                d[i] += (alpha[slot] - b) * Sh[slot, i]
        slope = 0.0
        for i in range(dim):
            slope += gz[i] * d[i]
        if not slope < 0.0:
            npairs = 0
            gamma = 1.0
            slope = 0.0
            for i in range(dim):
                d[i] = -gz[i]
                slope -= gz[i] * gz[i]
        step = 1.0 if npairs > 0 else min(1.0, 1.0 / gmax)
        # cap the step so that no element turns by more than _MAX_TURN radians (keeps soft strands from
        # jumping into coiled local minima on the first, steepest-descent steps)
        turn = 0.0
        for j in range(n):
            t2 = 0.0
            for a in range(3):
                dq = d[3 * j + a] / scale[j, a]
                t2 += dq * dq
            if t2 > turn:
                turn = t2
        turn = ell * np.sqrt(turn)
        if step * turn > _MAX_TURN:
            step = _MAX_TURN / turn
        accepted = False
        Et = E
        for _ls in range(50):
            for i in range(dim):
                zt[i] = z[i] + step * d[i]
            Et = _nb_fg(zt, scale, q0, ell, F0, r0, nat, k, A, B, D, g, M, bkind, brad, bcen, q, gq, gn, pts)
            if np.isfinite(Et) and Et <= E + 1e-4 * step * slope:
                accepted = True
                break
            step *= 0.3
        it += 1
        if not accepted:
            hist[it] = E
            if npairs == 0:
                converged = True  # steepest descent cannot decrease E any more: stationary to machine precision
                break
            npairs = 0
            gamma = 1.0
            continue
        sy = 0.0
        yy = 0.0
        ss = 0.0
        for i in range(dim):
            si = zt[i] - z[i]
            yi = gn[i] - gz[i]
            Sh[head, i] = si
            Yh[head, i] = yi
            sy += si * yi
            yy += yi * yi
            ss += si * si
        if sy > 1e-12 * np.sqrt(yy * ss):
            rho[head] = 1.0 / sy
            gamma = sy / yy
            head = (head + 1) % mh
            if npairs < mh:
                npairs += 1
        dE = E - Et
        for i in range(dim):
            z[i] = zt[i]
            gz[i] = gn[i]
        E = Et
        hist[it] = E
        if dE <= ftol * max(1.0, abs(E)):
            quiet += 1
            if quiet >= 5:
                converged = True
                break
        else:
            quiet = 0
    for i in range(it + 1, hist.shape[0]):
        hist[i] = E
    return it, converged


@nb.njit(cache=True, nogil=True)
def _nb_solve_batch(
    start,
    step,
    z,
    scale,
    q0,
    ell,
    F0,
    r0,
    nat,
    k,
    A,
    B,
    D,
    g,
    M,
    bkind,
    brad,
    bcen,
    max_iter,
    gtol,
    ftol,
    mh,
    hist,
    iters,
    conv,
):  # pragma: no cover - compiled
    """Strands ``start, start + step, ...`` (one call per worker thread; the GIL is released)."""
    for s in range(start, z.shape[0], step):
        it, ok = _nb_lbfgs_one(
            z[s],
            scale[s],
            q0[s],
            ell[s],
            F0[s],
            r0[s],
            nat[s],
            k[s],
            A,
            B,
            D,
            g,
            M,
            bkind,
            brad,
            bcen,
            max_iter,
            gtol,
            ftol,
            mh,
            hist[s],
        )
        iters[s] = it
        conv[s] = ok


@nb.njit(cache=True)
def _nb_energy_batch(q, ell, F0, r0, nat, k, A, B, D, g, M, bkind, brad, bcen, E, pen, grad, pts, want_grad):  # pragma: no cover
    for s in range(q.shape[0]):
        e, mp = _nb_energy(q[s], ell[s], F0[s], r0[s], nat[s], k[s], A, B, D, g, M, bkind, brad, bcen, grad[s], pts[s], want_grad)
        E[s] = e
        pen[s] = mp
