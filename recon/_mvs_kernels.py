"""Compiled (numba) kernels of the hair stereo: PatchMatch, depth-map consistency, 3D orientation sums, splatting.

Everything here takes plain arrays (float32 images, float64 camera matrices) so that the kernels can be
cached (``cache=True``), run without the GIL, and be tested apart from the dataclasses of :mod:`recon.mvs`.

Conventions shared by every kernel:

* Images are ``(H, W)`` arrays whose element ``[r, c]`` is centred on the pixel coordinate
  ``(u, v) = (c + 0.5, r + 0.5)`` (COLMAP's convention, see :mod:`recon.colmap_model`).
* Intrinsics are ``(4,)`` float64 ``(fx, fy, cx, cy)`` of an undistorted pinhole camera at the array's
  resolution. Poses are world-to-camera ``R (3, 3)``, ``t (3,)`` float64: ``x_cam = R x_world + t``.
* Depth is the camera-frame ``z`` in mm; 0 means "no depth". Normals are camera-frame unit vectors that
  face the camera (``n · ray < 0``).
* Orientation fields are ``(H, W, 2)`` float32 doubled-angle vectors ``c · (cos 2θ, sin 2θ)``, with ``θ``
  the image-plane angle from +u toward +v and ``c ∈ [0, 1]`` its confidence (0 outside the hair mask).
  Doubled angles make the sign-free orientation a plain vector that can be averaged and interpolated.

Random numbers are a counter-based hash of (seed, pixel, iteration, draw), so results do not depend on the
thread schedule.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = [
    "consistency_kernel",
    "hull_votes_kernel",
    "orientation_sums_kernel",
    "patchmatch_kernel",
    "propagation_offsets",
    "splat_kernel",
]

# the Gipuma "fast red-black" neighbourhood: opposite-colour pixels at distance 1 and 5 (dx + dy odd)
_OFFSETS = np.array(
    [[0, -1], [0, 1], [-1, 0], [1, 0], [0, -5], [0, 5], [-5, 0], [5, 0], [-2, -1], [2, 1], [1, -2], [-1, 2]],
    dtype=np.int64,
)


def propagation_offsets(n: int) -> np.ndarray:
    """``(n, 2)`` int64 ``(dy, dx)`` offsets of the pixels whose planes PatchMatch propagates (n ≤ 12)."""
    return _OFFSETS[: max(1, min(int(n), _OFFSETS.shape[0]))].copy()


# ---------------------------------------------------------------------------------------------- helpers
@nb.njit(cache=True, nogil=True)
def _row_order(h: int) -> np.ndarray:
    """Rows 0, 16, 32, ..., 1, 17, ...: numba's ``prange`` hands each thread one contiguous block of the
    iteration space, so iterating in this order gives every thread rows spread over the whole image (hair
    fills some bands of an image far more than others; contiguous blocks of rows would leave threads idle)."""
    out = np.empty(h, np.int64)
    i = 0
    for k in range(16):
        for r in range(k, h, 16):
            out[i] = r
            i += 1
    return out


@nb.njit(cache=True, nogil=True, inline="always")
def _hash01(seed: np.uint64, a: np.int64, b: int, c: int) -> float:
    """Uniform [0, 1) from a splitmix64 hash of (seed, a, b, c)."""
    x = seed ^ (np.uint64(a) * np.uint64(0x9E3779B97F4A7C15))
    x ^= np.uint64(b) * np.uint64(0xBF58476D1CE4E5B9)
    x ^= np.uint64(c) * np.uint64(0x94D049BB133111EB)
    x += np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    x = x ^ (x >> np.uint64(31))
    return float(x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@nb.njit(cache=True, nogil=True, inline="always")
def _bilinear2(img: np.ndarray, h: int, w: int, u: float, v: float) -> tuple[float, float]:
    """Bilinear sample of a two-channel ``img[:h, :w, :2]``; zeros outside."""
    x = u - 0.5
    y = v - 0.5
    if not (x >= 0.0 and y >= 0.0 and x <= w - 1.0 and y <= h - 1.0):
        return 0.0, 0.0
    x0 = min(int(x), w - 2) if w > 1 else 0
    y0 = min(int(y), h - 2) if h > 1 else 0
    fx = x - x0
    fy = y - y0
    x1 = min(x0 + 1, w - 1)
    y1 = min(y0 + 1, h - 1)
    w00 = (1.0 - fx) * (1.0 - fy)
    w01 = fx * (1.0 - fy)
    w10 = (1.0 - fx) * fy
    w11 = fx * fy
    a = img[y0, x0, 0] * w00 + img[y0, x1, 0] * w01 + img[y1, x0, 0] * w10 + img[y1, x1, 0] * w11
    b = img[y0, x0, 1] * w00 + img[y0, x1, 1] * w01 + img[y1, x0, 1] * w10 + img[y1, x1, 1] * w11
    return a, b


_FAST = {"contract", "arcp", "reassoc", "afn"}  # no "nnan"/"ninf": the kernels test for NaN on purpose


@nb.njit(cache=True, nogil=True, inline="always", fastmath=_FAST)
def _sample3(gray: np.ndarray, fld: np.ndarray, h: int, w: int, u: float, v: float) -> tuple[float, float, float]:
    """Bilinear grey level and two-channel field at COLMAP pixel ``(u, v)`` (shared weights); NaN grey outside."""
    x = u - 0.5
    y = v - 0.5
    if not (x >= 0.0 and y >= 0.0 and x <= w - 1.0 and y <= h - 1.0):
        return np.nan, 0.0, 0.0
    x0 = min(int(x), w - 2) if w > 1 else 0
    y0 = min(int(y), h - 2) if h > 1 else 0
    fx = x - x0
    fy = y - y0
    x1 = min(x0 + 1, w - 1)
    y1 = min(y0 + 1, h - 1)
    w00 = (1.0 - fx) * (1.0 - fy)
    w01 = fx * (1.0 - fy)
    w10 = (1.0 - fx) * fy
    w11 = fx * fy
    g = gray[y0, x0] * w00 + gray[y0, x1] * w01 + gray[y1, x0] * w10 + gray[y1, x1] * w11
    a = fld[y0, x0, 0] * w00 + fld[y0, x1, 0] * w01 + fld[y1, x0, 0] * w10 + fld[y1, x1, 0] * w11
    c = fld[y0, x0, 1] * w00 + fld[y0, x1, 1] * w01 + fld[y1, x0, 1] * w10 + fld[y1, x1, 1] * w11
    return g, a, c


# ---------------------------------------------------------------------------------------------- matching cost
@nb.njit(cache=True, nogil=True, fastmath=_FAST)
def _view_cost(
    x: int,
    y: int,
    depth: float,
    nx: float,
    ny: float,
    nz: float,
    ref_gray: np.ndarray,
    ref_dir: np.ndarray,
    ref_w: np.ndarray,
    ref_k: np.ndarray,
    src_gray: np.ndarray,
    src_field: np.ndarray,
    src_hw: np.ndarray,
    src_r: np.ndarray,
    src_t: np.ndarray,
    src_k: np.ndarray,
    s: int,
    radius: int,
    step: int,
    w_ori: float,
) -> float:
    """Matching cost in [0, 2] of the plane (depth, normal) at ref pixel (x, y) against source view ``s``.

    ``(1 - w_ori) (1 - NCC) + w_ori (1 - S)`` with NCC the normalised cross-correlation of the grey patch
    (hair pixels of the reference only) and ``S`` the mean agreement ``cos 2Δθ`` between the reference's
    orientation carried through the plane-induced homography (its Jacobian) and the source's orientation
    field (confidence-weighted; 0 where the source sees no hair). 2 when too little of the patch lands.
    """
    fx, fy, cx, cy = ref_k[0], ref_k[1], ref_k[2], ref_k[3]
    ax = (x + 0.5 - cx) / fx
    ay = (y + 0.5 - cy) / fy
    rho = depth * (nx * ax + ny * ay + nz)  # n . P0 with P0 = depth * (ax, ay, 1)
    if abs(rho) < 1e-9:
        return 2.0
    # M = R + t n^T / rho (camera plane homography in normalised coordinates), then H = K_s M K_r^-1
    t0, t1, t2 = src_t[s, 0] / rho, src_t[s, 1] / rho, src_t[s, 2] / rho
    m00 = src_r[s, 0, 0] + t0 * nx
    m01 = src_r[s, 0, 1] + t0 * ny
    m02 = src_r[s, 0, 2] + t0 * nz
    m10 = src_r[s, 1, 0] + t1 * nx
    m11 = src_r[s, 1, 1] + t1 * ny
    m12 = src_r[s, 1, 2] + t1 * nz
    m20 = src_r[s, 2, 0] + t2 * nx
    m21 = src_r[s, 2, 1] + t2 * ny
    m22 = src_r[s, 2, 2] + t2 * nz
    sfx, sfy, scx, scy = src_k[s, 0], src_k[s, 1], src_k[s, 2], src_k[s, 3]
    # H = K_s M K_r^-1 with K_r^-1 q = ((u - cx)/fx, (v - cy)/fy, 1)
    h00 = (sfx * m00 + scx * m20) / fx
    h01 = (sfx * m01 + scx * m21) / fy
    h02 = sfx * m02 + scx * m22 - h00 * cx - h01 * cy
    h10 = (sfy * m10 + scy * m20) / fx
    h11 = (sfy * m11 + scy * m21) / fy
    h12 = sfy * m12 + scy * m22 - h10 * cx - h11 * cy
    h20 = m20 / fx
    h21 = m21 / fy
    h22 = m22 - h20 * cx - h21 * cy
    hh = src_hw[s, 0]
    ww = src_hw[s, 1]
    sg = src_gray[s]
    sf = src_field[s]
    rh = ref_gray.shape[0]
    rw = ref_gray.shape[1]
    sw = 0.0
    sa = 0.0
    sb = 0.0
    saa = 0.0
    sbb = 0.0
    sab = 0.0
    so = 0.0
    sow = 0.0
    n_in = 0
    n_all = 0
    for j in range(-radius, radius + 1, step):
        yy = y + j
        if yy < 0 or yy >= rh:
            continue
        for i in range(-radius, radius + 1, step):
            xx = x + i
            if xx < 0 or xx >= rw:
                continue
            wq = ref_w[yy, xx]
            if wq <= 0.0:
                continue
            n_all += 1
            u = xx + 0.5
            v = yy + 0.5
            hz = h20 * u + h21 * v + h22
            if hz <= 1e-9:
                continue
            us = (h00 * u + h01 * v + h02) / hz
            vs = (h10 * u + h11 * v + h12) / hz
            b, fa, fb = _sample3(sg, sf, hh, ww, us, vs)
            if b != b:
                continue
            n_in += 1
            a = ref_gray[yy, xx]
            sw += 1.0
            sa += a
            sb += b
            saa += a * a
            sbb += b * b
            sab += a * b
            # orientation: J (cos, sin) with J the homography's Jacobian (up to the 1/hz factor)
            dc = ref_dir[yy, xx, 0]
            ds = ref_dir[yy, xx, 1]
            cw = ref_dir[yy, xx, 2]
            if cw > 0.0:
                px = (h00 - us * h20) * dc + (h01 - us * h21) * ds
                py = (h10 - vs * h20) * dc + (h11 - vs * h21) * ds
                nn = px * px + py * py
                if nn > 1e-18:
                    so += cw * ((px * px - py * py) * fa + 2.0 * px * py * fb) / nn
                    sow += cw
    if n_all == 0 or n_in * 2 < n_all or sw < 3.0:
        return 2.0
    va = saa - sa * sa / sw
    vb = sbb - sb * sb / sw
    ncc = 0.0
    if va > 1e-10 * sw and vb > 1e-10 * sw:
        ncc = (sab - sa * sb / sw) / np.sqrt(va * vb)
    ori = so / sow if sow > 0.0 else 0.0
    return (1.0 - w_ori) * (1.0 - ncc) + w_ori * (1.0 - ori)


@nb.njit(cache=True, nogil=True)
def _hyp_cost(
    x: int,
    y: int,
    depth: float,
    nx: float,
    ny: float,
    nz: float,
    ref_gray: np.ndarray,
    ref_dir: np.ndarray,
    ref_w: np.ndarray,
    ref_k: np.ndarray,
    src_gray: np.ndarray,
    src_field: np.ndarray,
    src_hw: np.ndarray,
    src_r: np.ndarray,
    src_t: np.ndarray,
    src_k: np.ndarray,
    radius: int,
    step: int,
    w_ori: float,
    n_best: int,
    scratch: np.ndarray,
) -> float:
    """Mean of the ``n_best`` smallest per-view costs (occlusion-robust aggregation); ``scratch`` (≥ K,) float64."""
    k = src_r.shape[0]
    for s in range(k):
        c = _view_cost(
            x, y, depth, nx, ny, nz, ref_gray, ref_dir, ref_w, ref_k, src_gray, src_field, src_hw, src_r, src_t, src_k,
            s, radius, step, w_ori,
        )  # fmt: skip
        # insertion into the sorted prefix
        p = s
        while p > 0 and scratch[p - 1] > c:
            scratch[p] = scratch[p - 1]
            p -= 1
        scratch[p] = c
    m = min(n_best, k)
    total = 0.0
    for s in range(m):
        total += scratch[s]
    return total / m


@nb.njit(cache=True, nogil=True, inline="always")
def _random_normal(ax: float, ay: float, seed: np.uint64, key: np.int64, it: int, draw: int, spread: float):
    """A unit normal facing the camera: the ray's reverse tilted by a random vector of norm ≤ ``spread``."""
    rn = np.sqrt(ax * ax + ay * ay + 1.0)
    bx, by, bz = -ax / rn, -ay / rn, -1.0 / rn
    gx = 2.0 * _hash01(seed, key, it, draw) - 1.0
    gy = 2.0 * _hash01(seed, key, it, draw + 1) - 1.0
    gz = 2.0 * _hash01(seed, key, it, draw + 2) - 1.0
    nx, ny, nz = bx + spread * gx, by + spread * gy, bz + spread * gz
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / nn, ny / nn, nz / nn
    if nx * ax + ny * ay + nz >= -0.05 * rn:  # grazing or back-facing: fall back to fronto-parallel
        return bx, by, bz
    return nx, ny, nz


