"""Compiled (numba) kernels of the voting fitting (:mod:`hairfit.fitting`): ICP and the mode search.

Nothing here is public API; :mod:`hairfit.fitting` documents the method and the units. Arrays are
float64 mm unless stated; rotations are 3×3 row-major; the transformation-space coordinates of a fit
are ``(t_x, t_y, t_z, s·a, s·b, s·c)`` with ``R = R_y(a) R_x(b) R_z(c)`` (yaw about +y first; ``s`` the
rotation scale) and the example index kept apart (votes of different examples never share a kernel).
The yaw coordinate is periodic (period ``2π·s``); every distance in the transformation space wraps it.

**ICP.** :func:`icp_fits` runs point-to-point ICP (Besl & McKay) of every example against every
(cover strand, potential root), one cover strand per thread. The best rotation of each iteration is
Horn's closed form (the unit quaternion of the largest eigenvalue of the 4×4 matrix built from the
cross-covariance: Newton's method on its characteristic polynomial and the adjugate, as in Theobald's
QCP, refined once at the Rayleigh quotient; cyclic Jacobi where the eigenvalue is nearly double) — no
LAPACK call and no allocation in the loop. A small pull toward the previous rotation keeps the
solution unique for (nearly) straight strands, whose spin about their own line the points do not
determine. Correspondences are exhaustive at the first iteration and every tenth, windowed
(±``WINDOW`` example samples around the previous match) between: matches move little from one
iteration to the next and are ordered along both strands. Each iteration rotates the example samples
it needs once, into one contiguous array per coordinate, and every cover sample's nearest is the
first minimum of a vectorized distance loop over them (the same sums, so the same correspondences,
as rotating each sample in place for each cover sample). A fit stops
when its correspondences no longer change (the next iteration would repeat the transform exactly),
after ``n_iter`` iterations, or when its error at one of the ``early`` checkpoints exceeds that
checkpoint's factor × the Eq. 4 bound (pruning).

**Mode search.** Votes are bucketed by (example, translation cell of size σ); a neighbour query
visits the 27 cells around the query point and tests the full 6-D distance. :func:`mean_shift`
moves seeds to the mean of the active votes within σ (the Epanechnikov kernel's mean-shift step)
and :func:`extract_clusters` runs the paper's take-mode / claim-strands / remove-votes loop as a lazy
greedy search over a max-heap of mode scores (removing votes and claiming strands only lowers a
score, so a popped mode whose fresh score still beats the next one is the dominant mode).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from hairfit.grid import cell_span

#: Between exhaustive searches a cover sample looks for its closest example sample within ± this many.
WINDOW = 6

# ----------------------------------------------------------------------------------------------- rotations


@nb.njit(cache=True, nogil=True)
def _jacobi4_top(n: np.ndarray, q0: np.ndarray, v: np.ndarray) -> None:
    """Unit eigenvector of the largest eigenvalue of the symmetric 4×4 ``n`` (overwritten) into ``q0``.

    Cyclic Jacobi; ``q0`` on input is the previous solution and breaks ties within a degenerate
    eigenspace (the eigenvector closest to it is returned up to sign, sign chosen to agree with it).
    ``v`` (4×4) is scratch space.
    """
    for p in range(4):
        for q in range(4):
            v[p, q] = 1.0 if p == q else 0.0
    for _sweep in range(12):
        off = 0.0
        for p in range(3):
            for q in range(p + 1, 4):
                off += n[p, q] * n[p, q]
        scale = 0.0
        for p in range(4):
            scale += n[p, p] * n[p, p]
        if off <= 1e-24 * (scale + 1e-300):
            break
        for p in range(3):
            for q in range(p + 1, 4):
                apq = n[p, q]
                if abs(apq) < 1e-300:
                    continue
                theta = (n[q, q] - n[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(4):
                    akp = n[k, p]
                    akq = n[k, q]
                    n[k, p] = c * akp - s * akq
                    n[k, q] = s * akp + c * akq
                for k in range(4):
                    apk = n[p, k]
                    aqk = n[q, k]
                    n[p, k] = c * apk - s * aqk
                    n[q, k] = s * apk + c * aqk
                for k in range(4):
                    vkp = v[k, p]
                    vkq = v[k, q]
                    v[k, p] = c * vkp - s * vkq
                    v[k, q] = s * vkp + c * vkq
    best = 0
    for p in range(1, 4):
        if n[p, p] > n[best, best]:
            best = p
    dot = 0.0
    for k in range(4):
        dot += v[k, best] * q0[k]
    sign = -1.0 if dot < 0 else 1.0
    norm = 0.0
    for k in range(4):
        norm += v[k, best] * v[k, best]
    norm = np.sqrt(norm)
    for k in range(4):
        q0[k] = sign * v[k, best] / norm


#: :func:`_top_eigvec` hands over to Jacobi where the largest eigenvalue is this close (relative) to the next.
_GAP_MIN = 1e-6


@nb.njit(cache=True, nogil=True)
def _minor3(m: np.ndarray, a: int, b: int, c: int, d: int, e: int, f: int) -> float:
    """Determinant of rows ``a, b, c`` and columns ``d, e, f`` of ``m``."""
    return (m[a, d] * (m[b, e] * m[c, f] - m[b, f] * m[c, e]) - m[a, e] * (m[b, d] * m[c, f] - m[b, f] * m[c, d])
            + m[a, f] * (m[b, d] * m[c, e] - m[b, e] * m[c, d]))


@nb.njit(cache=True, nogil=True)
def _top_eigvec(n: np.ndarray, q0: np.ndarray, v: np.ndarray) -> None:
    """Unit eigenvector of the largest eigenvalue of the symmetric, traceless 4×4 ``n`` (Horn's matrix) into
    ``q0``, sign chosen to agree with ``q0`` on input; ``n`` is overwritten, ``v`` (4×4) is scratch.

    The eigenvalue is the largest root of the characteristic polynomial ``λ⁴ − (F/2) λ² − (tr n³/3) λ + det n``
    (``F = |n|²``, Frobenius), reached by Newton's method from the bound ``√(3F/4)`` above it (monotone
    for a polynomial with real roots, as Theobald's QCP does), and its eigenvector is the largest column
    of the adjugate of ``n − λI`` (rank one there). Where the eigenvalue is (nearly) double, that column
    is ill-determined and cyclic Jacobi (:func:`_jacobi4_top`) decides instead. Either gives the same
    eigenvector to rounding; this one in about a tenth of the time.
    """
    f = 0.0
    for a in range(4):
        for b in range(4):
            f += n[a, b] * n[a, b]
    if f <= 0.0:
        _jacobi4_top(n, q0, v)
        return
    tr3 = 0.0
    for a in range(4):
        for b in range(4):
            nn = n[a, 0] * n[0, b] + n[a, 1] * n[1, b] + n[a, 2] * n[2, b] + n[a, 3] * n[3, b]
            tr3 += nn * n[b, a]
    s0 = n[0, 0] * n[1, 1] - n[1, 0] * n[0, 1]
    s1 = n[0, 0] * n[1, 2] - n[1, 0] * n[0, 2]
    s2 = n[0, 0] * n[1, 3] - n[1, 0] * n[0, 3]
    s3 = n[0, 1] * n[1, 2] - n[1, 1] * n[0, 2]
    s4 = n[0, 1] * n[1, 3] - n[1, 1] * n[0, 3]
    s5 = n[0, 2] * n[1, 3] - n[1, 2] * n[0, 3]
    c5 = n[2, 2] * n[3, 3] - n[3, 2] * n[2, 3]
    c4 = n[2, 1] * n[3, 3] - n[3, 1] * n[2, 3]
    c3 = n[2, 1] * n[3, 2] - n[3, 1] * n[2, 2]
    c2 = n[2, 0] * n[3, 3] - n[3, 0] * n[2, 3]
    c1 = n[2, 0] * n[3, 2] - n[3, 0] * n[2, 2]
    c0 = n[2, 0] * n[3, 1] - n[3, 0] * n[2, 1]
    det = s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0
    h = 0.5 * f
    e3 = tr3 / 3.0
    # start above the largest root: the tighter of sqrt(3F/4) (the eigenvalues sum to 0) and Gershgorin's bound
    gersh = -np.inf
    for a in range(4):
        gersh = max(gersh, n[a, a] + abs(n[a, 0]) + abs(n[a, 1]) + abs(n[a, 2]) + abs(n[a, 3]) - abs(n[a, a]))
    lam = min(np.sqrt(0.75 * f), gersh)
    lam += 1e-9 * abs(lam) + 1e-300
    for _ in range(100):
        lam2 = lam * lam
        pv = (lam2 - h) * lam2 - e3 * lam + det
        dp = (4.0 * lam2 - f) * lam - e3
        if dp <= 0.0:
            break
        step = pv / dp
        lam -= step
        if abs(step) <= 1e-15 * abs(lam):
            break
    for a in range(4):
        n[a, a] -= lam
    # diagonal of the adjugate: the principal 3×3 minors; the largest picks the column to use
    best, big = 0, -1.0
    for k in range(4):
        i0, i1, i2 = (1, 2, 3) if k == 0 else ((0, 2, 3) if k == 1 else ((0, 1, 3) if k == 2 else (0, 1, 2)))
        dk = abs(_minor3(n, i0, i1, i2, i0, i1, i2))
        if dk > big:
            best, big = k, dk
    # |adj| = Π (λ − λ_i) over the other eigenvalues: small against F^(3/2) when λ is (nearly) double
    if not big > _GAP_MIN * f * np.sqrt(f):
        for a in range(4):
            n[a, a] += lam
        _jacobi4_top(n, q0, v)
        return
    k = best
    rows = (1, 2, 3) if k == 0 else ((0, 2, 3) if k == 1 else ((0, 1, 3) if k == 2 else (0, 1, 2)))
    for rep in range(2):
        for j in range(4):  # column k of the adjugate: cofactor C[k, j]
            cols = (1, 2, 3) if j == 0 else ((0, 2, 3) if j == 1 else ((0, 1, 3) if j == 2 else (0, 1, 2)))
            sgn = 1.0 if (j + k) % 2 == 0 else -1.0
            v[j, 0] = sgn * _minor3(n, rows[0], rows[1], rows[2], cols[0], cols[1], cols[2])
        if rep == 1:
            break
        # once more at the Rayleigh quotient of that vector, far more accurate than the polynomial's root
        # (whose rounding grows as the eigenvalue gap shrinks)
        num = 0.0
        den = 0.0
        for a in range(4):
            na = n[a, 0] * v[0, 0] + n[a, 1] * v[1, 0] + n[a, 2] * v[2, 0] + n[a, 3] * v[3, 0]
            num += v[a, 0] * na
            den += v[a, 0] * v[a, 0]
        shift = num / den
        for a in range(4):
            n[a, a] -= shift
    dot = 0.0
    norm = 0.0
    for j in range(4):
        dot += v[j, 0] * q0[j]
        norm += v[j, 0] * v[j, 0]
    norm = np.sqrt(norm)
    sign = -1.0 if dot < 0 else 1.0
    for j in range(4):
        q0[j] = sign * v[j, 0] / norm


@nb.njit(cache=True, nogil=True)
def quat_to_matrix(q: np.ndarray, r: np.ndarray) -> None:
    """Rotation matrix of the unit quaternion ``q = (w, x, y, z)`` into ``r`` (3×3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r[0, 0] = w * w + x * x - y * y - z * z
    r[0, 1] = 2.0 * (x * y - w * z)
    r[0, 2] = 2.0 * (x * z + w * y)
    r[1, 0] = 2.0 * (x * y + w * z)
    r[1, 1] = w * w - x * x + y * y - z * z
    r[1, 2] = 2.0 * (y * z - w * x)
    r[2, 0] = 2.0 * (x * z - w * y)
    r[2, 1] = 2.0 * (y * z + w * x)
    r[2, 2] = w * w - x * x - y * y + z * z


@nb.njit(cache=True, nogil=True)
def best_rigid(src: np.ndarray, dst: np.ndarray, m: int, q: np.ndarray, r: np.ndarray, t: np.ndarray,
               pull: float) -> None:
    """Least-squares rigid motion ``dst ≈ r @ src + t`` over the first ``m`` rows (Horn 1987).

    ``q`` holds the previous rotation's quaternion and is updated; ``pull`` (relative to the spread
    of the points) biases the rotation toward the previous one, which only matters where the points
    leave it undetermined (collinear points spin freely about their line).
    """
    _best_rigid(src, dst, m, q, r, t, pull, np.empty((4, 4)), np.empty((4, 4)))


@nb.njit(cache=True, nogil=True)
def _best_rigid(src: np.ndarray, dst: np.ndarray, m: int, q: np.ndarray, r: np.ndarray, t: np.ndarray,
                pull: float, n: np.ndarray, v: np.ndarray) -> None:
    """:func:`best_rigid` with its 4×4 matrices ``n`` and ``v`` as scratch space (no allocation: it runs once
    per ICP iteration)."""
    cs0 = cs1 = cs2 = 0.0
    cd0 = cd1 = cd2 = 0.0
    for i in range(m):
        cs0 += src[i, 0]
        cs1 += src[i, 1]
        cs2 += src[i, 2]
        cd0 += dst[i, 0]
        cd1 += dst[i, 1]
        cd2 += dst[i, 2]
    cs0 /= m
    cs1 /= m
    cs2 /= m
    cd0 /= m
    cd1 /= m
    cd2 /= m
    sxx = sxy = sxz = syx = syy = syz = szx = szy = szz = 0.0
    spread = 0.0
    for i in range(m):
        s0 = src[i, 0] - cs0
        s1 = src[i, 1] - cs1
        s2 = src[i, 2] - cs2
        spread += s0 * s0
        spread += s1 * s1
        spread += s2 * s2
        d0 = dst[i, 0] - cd0
        d1 = dst[i, 1] - cd1
        d2 = dst[i, 2] - cd2
        sxx += s0 * d0
        sxy += s0 * d1
        sxz += s0 * d2
        syx += s1 * d0
        syy += s1 * d1
        syz += s1 * d2
        szx += s2 * d0
        szy += s2 * d1
        szz += s2 * d2
    # pull toward the previous rotation: pairs (e_k, R_prev e_k) weighted by pull * spread
    quat_to_matrix(q, r)
    mu = pull * spread + 1e-12
    sxx += mu * r[0, 0]
    sxy += mu * r[1, 0]
    sxz += mu * r[2, 0]
    syx += mu * r[0, 1]
    syy += mu * r[1, 1]
    syz += mu * r[2, 1]
    szx += mu * r[0, 2]
    szy += mu * r[1, 2]
    szz += mu * r[2, 2]
    n[0, 0] = sxx + syy + szz
    n[0, 1] = syz - szy
    n[0, 2] = szx - sxz
    n[0, 3] = sxy - syx
    n[1, 1] = sxx - syy - szz
    n[1, 2] = sxy + syx
    n[1, 3] = szx + sxz
    n[2, 2] = -sxx + syy - szz
    n[2, 3] = syz + szy
    n[3, 3] = -sxx - syy + szz
    for a in range(4):
        for b in range(a):
            n[a, b] = n[b, a]
    _top_eigvec(n, q, v)
    quat_to_matrix(q, r)
    t[0] = cd0 - (r[0, 0] * cs0 + r[0, 1] * cs1 + r[0, 2] * cs2)
    t[1] = cd1 - (r[1, 0] * cs0 + r[1, 1] * cs1 + r[1, 2] * cs2)
    t[2] = cd2 - (r[2, 0] * cs0 + r[2, 1] * cs1 + r[2, 2] * cs2)


@nb.njit(cache=True, nogil=True)
def matrix_to_ypr(r: np.ndarray) -> tuple[float, float, float]:
    """Angles ``(a, b, c)`` (radians) with ``r = R_y(a) R_x(b) R_z(c)``; ``b`` in [−π/2, π/2]."""
    sb = -r[1, 2]
    sb = min(1.0, max(-1.0, sb))
    b = np.arcsin(sb)
    if abs(sb) < 1.0 - 1e-12:
        a = np.arctan2(r[0, 2], r[2, 2])
        c = np.arctan2(r[1, 0], r[1, 1])
    else:  # gimbal lock: put everything in a
        a = np.arctan2(-r[2, 0], r[0, 0])
        c = 0.0
    return a, b, c


@nb.njit(cache=True, nogil=True)
def ypr_to_matrix(a: float, b: float, c: float, r: np.ndarray) -> None:
    """``r = R_y(a) R_x(b) R_z(c)`` (radians) into ``r`` (3×3)."""
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    r[0, 0] = ca * cc + sa * sb * sc
    r[0, 1] = -ca * sc + sa * sb * cc
    r[0, 2] = sa * cb
    r[1, 0] = cb * sc
    r[1, 1] = cb * cc
    r[1, 2] = -sb
    r[2, 0] = -sa * cc + ca * sb * sc
    r[2, 1] = sa * sc + ca * sb * cc
    r[2, 2] = ca * cb


@nb.njit(cache=True, nogil=True)
def ypr_to_matrices(angles: np.ndarray, out: np.ndarray) -> None:
    """:func:`ypr_to_matrix` of each row of ``angles (N, 3)`` into ``out (N, 3, 3)``."""
    for i in range(angles.shape[0]):
        ypr_to_matrix(angles[i, 0], angles[i, 1], angles[i, 2], out[i])


# ----------------------------------------------------------------------------------------------- ICP

#: ``icp_fits`` output modes.
MODE_VOTES, MODE_BEST, MODE_MIN = 0, 1, 2


@nb.njit(cache=True, nogil=True)
def _place(src: np.ndarray, ne: int, root: np.ndarray, th: float, r: np.ndarray, t: np.ndarray, q: np.ndarray) -> None:
    """Initial transform: the example turned by ``th`` about +y, moved so that its sample nearest the
    root lies on it (an example also stands for strands starting at any of its points, §4)."""
    c, s = np.cos(th), np.sin(th)
    r[0, 0], r[0, 1], r[0, 2] = c, 0.0, s
    r[1, 0], r[1, 1], r[1, 2] = 0.0, 1.0, 0.0
    r[2, 0], r[2, 1], r[2, 2] = -s, 0.0, c
    q[0], q[1], q[2], q[3] = np.cos(0.5 * th), 0.0, np.sin(0.5 * th), 0.0
    best = 1e300
    for j in range(ne):
        px = c * src[j, 0] + s * src[j, 2]
        pz = -s * src[j, 0] + c * src[j, 2]
        d = (px - root[0]) ** 2 + (src[j, 1] - root[1]) ** 2 + (pz - root[2]) ** 2
        if d < best:
            best = d
            t[0] = root[0] - px
            t[1] = root[1] - src[j, 1]
            t[2] = root[2] - pz


@nb.njit(cache=True, nogil=True)
def _rotate(src: np.ndarray, lo: int, hi: int, r: np.ndarray, p: np.ndarray) -> None:
    """``p[:, j] = r @ src[j]`` for ``j`` in ``[lo, hi)``; ``p`` is ``(3, ≥ hi)`` (coordinates apart, so that
    :func:`_nearest` runs over contiguous arrays). Summed as the correspondence search always did."""
    for j in range(lo, hi):
        p[0, j] = r[0, 0] * src[j, 0] + r[0, 1] * src[j, 1] + r[0, 2] * src[j, 2]
        p[1, j] = r[1, 0] * src[j, 0] + r[1, 1] * src[j, 1] + r[1, 2] * src[j, 2]
        p[2, j] = r[2, 0] * src[j, 0] + r[2, 1] * src[j, 1] + r[2, 2] * src[j, 2]


@nb.njit(cache=True, nogil=True)
def _nearest(p: np.ndarray, lo: int, hi: int, tx: float, ty: float, tz: float, dist: np.ndarray) -> tuple[float, int]:
    """Smallest squared distance from ``(tx, ty, tz)`` to the rotated samples ``p[:, lo:hi]`` (:func:`_rotate`)
    and the lowest index reaching it; ``dist`` is scratch space. The distances go to ``dist`` in one loop the
    compiler vectorizes, then the minimum and its first index are found."""
    for j in range(lo, hi):
        qx = p[0, j] - tx
        qy = p[1, j] - ty
        qz = p[2, j] - tz
        dist[j] = qx * qx + qy * qy + qz * qz
    bd = 1e300
    for j in range(lo, hi):
        bd = min(bd, dist[j])
    for j in range(lo, hi):
        if dist[j] == bd:
            return bd, j
    return bd, lo


@nb.njit(cache=True, nogil=True)
def _icp_one(target: np.ndarray, m: int, src: np.ndarray, ne: int, th: float, n_iter: int, bound: float,
             early_iter: np.ndarray, early_factor: np.ndarray, pull: float, corr: np.ndarray, pairs: np.ndarray,
             r: np.ndarray, t: np.ndarray, q: np.ndarray, p: np.ndarray, dist: np.ndarray, n4: np.ndarray,
             v4: np.ndarray) -> tuple[float, int]:
    """One ICP fit of ``src[:ne]`` (example) to ``target[:m]`` (cover samples, the root last), started from
    :func:`_place` with the turn ``th``.

    Returns the Eq. 3 error over the cover samples (the root excluded; ``inf`` when pruned) and the
    iterations run; ``r``, ``t`` hold the final transform. ``p`` ``(3, ≥ ne)``, ``dist`` ``(≥ ne,)``, ``n4``
    and ``v4`` (4×4) are scratch space.
    """
    _place(src, ne, target[m - 1], th, r, t, q)
    e_val = np.inf
    n_early = early_iter.size
    it = 0
    while True:
        full = it % 10 == 0
        changed = False
        e_val = 0.0
        if full:
            _rotate(src, 0, ne, r, p)
        else:  # only the samples the windows reach
            lo_all, hi_all = ne, 0
            for i in range(m):
                lo_all = min(lo_all, corr[i])
                hi_all = max(hi_all, corr[i])
            _rotate(src, max(lo_all - WINDOW, 0), min(hi_all + WINDOW + 1, ne), r, p)
        for i in range(m):
            tx, ty, tz = target[i, 0] - t[0], target[i, 1] - t[1], target[i, 2] - t[2]
            if full:
                bd, bj = _nearest(p, 0, ne, tx, ty, tz, dist)
            else:
                bd, bj = _nearest(p, max(corr[i] - WINDOW, 0), min(corr[i] + WINDOW + 1, ne), tx, ty, tz, dist)
            if it == 0 or corr[i] != bj:
                changed = True
            corr[i] = bj
            pairs[i, 0], pairs[i, 1], pairs[i, 2] = src[bj, 0], src[bj, 1], src[bj, 2]
            if i < m - 1:
                e_val += bd
        for k in range(n_early):
            if it == early_iter[k] and e_val > early_factor[k] * bound:
                return np.inf, it + 1
        it += 1
        if it >= n_iter or not changed:
            return e_val, it
        _best_rigid(pairs, target, m, q, r, t, pull, n4, v4)


@nb.njit(cache=True, nogil=True)
def _fit_strand(ci, c_pts, c_off, roots, jitter, e_pts, e_off, e_azimuth, e_length, n_iter, threshold, early_iter,
                early_factor, pull, mode, rot_scale, max_ne, err, coords, rot, matched, e_turn):
    """Every fit of cover strand ``ci`` (see :func:`icp_fits`); returns the ICP iterations run."""
    n_k = roots.shape[1]
    n_e = e_off.size - 1
    a, b = c_off[ci], c_off[ci + 1]
    m = b - a + 1
    target = np.empty((m, 3))
    target[: m - 1] = c_pts[a:b]
    pairs = np.empty((m, 3))
    corr = np.zeros(m, dtype=np.int64)
    seen = np.zeros(max_ne, dtype=np.bool_)
    p = np.empty((3, max_ne))
    dist = np.empty(max_ne)
    n4 = np.empty((4, 4))
    v4 = np.empty((4, 4))
    r = np.empty((3, 3))
    t = np.empty(3)
    q = np.empty(4)
    n_it = 0
    for kk in range(n_k):
        root = roots[ci, kk]
        target[m - 1] = root
        # extent of the cover strand from the root: the example must be at least about this long
        ext = 0.0
        for i in range(m - 1):
            dx = target[i, 0] - root[0]
            dy = target[i, 1] - root[1]
            dz = target[i, 2] - root[2]
            ext = max(ext, np.sqrt(dx * dx + dy * dy + dz * dz))
        az_root = np.arctan2(root[0], root[2])
        bound = threshold * (m - 1)
        for ei in range(n_e):
            if e_length[ei] < 0.8 * ext:
                continue
            ea, eb = e_off[ei], e_off[ei + 1]
            ne = eb - ea
            th = e_turn[ei] * (az_root - e_azimuth[ei]) + jitter[ci, kk]
            e_val, used = _icp_one(target, m, e_pts[ea:eb], ne, th, n_iter, bound, early_iter, early_factor,
                                   pull, corr, pairs, r, t, q, p, dist, n4, v4)
            n_it += used
            if not np.isfinite(e_val):
                continue
            if mode == MODE_MIN:
                err[ci] = min(err[ci], e_val)
                continue
            row = ci
            if mode == MODE_VOTES:
                row = (ci * n_k + kk) * n_e + ei
            if mode == MODE_VOTES and e_val > bound:
                continue
            if mode == MODE_BEST and e_val >= err[row]:
                continue
            err[row] = e_val
            ya, yb, yc = matrix_to_ypr(r)
            coords[row, 0], coords[row, 1], coords[row, 2] = t[0], t[1], t[2]
            coords[row, 3], coords[row, 4], coords[row, 5] = rot_scale * ya, rot_scale * yb, rot_scale * yc
            cnt = 0
            for i in range(m - 1):
                if not seen[corr[i]]:
                    seen[corr[i]] = True
                    cnt += 1
            for i in range(m - 1):
                seen[corr[i]] = False
            if mode == MODE_BEST:
                for u in range(3):
                    for v in range(3):
                        rot[row, 3 * u + v] = r[u, v]
                matched[row] = ei * 65536 + cnt
            else:
                matched[row] = cnt
    return n_it


@nb.njit(cache=True, parallel=True)
def icp_fits(c_pts, c_off, roots, jitter, e_pts, e_off, e_azimuth, e_length, n_iter, threshold, early_iter,
             early_factor, pull, mode, rot_scale, n_threads, e_turn):
    """ICP of every example against every (cover strand ``S``, potential root ``K``); ``E`` examples.

    ``e_turn (E,)``: 1 where an example starts turned toward the root's azimuth (a simulated example, drawn
    at the top of the head), 0 where it starts where it lies (a user-sketched one).

    ``jitter (S, K)`` is added to the initial turn of every fit (stratified over the roots for voting,
    random for the direct baseline). ``threshold`` is T_E (mm², per cover sample). ``n_threads``: the threads
    the loop runs on (``numba.get_num_threads()``), to interleave their shares of the cover strands.

    Returns ``err, coords, rot, matched, iters``:

    * ``mode == MODE_VOTES``: one row per fit (``S·K·E``, row ``(s·K + k)·E + e``): Eq. 3 error (``inf``
      when pruned, skipped or over the Eq. 4 bound), the 6 transformation-space coordinates (float32),
      an empty ``rot`` and the count of distinct example samples matched.
    * ``mode == MODE_BEST``: one row per cover strand, its fit of smallest error whatever the bound:
      error, coordinates, rotation (9) and, in ``matched``, ``example * 65536 + matched samples``.
    * ``mode == MODE_MIN``: one row per cover strand: the smallest error (pruned fits ``inf``).

    ``iters`` is the total ICP iterations run per cover strand (a cost measure).
    """
    n_c = c_off.size - 1
    n_k = roots.shape[1]
    n_e = e_off.size - 1
    rows = n_c * n_k * n_e if mode == MODE_VOTES else n_c
    err = np.full(rows, np.inf)
    coords = np.zeros((rows, 6), dtype=np.float32)
    rot = np.zeros((rows if mode == MODE_BEST else 0, 9))
    matched = np.zeros(rows, dtype=np.int32)
    iters = np.zeros(n_c, dtype=np.int64)
    max_ne = 0
    for ei in range(n_e):
        max_ne = max(max_ne, e_off[ei + 1] - e_off[ei])
    # the threads take equal blocks of the loop: each block gets every n_threads-th strand, so that the
    # blocks mix long and short strands (neighbouring pieces of a long cover strand cost alike)
    order = np.empty(n_c, dtype=np.int64)
    j = 0
    for k in range(n_threads):
        for ci in range(k, n_c, n_threads):
            order[j] = ci
            j += 1
    for jj in nb.prange(n_c):
        ci = order[jj]
        iters[ci] = _fit_strand(ci, c_pts, c_off, roots, jitter, e_pts, e_off, e_azimuth, e_length, n_iter,
                                threshold, early_iter, early_factor, pull, mode, rot_scale, max_ne, err, coords, rot,
                                matched, e_turn)
    return err, coords, rot, matched, iters


# ----------------------------------------------------------------------------------------------- mode search


@nb.njit(cache=True, nogil=True)
def _wrap(d: float, period: float) -> float:
    """``d`` wrapped into ``[-period/2, period/2)``."""
    return d - period * np.floor(d / period + 0.5)


@nb.njit(cache=True, nogil=True)
def _dist2(x: np.ndarray, i: int, q: np.ndarray, period: float) -> float:
    """Squared transformation-space distance of vote ``x[i]`` to ``q`` (yaw and roll wrapped)."""
    d0 = x[i, 0] - q[0]
    d1 = x[i, 1] - q[1]
    d2 = x[i, 2] - q[2]
    d3 = _wrap(x[i, 3] - q[3], period)
    d4 = x[i, 4] - q[4]
    d5 = _wrap(x[i, 5] - q[5], period)
    return d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3 + d4 * d4 + d5 * d5


#: A mean-shift step shorter than this share of σ ends the search.
SHIFT_TOL = 0.02

_CELL_BITS = 15
_CELL_HALF = 1 << (_CELL_BITS - 1)


@nb.njit(cache=True, nogil=True)
def vote_key(e: int, cx: int, cy: int, cz: int) -> int:
    """Sort key of (example, translation cell); cells within ±2^14 (±82 m at σ = 5 mm)."""
    return (((e << _CELL_BITS) + cx + _CELL_HALF) << _CELL_BITS | (cy + _CELL_HALF)) << _CELL_BITS | (cz + _CELL_HALF)


@nb.njit(cache=True)
def vote_keys(x: np.ndarray, example: np.ndarray, sigma: float) -> np.ndarray:
    """Keys of :func:`vote_key` for votes ``x (V, 6)`` of ``example (V,)``."""
    out = np.empty(x.shape[0], dtype=np.int64)
    for i in range(x.shape[0]):
        out[i] = vote_key(example[i], int(np.floor(x[i, 0] / sigma)), int(np.floor(x[i, 1] / sigma)),
                          int(np.floor(x[i, 2] / sigma)))
    return out


@nb.njit(cache=True, nogil=True)
def _cell_range(ukeys: np.ndarray, ustart: np.ndarray, key: int) -> tuple[int, int]:
    j = np.searchsorted(ukeys, key)
    if j < ukeys.size and ukeys[j] == key:
        return ustart[j], ustart[j + 1]
    return 0, 0


@nb.njit(cache=True, nogil=True)
def _kernel_sum(x, active, ukeys, ustart, e, q, sigma, period, acc):
    """Σ K(|q − x_i|/σ) over the active votes of example ``e`` within σ; ``acc`` (7,) receives the sum of
    the (wrapped) offsets ``x_i − q`` in 0..5 and the count in 6 (for a mean-shift step)."""
    s2 = sigma * sigma
    cx = int(np.floor(q[0] / sigma))
    cy = int(np.floor(q[1] / sigma))
    cz = int(np.floor(q[2] / sigma))
    for k in range(7):
        acc[k] = 0.0
    total = 0.0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            for dz in range(-1, 2):
                a, b = _cell_range(ukeys, ustart, vote_key(e, cx + dx, cy + dy, cz + dz))
                for i in range(a, b):
                    if not active[i]:
                        continue
                    d2 = _dist2(x, i, q, period)
                    if d2 >= s2:
                        continue
                    total += 1.0 - d2 / s2
                    acc[0] += x[i, 0] - q[0]
                    acc[1] += x[i, 1] - q[1]
                    acc[2] += x[i, 2] - q[2]
                    acc[3] += _wrap(x[i, 3] - q[3], period)
                    acc[4] += x[i, 4] - q[4]
                    acc[5] += _wrap(x[i, 5] - q[5], period)
                    acc[6] += 1.0
    return total


@nb.njit(cache=True, nogil=True)
def _shift_to_mode(x, active, ukeys, ustart, e, q, sigma, period, max_iter):
    """Mean-shift ``q`` (6,) in place to a mode of the active votes of example ``e``.

    Stops when a step moves less than ``SHIFT_TOL`` × σ (the kernel cannot tell such positions apart)
    or after ``max_iter`` steps.
    """
    acc = np.empty(7)
    for _ in range(max_iter):
        _kernel_sum(x, active, ukeys, ustart, e, q, sigma, period, acc)
        if acc[6] == 0:
            return
        moved = 0.0
        for k in range(6):
            step = acc[k] / acc[6]
            q[k] += step
            moved = max(moved, abs(step))
        q[3] = _wrap(q[3], period)
        q[5] = _wrap(q[5], period)
        if moved < SHIFT_TOL * sigma:
            return


@nb.njit(cache=True, parallel=True)
def mean_shift(x, active, ukeys, ustart, seed_rows, vote_example, sigma, period, max_iter):
    """Modes reached by mean-shift from the votes ``seed_rows``: ``(n, 6)`` coordinates."""
    out = np.empty((seed_rows.size, 6))
    for j in nb.prange(seed_rows.size):
        i = seed_rows[j]
        q = np.empty(6)
        for k in range(6):
            q[k] = x[i, k]
        _shift_to_mode(x, active, ukeys, ustart, vote_example[i], q, sigma, period, max_iter)
        for k in range(6):
            out[j, k] = q[k]
    return out


# ------------------------------------------------------------------------ cover points in a dense grid


@nb.njit(cache=True, nogil=True)
def _matched_count(curve, ne, g_pts, g_strand, starts, origin, dims, cell, radius, claimed):
    """C(T): samples of ``curve[:ne]`` with a cover sample of an unclaimed strand within ``radius``."""
    r2 = radius * radius
    cnt = 0
    for j in range(ne):
        px, py, pz = curve[j, 0], curve[j, 1], curve[j, 2]
        x0, x1 = cell_span(px, origin[0], cell, radius, dims[0])
        y0, y1 = cell_span(py, origin[1], cell, radius, dims[1])
        z0, z1 = cell_span(pz, origin[2], cell, radius, dims[2])
        hit = False
        for ix in range(x0, x1):
            for iy in range(y0, y1):
                row = (ix * dims[1] + iy) * dims[2]
                for p in range(starts[row + z0], starts[row + z1]):
                    if claimed[g_strand[p]]:
                        continue
                    dx, dy, dz = g_pts[p, 0] - px, g_pts[p, 1] - py, g_pts[p, 2] - pz
                    if dx * dx + dy * dy + dz * dz <= r2:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                break
        if hit:
            cnt += 1
    return cnt


@nb.njit(cache=True, nogil=True)
def _transform_curve(e_pts, ea, ne, q, rot_scale, r, curve):
    """``curve[:ne] = R(q) @ example + t(q)`` for the example points ``e_pts[ea:ea+ne]``."""
    ypr_to_matrix(q[3] / rot_scale, q[4] / rot_scale, q[5] / rot_scale, r)
    for j in range(ne):
        p = e_pts[ea + j]
        for a in range(3):
            curve[j, a] = r[a, 0] * p[0] + r[a, 1] * p[1] + r[a, 2] * p[2] + q[a]


@nb.njit(cache=True, parallel=True)
def score_modes(x, active, ukeys, ustart, modes, mode_example, g_pts, g_strand, starts, origin, dims, cell, e_pts,
                e_off, threshold, sigma, period, rot_scale, claimed):
    """``C(T)`` and ``Σ K`` of every mode (Eq. 5) with the current active votes and claimed strands."""
    c_out = np.zeros(modes.shape[0])
    k_out = np.zeros(modes.shape[0])
    radius = np.sqrt(threshold)
    max_ne = 0
    for ei in range(e_off.size - 1):
        max_ne = max(max_ne, e_off[ei + 1] - e_off[ei])
    for mi in nb.prange(modes.shape[0]):
        acc = np.empty(7)
        curve = np.empty((max_ne, 3))
        r = np.empty((3, 3))
        e = mode_example[mi]
        k_sum = _kernel_sum(x, active, ukeys, ustart, e, modes[mi], sigma, period, acc)
        if k_sum <= 0:
            continue
        ea, ne = e_off[e], e_off[e + 1] - e_off[e]
        _transform_curve(e_pts, ea, ne, modes[mi], rot_scale, r, curve)
        k_out[mi] = k_sum
        c_out[mi] = _matched_count(curve, ne, g_pts, g_strand, starts, origin, dims, cell, radius, claimed)
    return c_out, k_out


# ------------------------------------------------------------------------------------------ a max-heap


@nb.njit(cache=True, nogil=True)
def _heap_push(keys, vals, n, key, val):
    i = n
    keys[i] = key
    vals[i] = val
    while i > 0:
        p = (i - 1) // 2
        if keys[p] >= keys[i]:
            break
        keys[p], keys[i] = keys[i], keys[p]
        vals[p], vals[i] = vals[i], vals[p]
        i = p
    return n + 1


@nb.njit(cache=True, nogil=True)
def _heap_pop(keys, vals, n):
    """Remove the top (returned by the caller beforehand as ``keys[0], vals[0]``); returns the new size."""
    n -= 1
    keys[0] = keys[n]
    vals[0] = vals[n]
    i = 0
    while True:
        a = 2 * i + 1
        b = a + 1
        big = i
        if a < n and keys[a] > keys[big]:
            big = a
        if b < n and keys[b] > keys[big]:
            big = b
        if big == i:
            break
        keys[big], keys[i] = keys[i], keys[big]
        vals[big], vals[i] = vals[i], vals[big]
        i = big
    return n


# ------------------------------------------------------------------------------------------ extraction


@nb.njit(cache=True)
def extract_clusters(x, vote_example, vote_strand, ukeys, ustart, active, modes, mode_example, mode_c, mode_k, by_strand,
                     by_strand_start, c_pts, c_off, g_pts, g_strand, starts, origin, dims, cell, e_pts, e_off,
                     threshold, sigma, period, rot_scale, max_clusters, min_strands, claimed, out_q, out_e,
                     out_density, out_matched, out_members, out_member_start, n_out, e_weight):
    """The paper's iterative mode extraction (§5) over candidate ``modes (M, 6)`` of ``mode_example``.

    Lazy greedy: scores ``ρ = C(T) Σ K`` (active votes within σ; C over unclaimed cover samples within
    ``sqrt(T_E)``) sit in a max-heap and are recomputed when popped; a popped mode whose fresh score still
    beats the next one is dominant. It is mean-shifted once more over the active votes, its example is
    transformed, and every unclaimed cover strand meeting Eq. 4 against it (Σ of squared distances to the
    nearest example sample ≤ T_E · n) joins the cluster when there are at least ``min_strands``; the
    members' votes (of every example) are deactivated and the mode goes back in the heap.

    ``active (V,)``, ``claimed (S,)`` and the ``out_*`` arrays are updated in place (``out_members`` holds
    the member strands of cluster ``k`` at ``out_member_start[k]:out_member_start[k + 1]``; a strand joins
    one cluster at most, so ``S`` rows always suffice); returns the number of clusters, ``n_out`` plus
    those found here. ``e_weight (E,)`` multiplies the scores of each example's modes (a prior: user-sketched
    examples first).
    """
    n_modes = modes.shape[0]
    radius = np.sqrt(threshold)
    max_ne = 0
    for ei in range(e_off.size - 1):
        max_ne = max(max_ne, e_off[ei + 1] - e_off[ei])
    curve = np.empty((max_ne, 3))
    r = np.empty((3, 3))
    acc = np.empty(7)
    keys = np.empty(n_modes + 1)
    vals = np.empty(n_modes + 1, dtype=np.int64)
    n_heap = 0
    pos = modes.copy()
    c_mode = mode_c.copy()
    for mi in range(n_modes):
        if mode_c[mi] * mode_k[mi] > 0:
            n_heap = _heap_push(keys, vals, n_heap, mode_c[mi] * mode_k[mi] * e_weight[mode_example[mi]], mi)
    n_s = c_off.size - 1
    cand_mark = np.zeros(n_s, dtype=np.bool_)
    cand = np.empty(n_s, dtype=np.int64)
    n_member_total = out_member_start[n_out]
    while n_heap > 0 and n_out < max_clusters:
        mi = vals[0]
        n_heap = _heap_pop(keys, vals, n_heap)
        e = mode_example[mi]
        ea, ne = e_off[e], e_off[e + 1] - e_off[e]
        q = pos[mi]
        k_sum = _kernel_sum(x, active, ukeys, ustart, e, q, sigma, period, acc)
        fresh = c_mode[mi] * k_sum * e_weight[e]
        if fresh <= 0:
            continue
        if n_heap > 0 and fresh < keys[0] * (1.0 - 1e-9):
            n_heap = _heap_push(keys, vals, n_heap, fresh, mi)  # stale: back in line with its fresh score
            continue
        _shift_to_mode(x, active, ukeys, ustart, e, q, sigma, period, 10)
        _transform_curve(e_pts, ea, ne, q, rot_scale, r, curve)
        c_t = _matched_count(curve, ne, g_pts, g_strand, starts, origin, dims, cell, radius, claimed)
        c_mode[mi] = c_t
        # candidates: unclaimed strands with a sample within sqrt(T_E) of an example sample
        n_cand = 0
        r2 = radius * radius
        for j in range(ne):
            px, py, pz = curve[j, 0], curve[j, 1], curve[j, 2]
            x0, x1 = cell_span(px, origin[0], cell, radius, dims[0])
            y0, y1 = cell_span(py, origin[1], cell, radius, dims[1])
            z0, z1 = cell_span(pz, origin[2], cell, radius, dims[2])
            for ix in range(x0, x1):
                for iy in range(y0, y1):
                    row = (ix * dims[1] + iy) * dims[2]
                    for p in range(starts[row + z0], starts[row + z1]):
                        s = g_strand[p]
                        if claimed[s] or cand_mark[s]:
                            continue
                        dx, dy, dz = g_pts[p, 0] - px, g_pts[p, 1] - py, g_pts[p, 2] - pz
                        if dx * dx + dy * dy + dz * dz <= r2:
                            cand_mark[s] = True
                            cand[n_cand] = s
                            n_cand += 1
        n_mem = 0
        for k in range(n_cand):
            s = cand[k]
            cand_mark[s] = False
            a, b = c_off[s], c_off[s + 1]
            total = 0.0
            for i in range(a, b):
                bd = 1e300
                for j in range(ne):
                    dx = c_pts[i, 0] - curve[j, 0]
                    dy = c_pts[i, 1] - curve[j, 1]
                    dz = c_pts[i, 2] - curve[j, 2]
                    d = dx * dx + dy * dy + dz * dz
                    if d < bd:
                        bd = d
                total += bd
            if total <= threshold * (b - a):
                cand[n_mem] = s  # members compacted to the front (k >= n_mem always)
                n_mem += 1
        if n_mem < min_strands:
            continue
        for k in range(n_mem):
            s = cand[k]
            claimed[s] = True
            out_members[n_member_total + k] = s
            for v in range(by_strand_start[s], by_strand_start[s + 1]):
                active[by_strand[v]] = False
        n_member_total += n_mem
        for k in range(6):
            out_q[n_out, k] = q[k]
        out_e[n_out] = e
        out_density[n_out] = fresh
        out_matched[n_out] = c_t
        n_out += 1
        out_member_start[n_out] = n_member_total
        k_sum = _kernel_sum(x, active, ukeys, ustart, e, q, sigma, period, acc)
        if k_sum > 0:  # the same example may explain another wisp nearby
            n_heap = _heap_push(keys, vals, n_heap, c_t * k_sum * e_weight[e], mi)
    return n_out
