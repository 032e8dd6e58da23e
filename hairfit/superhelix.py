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

from hairfit._superhelix_kernels import (
    _BOUNDARY_CYLINDER,
    _BOUNDARY_NONE,
    _BOUNDARY_SPHERE,
    _FACT,
    _NTERMS,
    _SERIES_BELOW,
    _nb_energy_batch,
    _nb_solve_batch,
)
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