@nb.njit(cache=True, nogil=True, parallel=True)
def patchmatch_kernel(
    ref_gray: np.ndarray,
    ref_dir: np.ndarray,
    ref_w: np.ndarray,
    ref_k: np.ndarray,
    src_gray: np.ndarray,
    src_field: np.ndarray,
    src_hw: np.ndarray,
    src_r: np.ndarray,
    src_t: np.ndarray,
    src_k: np.ndarray,
    depth: np.ndarray,
    normal: np.ndarray,
    cost: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    offsets: np.ndarray,
    params: np.ndarray,
    seed: np.uint64,
    initialise: bool,
) -> None:
    """Red-black PatchMatch over the reference's hair pixels; ``depth``/``normal``/``cost`` updated in place.

    Args:
        ref_gray: ``(H, W)`` float32 grey reference. ref_dir: ``(H, W, 3)`` float32 ``(cos θ, sin θ, conf)``.
        ref_w: ``(H, W)`` float32, > 0 on the pixels to reconstruct and to use in patches (the hair mask).
        ref_k: ``(4,)`` intrinsics of the reference.
        src_gray: ``(K, Hs, Ws)`` float32 grey sources (zero-padded); src_field: ``(K, Hs, Ws, 2)`` doubled-angle
            orientation fields; src_hw: ``(K, 2)`` int64 true sizes; src_r/src_t: ``(K, 3, 3)``/``(K, 3)``
            reference-camera → source-camera transforms; src_k: ``(K, 4)`` intrinsics.
        depth, normal, cost: ``(H, W)``, ``(H, W, 3)``, ``(H, W)`` float32 state (random initialisation when
            ``initialise``; otherwise the given state is scored first and then improved).
        lo, hi: ``(H, W)`` float32 per-pixel depth interval of the hypotheses, mm.
        offsets: ``(P, 2)`` int64 propagation offsets ``(dy, dx)`` with odd ``dy + dx``.
        params: float64 ``[iterations, radius, step, w_ori, n_best, depth_perturbation (fraction of range),
            normal_perturbation, random_restarts (0/1), perturbation decay per iteration]``.
        seed: random seed.
    """
    n_iter = int(params[0])
    radius = int(params[1])
    step = int(params[2])
    w_ori = params[3]
    n_best = int(params[4])
    dpert0 = params[5]
    npert0 = params[6]
    restarts = params[7] > 0.5
    decay = params[8]
    h, w = ref_gray.shape
    k = src_r.shape[0]
    fx, fy, cx, cy = ref_k[0], ref_k[1], ref_k[2], ref_k[3]

    rows = _row_order(h)
    # initial hypotheses and their costs
    for yi in nb.prange(h):
        y = rows[yi]
        scratch = np.empty(k + 1)
        ay = (y + 0.5 - cy) / fy
        for x in range(w):
            if ref_w[y, x] <= 0.0:
                depth[y, x] = 0.0
                cost[y, x] = 2.0
                continue
            ax = (x + 0.5 - cx) / fx
            key = np.int64(y * w + x)
            if initialise or not (depth[y, x] > lo[y, x] and depth[y, x] < hi[y, x]):
                d = lo[y, x] + (hi[y, x] - lo[y, x]) * _hash01(seed, key, -1, 0)
                nx, ny, nz = _random_normal(ax, ay, seed, key, -1, 1, 0.6)
                depth[y, x] = d
                normal[y, x, 0] = nx
                normal[y, x, 1] = ny
                normal[y, x, 2] = nz
            cost[y, x] = _hyp_cost(
                x, y, depth[y, x], normal[y, x, 0], normal[y, x, 1], normal[y, x, 2], ref_gray, ref_dir, ref_w, ref_k,
                src_gray, src_field, src_hw, src_r, src_t, src_k, radius, step, w_ori, n_best, scratch,
            )  # fmt: skip

    n_off = offsets.shape[0]
    for it in range(n_iter):
        dscale = dpert0 * decay**it
        npert = npert0 * decay**it
        for colour in range(2):
            for yi in nb.prange(h):
                y = rows[yi]
                scratch = np.empty(k + 1)
                ay = (y + 0.5 - cy) / fy
                for x in range((y + colour) % 2, w, 2):
                    if ref_w[y, x] <= 0.0:
                        continue
                    ax = (x + 0.5 - cx) / fx
                    key = np.int64(y * w + x)
                    dmin = lo[y, x]
                    dmax = hi[y, x]
                    dpert = dscale * (dmax - dmin)
                    bd = depth[y, x]
                    bnx, bny, bnz = normal[y, x, 0], normal[y, x, 1], normal[y, x, 2]
                    bc = cost[y, x]
                    # propagation: the neighbours' planes, intersected with this pixel's ray
                    for o in range(n_off):
                        yy = y + offsets[o, 0]
                        xx = x + offsets[o, 1]
                        if yy < 0 or yy >= h or xx < 0 or xx >= w or ref_w[yy, xx] <= 0.0:
                            continue
                        dn = depth[yy, xx]
                        if not dn > 0.0:
                            continue
                        qx, qy, qz = normal[yy, xx, 0], normal[yy, xx, 1], normal[yy, xx, 2]
                        ax2 = (xx + 0.5 - cx) / fx
                        ay2 = (yy + 0.5 - cy) / fy
                        den = qx * ax + qy * ay + qz
                        if abs(den) < 1e-6:
                            continue
                        d = dn * (qx * ax2 + qy * ay2 + qz) / den
                        if not (d > dmin and d < dmax):
                            continue
                        if qx * ax + qy * ay + qz >= 0.0:
                            continue
                        if abs(d - bd) <= 1e-4 * bd and qx * bnx + qy * bny + qz * bnz > 0.99995:
                            continue  # the plane this pixel already holds (common once a region has converged)
                        c = _hyp_cost(
                            x, y, d, qx, qy, qz, ref_gray, ref_dir, ref_w, ref_k, src_gray, src_field, src_hw, src_r, src_t,
                            src_k, radius, step, w_ori, n_best, scratch,
                        )  # fmt: skip
                        if c < bc:
                            bc, bd, bnx, bny, bnz = c, d, qx, qy, qz
                    # refinement: perturbed depth and normal, perturbed depth only, and (early on) a random restart
                    for r in range(3):
                        if r == 2 and not restarts:
                            break
                        base = 16 * (r + 1)
                        if r == 2:
                            d = dmin + (dmax - dmin) * _hash01(seed, key, it, base)
                            nx, ny, nz = _random_normal(ax, ay, seed, key, it, base + 1, 0.6)
                        else:
                            scale = 1.0 if r == 0 else 0.25
                            d = bd + scale * dpert * (2.0 * _hash01(seed, key, it, base) - 1.0)
                            if r == 0:
                                gx = 2.0 * _hash01(seed, key, it, base + 1) - 1.0
                                gy = 2.0 * _hash01(seed, key, it, base + 2) - 1.0
                                gz = 2.0 * _hash01(seed, key, it, base + 3) - 1.0
                                nx, ny, nz = bnx + npert * gx, bny + npert * gy, bnz + npert * gz
                                nn = np.sqrt(nx * nx + ny * ny + nz * nz)
                                nx, ny, nz = nx / nn, ny / nn, nz / nn
                                if nx * ax + ny * ay + nz >= -0.05:
                                    nx, ny, nz = bnx, bny, bnz
                            else:
                                nx, ny, nz = bnx, bny, bnz
                        if not (d > dmin and d < dmax):
                            continue
                        c = _hyp_cost(
                            x, y, d, nx, ny, nz, ref_gray, ref_dir, ref_w, ref_k, src_gray, src_field, src_hw, src_r, src_t,
                            src_k, radius, step, w_ori, n_best, scratch,
                        )  # fmt: skip
                        if c < bc:
                            bc, bd, bnx, bny, bnz = c, d, nx, ny, nz
                    depth[y, x] = bd
                    normal[y, x, 0] = bnx
                    normal[y, x, 1] = bny
                    normal[y, x, 2] = bnz
                    cost[y, x] = bc


