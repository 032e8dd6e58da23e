"""Compiled Super-Helix statics kernels (numba), one strand per call: element functions, the energy and its
gradient, and a whole L-BFGS run per strand.

They are the same mathematics as :mod:`hairfit.superhelix`'s numpy reference (``_Problem.energy``), written as
scalar loops so that a solve never leaves compiled code; the tests check that both agree and that both match
finite differences. Only :mod:`hairfit.superhelix` calls them.
"""

from __future__ import annotations

import numba as nb
import numpy as np

# ----------------------------------------------------------------------------- element-function series
_NTERMS = 10
_SERIES_BELOW = 0.25  # series where (u√x)² < this; closed forms (cancellation ≲ 1e4 ε) elsewhere
_FACT = np.array([float(np.prod(np.arange(1, n + 1))) for n in range(2 * _NTERMS + 6)])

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