# ---------------------------------------------------------------------------------------------- consistency
@nb.njit(cache=True, nogil=True, parallel=True)
def consistency_kernel(
    ref: int,
    depths: np.ndarray,
    sizes: np.ndarray,
    ks: np.ndarray,
    rs: np.ndarray,
    ts: np.ndarray,
    candidates: np.ndarray,
    max_px: float,
    max_rel: float,
    masks: np.ndarray,
    mask_scale: np.ndarray,
    mask_views: int,
    out_points: np.ndarray,
    out_support: np.ndarray,
    out_violations: np.ndarray,
    out_off_mask: np.ndarray,
) -> None:
    """Multi-view geometric consistency of view ``ref``'s depth map against the views ``candidates``.

    A pixel's 3D point ``X`` agrees with view ``s`` when ``s``'s depth at the projection of ``X`` back-projects
    to a point whose reprojection into ``ref`` lies within ``max_px`` pixels and whose depth (in ``ref``)
    differs from the pixel's by at most ``max_rel`` (relative). It violates ``s`` when ``X`` lies clearly in
    front of what ``s`` saw there (it would have hidden ``s``'s surface: ``z_s(X) < D_s (1 - 3 max_rel)``).
    ``X`` is **off the mask** of one of the first ``mask_views`` candidates ``s`` when it projects into ``s``'s
    image, is not hidden behind ``s``'s surface (``z_s(X) <= D_s (1 + 3 max_rel)``, or ``s`` has no depth
    there) and lands on a zero of ``s``'s hair mask.

    Args:
        depths: ``(V, Hm, Wm)`` float32 depth maps (zero-padded to a common size), sizes ``(V, 2)`` int64.
        ks, rs, ts: ``(V, 4)``, ``(V, 3, 3)``, ``(V, 3)`` float64 intrinsics and world-to-camera poses.
        candidates: ``(C,)`` int64 views to test.
        masks: ``(V, Hk, Wk)`` uint8 hair masks (1 = hair) at their own resolution, zero-padded; mask_scale
            ``(V, 2)`` float64 mask pixels per depth-map pixel along ``u`` and ``v``; mask_views: how many of the
            candidates (the first) judge by their masks (0: none, and the masks are not read).
        out_points: ``(H, W, 3)`` float64 world points, the mean over the pixel and its consistent views.
        out_support: ``(H, W)`` int32 number of consistent views (the reference not counted), -1 without depth.
        out_violations: ``(H, W)`` int32 number of free-space violations.
        out_off_mask: ``(H, W)`` int32 number of those candidates that see ``X`` off their hair mask.
    """
    h, w = sizes[ref, 0], sizes[ref, 1]
    fx, fy, cx, cy = ks[ref, 0], ks[ref, 1], ks[ref, 2], ks[ref, 3]
    r = rs[ref]
    t = ts[ref]
    rows = _row_order(h)
    for yi in nb.prange(h):
        y = rows[yi]
        for x in range(w):
            d = depths[ref, y, x]
            if not d > 0.0:
                out_support[y, x] = -1
                out_violations[y, x] = 0
                out_off_mask[y, x] = 0
                out_points[y, x, 0] = 0.0
                out_points[y, x, 1] = 0.0
                out_points[y, x, 2] = 0.0
                continue
            # camera point and world point of the pixel
            pcx = d * (x + 0.5 - cx) / fx
            pcy = d * (y + 0.5 - cy) / fy
            pcz = d
            qx, qy, qz = pcx - t[0], pcy - t[1], pcz - t[2]
            wx = r[0, 0] * qx + r[1, 0] * qy + r[2, 0] * qz
            wy = r[0, 1] * qx + r[1, 1] * qy + r[2, 1] * qz
            wz = r[0, 2] * qx + r[1, 2] * qy + r[2, 2] * qz
            sx, sy, sz = wx, wy, wz
            support = 0
            viol = 0
            off = 0
            for ci in range(candidates.shape[0]):
                s = candidates[ci]
                if s == ref:
                    continue
                rr = rs[s]
                tt = ts[s]
                zx = rr[0, 0] * wx + rr[0, 1] * wy + rr[0, 2] * wz + tt[0]
                zy = rr[1, 0] * wx + rr[1, 1] * wy + rr[1, 2] * wz + tt[1]
                zz = rr[2, 0] * wx + rr[2, 1] * wy + rr[2, 2] * wz + tt[2]
                if zz <= 1e-6:
                    continue
                us = ks[s, 0] * zx / zz + ks[s, 2]
                vs = ks[s, 1] * zy / zz + ks[s, 3]
                ix = int(np.floor(us))
                iy = int(np.floor(vs))
                if ix < 0 or iy < 0 or ix >= sizes[s, 1] or iy >= sizes[s, 0]:
                    continue
                ds = depths[s, iy, ix]
                if ci < mask_views and not (ds > 0.0 and zz > ds * (1.0 + 3.0 * max_rel)):
                    mx = min(int(np.floor(us * mask_scale[s, 0])), masks.shape[2] - 1)
                    my = min(int(np.floor(vs * mask_scale[s, 1])), masks.shape[1] - 1)
                    if masks[s, my, mx] == 0:
                        off += 1
                if not ds > 0.0:
                    continue
                if zz < ds * (1.0 - 3.0 * max_rel):
                    viol += 1
                    continue
                # back-project the source's pixel centre at its depth, then into the reference
                bx = ds * (ix + 0.5 - ks[s, 2]) / ks[s, 0] - tt[0]
                by = ds * (iy + 0.5 - ks[s, 3]) / ks[s, 1] - tt[1]
                bz = ds - tt[2]
                ox = rr[0, 0] * bx + rr[1, 0] * by + rr[2, 0] * bz
                oy = rr[0, 1] * bx + rr[1, 1] * by + rr[2, 1] * bz
                oz = rr[0, 2] * bx + rr[1, 2] * by + rr[2, 2] * bz
                cxr = r[0, 0] * ox + r[0, 1] * oy + r[0, 2] * oz + t[0]
                cyr = r[1, 0] * ox + r[1, 1] * oy + r[1, 2] * oz + t[1]
                czr = r[2, 0] * ox + r[2, 1] * oy + r[2, 2] * oz + t[2]
                if czr <= 1e-6:
                    continue
                ur = fx * cxr / czr + cx
                vr = fy * cyr / czr + cy
                du = ur - (x + 0.5)
                dv = vr - (y + 0.5)
                if du * du + dv * dv > max_px * max_px or abs(czr - d) > max_rel * d:
                    continue
                support += 1
                sx += ox
                sy += oy
                sz += oz
            out_support[y, x] = support
            out_violations[y, x] = viol
            out_off_mask[y, x] = off
            out_points[y, x, 0] = sx / (support + 1)
            out_points[y, x, 1] = sy / (support + 1)
            out_points[y, x, 2] = sz / (support + 1)


# ---------------------------------------------------------------------------------------------- 3D orientation
@nb.njit(cache=True, nogil=True, parallel=True)
def orientation_sums_kernel(
    points: np.ndarray,
    ks: np.ndarray,
    rs: np.ndarray,
    ts: np.ndarray,
    centres: np.ndarray,
    fields: np.ndarray,
    field_hw: np.ndarray,
    depths: np.ndarray,
    depth_hw: np.ndarray,
    depth_scale: np.ndarray,
    depth_tol: float,
    max_views: int,
    out_normals: np.ndarray,
    out_weights: np.ndarray,
) -> None:
    """For every point, the planes its views' 2D orientations define (the per-view terms of the 3D solve).

    A view sees point ``X`` when ``X`` projects inside it with positive depth, and — when the view has a depth
    map (``depth_hw[v, 0] > 0``) — it lies at most ``depth_tol`` (mm) behind the surface the map holds there
    (occluded views, and views without a depth there, are skipped). The test is one-sided: a point in front
    of a view's surface is still seen by it, since single-view hair depths are noisy (several mm) and
    rejecting both ways drops many good views. The view's orientation field at the projection gives the image
    direction ``(cos θ, sin θ)`` and the confidence ``c`` (the field's length); the plane through the camera
    centre that contains the viewing ray and that image direction must contain the 3D line direction. Its
    unit normal (world frame) goes to ``out_normals[i, j]`` and ``c`` to ``out_weights[i, j]`` for the first
    ``max_views`` seeing views (in view order), the rest zero.

    Args:
        points: ``(N, 3)`` float64 world points, mm. ks/rs/ts: ``(V, 4)``/``(V, 3, 3)``/``(V, 3)`` float64 pinhole
            intrinsics at the field resolution and world-to-camera poses. centres: ``(V, 3)`` camera centres.
        fields: ``(V, Hf, Wf, 2)`` float32 doubled-angle fields; field_hw ``(V, 2)`` int64 sizes.
        depths: ``(V, Hd, Wd)`` float32 depth maps, depth_hw ``(V, 2)`` int64 (0, 0 for none), depth_scale ``(V,)``
            float64: depth-map pixels per field pixel.
        out_normals: ``(N, max_views, 3)`` float64; out_weights: ``(N, max_views)`` float64.
    """
    n = points.shape[0]
    nv = ks.shape[0]
    for i in nb.prange(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        j = 0
        for v in range(nv):
            if j >= max_views:
                break
            r = rs[v]
            t = ts[v]
            xc = r[0, 0] * px + r[0, 1] * py + r[0, 2] * pz + t[0]
            yc = r[1, 0] * px + r[1, 1] * py + r[1, 2] * pz + t[1]
            zc = r[2, 0] * px + r[2, 1] * py + r[2, 2] * pz + t[2]
            if zc <= 1e-6:
                continue
            xn = xc / zc
            yn = yc / zc
            u = ks[v, 0] * xn + ks[v, 2]
            vv = ks[v, 1] * yn + ks[v, 3]
            if u < 0.0 or vv < 0.0 or u >= field_hw[v, 1] or vv >= field_hw[v, 0]:
                continue
            if depth_hw[v, 0] > 0:
                du = int(np.floor(u * depth_scale[v]))
                dv = int(np.floor(vv * depth_scale[v]))
                if du < 0 or dv < 0 or du >= depth_hw[v, 1] or dv >= depth_hw[v, 0]:
                    continue
                dd = depths[v, dv, du]
                if not dd > 0.0 or zc > dd + depth_tol:
                    continue
            fa, fb = _bilinear2(fields[v], field_hw[v, 0], field_hw[v, 1], u, vv)
            c = np.sqrt(fa * fa + fb * fb)
            if c <= 1e-6:
                continue
            # θ from the doubled angle: (cos θ, sin θ) = normalise(1 + cos 2θ, sin 2θ) (sign-free)
            ca = fa / c
            sa = fb / c
            if ca > -0.999999:
                ex, ey = 1.0 + ca, sa
            else:
                ex, ey = 0.0, 1.0
            el = np.sqrt(ex * ex + ey * ey)
            ex /= el
            ey /= el
            # camera-frame plane normal: ray (xn, yn, 1) x direction (ex / fx, ey / fy, 0)
            dx = ex / ks[v, 0]
            dy = ey / ks[v, 1]
            mx = -dy
            my = dx
            mz = xn * dy - yn * dx
            # to the world frame (R^T m)
            wx = r[0, 0] * mx + r[1, 0] * my + r[2, 0] * mz
            wy = r[0, 1] * mx + r[1, 1] * my + r[2, 1] * mz
            wz = r[0, 2] * mx + r[1, 2] * my + r[2, 2] * mz
            wn = np.sqrt(wx * wx + wy * wy + wz * wz)
            if wn <= 0.0:
                continue
            out_normals[i, j, 0] = wx / wn
            out_normals[i, j, 1] = wy / wn
            out_normals[i, j, 2] = wz / wn
            out_weights[i, j] = min(c, 1.0)
            j += 1
        for jj in range(j, max_views):
            out_weights[i, jj] = 0.0
            out_normals[i, jj, 0] = 0.0
            out_normals[i, jj, 1] = 0.0
            out_normals[i, jj, 2] = 0.0


# ---------------------------------------------------------------------------------------------- preview
@nb.njit(cache=True, nogil=True)
def splat_kernel(
    points: np.ndarray, colours: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray, radius: int,
    zbuf: np.ndarray, image: np.ndarray,
) -> None:  # fmt: skip
    """Z-buffered square splats (``2 radius + 1`` px) of coloured points into ``image`` ``(H, W, 3)`` uint8."""
    h, w = zbuf.shape
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        zc = r[2, 0] * px + r[2, 1] * py + r[2, 2] * pz + t[2]
        if zc <= 1e-6:
            continue
        u = k[0] * (r[0, 0] * px + r[0, 1] * py + r[0, 2] * pz + t[0]) / zc + k[2]
        v = k[1] * (r[1, 0] * px + r[1, 1] * py + r[1, 2] * pz + t[1]) / zc + k[3]
        c0 = int(np.floor(u))
        r0 = int(np.floor(v))
        for rr in range(r0 - radius, r0 + radius + 1):
            if rr < 0 or rr >= h:
                continue
            for cc in range(c0 - radius, c0 + radius + 1):
                if cc < 0 or cc >= w or zc >= zbuf[rr, cc]:
                    continue
                zbuf[rr, cc] = zc
                image[rr, cc, 0] = colours[i, 0]
                image[rr, cc, 1] = colours[i, 1]
                image[rr, cc, 2] = colours[i, 2]


# ---------------------------------------------------------------------------------------------- visual hull
@nb.njit(cache=True, nogil=True, parallel=True)
def hull_votes_kernel(
    points: np.ndarray, ks: np.ndarray, rs: np.ndarray, ts: np.ndarray, masks: np.ndarray, sizes: np.ndarray,
    votes: np.ndarray, seen: np.ndarray,
) -> None:  # fmt: skip
    """For every point, the views it projects into (``seen``) and those whose mask is set there (``votes``).

    ``points (N, 3)`` float32 world; ``masks (V, Hm, Wm)`` uint8 (zero-padded), ``sizes (V, 2)`` int64; cameras as
    everywhere in this module (intrinsics at the masks' resolution).
    """
    nv = ks.shape[0]
    for i in nb.prange(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        nvote = 0
        nseen = 0
        for v in range(nv):
            r = rs[v]
            zc = r[2, 0] * px + r[2, 1] * py + r[2, 2] * pz + ts[v, 2]
            if zc <= 1.0:
                continue
            u = ks[v, 0] * (r[0, 0] * px + r[0, 1] * py + r[0, 2] * pz + ts[v, 0]) / zc + ks[v, 2]
            w = ks[v, 1] * (r[1, 0] * px + r[1, 1] * py + r[1, 2] * pz + ts[v, 1]) / zc + ks[v, 3]
            if u < 0.0 or w < 0.0 or u >= sizes[v, 1] or w >= sizes[v, 0]:
                continue
            nseen += 1
            if masks[v, int(w), int(u)]:
                nvote += 1
        votes[i] = nvote
        seen[i] = nseen
