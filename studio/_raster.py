"""The numba kernels of the studio renderer (:mod:`studio.render`): hair shading, projection,
culling, binning, scan conversion, the booth backdrop, the hair-volume occlusion proxy and the sensor's
exposure pass.

They live apart from the renderer's Python side (looks, the GL mesh pass, buffers, threads) because they are
the part that is compiled: each is a serial ``nogil`` function over a range of items (``lo:hi``) or a list of
tiles, so :class:`~studio.render.HairRenderer` can split one view over several threads, or run
several views on several threads at once, with the same results. See :mod:`studio.render` for the
pipeline they make up; array shapes, dtypes and units are given per kernel. Compiled with ``cache=True``
(on disk after the first run).
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: the hair is scan-converted in square tiles of this many pixels (its buffers stay in the core's cache)
_TILE = 64
#: ... in blocks of this many pixels for skipping hidden segments (see _raster_tile), refreshed this often
_BLOCK = 4
_KILL_EVERY = 1024
#: segments hidden behind the mesh are dropped before binning, tested against blocks of this many pixels
_OCC_BLOCK = 8
#: a pixel whose hair transmittance fell below this takes no more hair (it is opaque to 0.1 %)
_OPAQUE_T = 1e-3


# ---------------------------------------------------------------------------------------------- hair kernels
@numba.njit(cache=True, inline="always")
def _smoothstep(e0: float, e1: float, x: float) -> float:
    t = min(max((x - e0) / (e1 - e0), 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


@numba.njit(cache=True, nogil=True)
def _hair_static(lo, hi, pos, tan, col, attr, centre, lights, shade, shifts, t12, diffuse, light_w, glint):
    """The view-independent part of the hair shading of points ``lo:hi``, once per renderer (outputs float32).

    Inputs: ``pos``/``tan``/``col``/``attr`` ``(P, 3)`` float32 position (mm), tangent, jittered base colour and
    (strand random, root→tip parameter, occlusion); ``lights`` ``(L, 4)`` unit direction + intensity;
    ``shade``: ambient, root darkening, occlusion weight; ``shifts``: the two specular lobe shifts.
    Outputs: ``t12`` ``(P, 6)`` the two shifted unit tangents; ``diffuse`` ``(P, 3)`` ambient + Kajiya–Kay
    diffuse colour; ``light_w`` ``(P, 4)`` per-light weight (intensity x facing x occlusion); ``glint`` ``(P,)``
    the secondary lobe's per-point sparkle.
    """
    ambient, root_dark, occl = shade[0], shade[1], shade[2]
    n_l = lights.shape[0]
    for i in range(lo, hi):
        px, py, pz = float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2])
        tx, ty, tz = float(tan[i, 0]), float(tan[i, 1]), float(tan[i, 2])
        tl = math.sqrt(tx * tx + ty * ty + tz * tz)
        if tl > 0.5:
            tx, ty, tz = tx / tl, ty / tl, tz / tl
        else:
            tx, ty, tz = 0.0, -1.0, 0.0
        # the hair "normal": away from the head centre, orthogonal to the tangent
        nx, ny, nz = px - centre[0], py - centre[1], pz - centre[2]
        nt = nx * tx + ny * ty + nz * tz
        nx, ny, nz = nx - nt * tx, ny - nt * ty, nz - nt * tz
        nl = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nl > 1e-6:
            nx, ny, nz = nx / nl, ny / nl, nz / nl
        else:
            nx, ny, nz = 0.0, 0.0, 1.0
        for j in range(2):
            sx, sy, sz = tx + shifts[j] * nx, ty + shifts[j] * ny, tz + shifts[j] * nz
            sl = math.sqrt(sx * sx + sy * sy + sz * sz)
            t12[i, 3 * j] = sx / sl
            t12[i, 3 * j + 1] = sy / sl
            t12[i, 3 * j + 2] = sz / sl
        r_, u_, oc = float(attr[i, 0]), float(attr[i, 1]), float(attr[i, 2])
        ao = (1.0 + occl * (oc - 1.0)) * ((1.0 - root_dark) + root_dark * _smoothstep(0.0, 0.35, u_))
        g = math.sin(r_ * 91.7 + u_ * 37.0) * 4375.5
        glint[i] = 0.6 + 0.8 * (g - math.floor(g))
        d = ambient * ao
        for k in range(4):
            light_w[i, k] = 0.0
        for k in range(n_l):
            lx, ly, lz = lights[k, 0], lights[k, 1], lights[k, 2]
            tdl = tx * lx + ty * ly + tz * lz
            facing = min(max(0.5 + 0.5 * (nx * lx + ny * ly + nz * lz), 0.0), 1.0)
            w = lights[k, 3] * facing * ao
            light_w[i, k] = w
            d += w * math.sqrt(max(1.0 - tdl * tdl, 0.0))
        for c in range(3):
            diffuse[i, c] = col[i, c] * d


@numba.njit(cache=True, nogil=True)
def _project(lo, hi, pos, tan, rot, trans, intr, uvz, dir2):
    """Project hair points ``lo:hi`` for one camera: ``uvz`` COLMAP pixel ``(u, v)`` and camera depth ``z``
    (mm), ``dir2`` ``(cos 2θ, sin 2θ)`` of the projected tangent (0 when seen end on); float32 per point.

    ``rot``/``trans``: world→camera (float64); ``intr``: fx, fy, cx, cy. The projection is COLMAP's pinhole
    model in float64.
    """
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    for i in range(lo, hi):
        px, py, pz = float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2])
        xc = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz + trans[0]
        yc = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz + trans[1]
        zc = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz + trans[2]
        uvz[i, 2] = zc
        if zc <= 1e-6:  # behind the camera: the segments' near-plane test drops it
            uvz[i, 0] = uvz[i, 1] = 0.0
            dir2[i, 0] = dir2[i, 1] = 0.0
            continue
        uvz[i, 0] = fx * xc / zc + cx
        uvz[i, 1] = fy * yc / zc + cy
        # image-plane direction of the tangent: the derivative of the projection (times z²)
        tx, ty, tz = float(tan[i, 0]), float(tan[i, 1]), float(tan[i, 2])
        tzc = rot[2, 0] * tx + rot[2, 1] * ty + rot[2, 2] * tz
        du = fx * ((rot[0, 0] * tx + rot[0, 1] * ty + rot[0, 2] * tz) * zc - xc * tzc)
        dv = fy * ((rot[1, 0] * tx + rot[1, 1] * ty + rot[1, 2] * tz) * zc - yc * tzc)
        nd2 = du * du + dv * dv  # (cos 2θ, sin 2θ) = (du² - dv², 2 du dv) / |d|²: no square root, no hypot call
        if nd2 > 1e-24:
            dir2[i, 0] = (du * du - dv * dv) / nd2
            dir2[i, 1] = 2.0 * du * dv / nd2
        else:
            dir2[i, 0] = dir2[i, 1] = 0.0


@numba.njit(cache=True, nogil=True)
def _segment_box(i, uvz, width, height, reach, near):
    """Pixel box ``(ua, ub, va, vb)`` segment ``i → i + 1`` can touch, clipped to the image; ``ua > ub`` when
    it is behind the near plane or outside the image."""
    z0, z1 = uvz[i, 2], uvz[i + 1, 2]
    if z0 <= near or z1 <= near:
        return 1.0, 0.0, 1.0, 0.0
    u0, u1, v0, v1 = uvz[i, 0], uvz[i + 1, 0], uvz[i, 1], uvz[i + 1, 1]
    ua, ub = max(min(u0, u1) - reach, 0.0), min(max(u0, u1) + reach, width - 1e-3)
    va, vb = max(min(v0, v1) - reach, 0.0), min(max(v0, v1) + reach, height - 1e-3)
    if ua > ub or va > vb:
        return 1.0, 0.0, 1.0, 0.0
    return ua, ub, va, vb


@numba.njit(cache=True, nogil=True)
def _cull_and_count(lo, hi, seg, uvz, width, height, reach, near, occluder, tile, n_tx, visible, needed, counts):
    """Which of the segments ``lo:hi`` can show (``visible[k]``, uint8), so which points need a colour
    (``needed[i]``, uint8, zeroed by the caller; only ever set to 1, so chunks may share boundary points), and
    how many of them touch each tile (``counts[t]``, int64, zeroed).

    A segment is dropped behind the near plane, outside the image, or behind the mesh at every pixel it could
    touch (``occluder``: see :func:`_mesh_occluders`) — a third of the hair of a typical view.
    """
    for k in range(lo, hi):
        i = seg[k]
        ua, ub, va, vb = _segment_box(i, uvz, width, height, reach, near)
        show = ua <= ub
        if show:
            z_near = min(uvz[i, 2], uvz[i + 1, 2])
            hidden = True
            for by in range(int(va) // _OCC_BLOCK, int(vb) // _OCC_BLOCK + 1):
                for bx in range(int(ua) // _OCC_BLOCK, int(ub) // _OCC_BLOCK + 1):
                    hidden &= z_near >= occluder[by, bx]
            show = not hidden
        visible[k] = show
        if show:
            needed[i] = 1
            needed[i + 1] = 1
            for ty in range(int(va) // tile, int(vb) // tile + 1):
                for tx in range(int(ua) // tile, int(ub) // tile + 1):
                    counts[ty * n_tx + tx] += 1


@numba.njit(cache=True, nogil=True)
def _mesh_occluders(mesh_rgba, mesh_z, out):
    """``out`` ``(ceil(H / _OCC_BLOCK), ceil(W / _OCC_BLOCK))`` float32: per block of pixels, the farthest mesh
    depth (mm) when the mesh occludes every pixel of it (coverage above 1/2, as the scan conversion tests),
    else inf. Hair at or behind that depth over whole blocks cannot show."""
    height, width = mesh_z.shape
    for by in range(out.shape[0]):
        for bx in range(out.shape[1]):
            far = 0.0
            for r in range(by * _OCC_BLOCK, min(height, (by + 1) * _OCC_BLOCK)):
                gr = height - 1 - r
                for c in range(bx * _OCC_BLOCK, min(width, (bx + 1) * _OCC_BLOCK)):
                    cov = mesh_rgba[gr, c, 3]
                    far = max(far, mesh_z[gr, c] / cov if cov > 0.5 else np.inf)
            out[by, bx] = far


@numba.njit(cache=True, nogil=True)
def _power_into(y, half_exponent, integral, out):
    """``out[:] = y ** half_exponent`` elementwise (``y`` is overwritten); by repeated squaring for an integer
    exponent, as loops the compiler vectorizes."""
    n = y.shape[0]
    if not integral:
        for j in range(n):
            out[j] = y[j] ** half_exponent
        return
    for j in range(n):
        out[j] = 1.0
    e = int(half_exponent)
    while e:
        if e & 1:
            for j in range(n):
                out[j] *= y[j]
        for j in range(n):
            y[j] *= y[j]
        e >>= 1


@numba.njit(cache=True, nogil=True)
def _shade(lo, hi, needed, pos, col, t12, diffuse, light_w, glint, eye, lights, lobes, rgb):
    """Colour the needed hair points among ``lo:hi`` for a camera at ``eye`` (mm): ``rgb`` float32 linear.

    Adds the two shifted Kajiya–Kay specular lobes to the view-independent diffuse part (:func:`_hair_static`).
    ``lobes`` ``(2, 3)``: per lobe the half exponent (``x**e = (1 - (T·H)²)**(e/2)``), the strength and
    whether the half exponent is an integer. The needed points are gathered in blocks (with their tangents
    and light weights) and the lobes evaluated in branch-free contiguous loops the compiler vectorizes.
    """
    n_l = lights.shape[0]
    blk = 256
    idx = np.empty(blk, np.int64)
    vx, vy, vz = np.empty(blk), np.empty(blk), np.empty(blk)
    ta = np.empty((6, blk))  # the block's shifted tangents and light weights, gathered once (float64, exact)
    lw = np.empty((4, blk))
    y1, y2, p1, p2 = np.empty(blk), np.empty(blk), np.empty(blk), np.empty(blk)
    white, tinted = np.empty(blk), np.empty(blk)
    k1, k2 = lobes[0, 1], lobes[1, 1]
    i = lo
    while i < hi:
        n = 0
        while i < hi and n < blk:
            if needed[i]:
                idx[n] = i
                n += 1
            i += 1
        for j in range(n):
            q = idx[j]
            wx, wy, wz = eye[0] - pos[q, 0], eye[1] - pos[q, 1], eye[2] - pos[q, 2]
            wl = math.sqrt(wx * wx + wy * wy + wz * wz)
            vx[j], vy[j], vz[j] = wx / wl, wy / wl, wz / wl
            for m in range(6):
                ta[m, j] = t12[q, m]
            for k in range(n_l):
                lw[k, j] = light_w[q, k]
            white[j] = 0.0
            tinted[j] = 0.0
        # contiguous per-light loops (no gathers inside): the compiler vectorizes them
        t0, t1, t2, t3, t4, t5 = ta[0], ta[1], ta[2], ta[3], ta[4], ta[5]
        for k in range(n_l):
            lx, ly, lz = lights[k, 0], lights[k, 1], lights[k, 2]
            for j in range(n):
                hx, hy, hz = lx + vx[j], ly + vy[j], lz + vz[j]
                inv = 1.0 / max(hx * hx + hy * hy + hz * hz, 1e-12)
                th = t0[j] * hx + t1[j] * hy + t2[j] * hz
                y1[j] = max(1.0 - th * th * inv, 0.0)
                th = t3[j] * hx + t4[j] * hy + t5[j] * hz
                y2[j] = max(1.0 - th * th * inv, 0.0)
            _power_into(y1[:n], lobes[0, 0], lobes[0, 2] > 0.5, p1[:n])
            _power_into(y2[:n], lobes[1, 0], lobes[1, 2] > 0.5, p2[:n])
            lwk = lw[k]
            for j in range(n):
                w = lwk[j]
                white[j] += w * k1 * p1[j]
                tinted[j] += w * k2 * p2[j]
        for j in range(n):
            q = idx[j]
            g = tinted[j] * glint[q]
            for c in range(3):
                rgb[q, c] = diffuse[q, c] + white[j] + col[q, c] * g


@numba.njit(cache=True, nogil=True)
def _fill_tiles(lo, hi, seg, visible, uvz, rgb, dir2, width, height, reach, near, tile, n_tx, cursor, rec, key):
    """Write the record of each visible segment of ``lo:hi`` into every tile it touches (``cursor``: each
    tile's next slot, advanced).

    A record is 16 float32: ``u0 v0 u1 v1`` (px), ``1/z0 1/z1`` (1/mm), the end colours ``r g b`` x 2 and the
    end orientations ``cos 2θ, sin 2θ`` x 2; ``key`` is its mid-point depth (mm), the front-to-back order.
    Reading the segments in storage order and writing into per-tile runs keeps both streams sequential.
    """
    for k in range(lo, hi):
        if not visible[k]:
            continue
        i = seg[k]
        ua, ub, va, vb = _segment_box(i, uvz, width, height, reach, near)
        z0, z1 = uvz[i, 2], uvz[i + 1, 2]
        for ty in range(int(va) // tile, int(vb) // tile + 1):
            for tx in range(int(ua) // tile, int(ub) // tile + 1):
                t = ty * n_tx + tx
                j = cursor[t]
                cursor[t] = j + 1
                rec[j, 0], rec[j, 1] = uvz[i, 0], uvz[i, 1]
                rec[j, 2], rec[j, 3] = uvz[i + 1, 0], uvz[i + 1, 1]
                rec[j, 4], rec[j, 5] = 1.0 / z0, 1.0 / z1
                for c in range(3):
                    rec[j, 6 + c] = rgb[i, c]
                    rec[j, 9 + c] = rgb[i + 1, c]
                rec[j, 12], rec[j, 13] = dir2[i, 0], dir2[i, 1]
                rec[j, 14], rec[j, 15] = dir2[i + 1, 0], dir2[i + 1, 1]
                key[j] = 0.5 * (z0 + z1)


@numba.njit(cache=True, nogil=True)
def _scan_segment(px, x0, y0, rec, q, swap, half_w, opacity):
    """Scan-convert record ``rec[q]`` into the tile state ``px`` (``(rows, cols, 8)`` float32, see below).

    The outer loop runs over the segment's minor axis, the inner one along it: ``swap`` says the caller
    passed the tile transposed (``px`` as ``(cols, rows, 8)``, origin ``(y0, x0)``) for a steep segment, and
    the record's ``u``/``v`` are read swapped to match. ``px[..., k]``: 0 transmittance, 1–3 premultiplied
    hair colour, 4 inverse depth (1/mm; 0: none) of the nearest hair whose line covers the pixel centre,
    5–6 its doubled-angle orientation, 7 the mesh depth (mm; 0: none). Depths are compared as ``1/z``
    (linear along the projected segment: perspective-correct, and no division per pixel).
    """
    th, tw = px.shape[0], px.shape[1]
    reach = half_w + 0.5
    ia, ib = (1, 0) if swap else (0, 1)
    u0, v0, u1, v1 = float(rec[q, ia]), float(rec[q, ib]), float(rec[q, 2 + ia]), float(rec[q, 2 + ib])
    ra = max(0, math.floor(min(v0, v1) - reach) - y0)
    rb = min(th - 1, math.floor(max(v0, v1) + reach) - y0)
    ex, ey = u1 - u0, v1 - v0
    l2 = ex * ex + ey * ey
    if ra > rb or l2 < 1e-12:  # outside the tile, or seen end on (no area)
        return
    # every record value into a local first: the compiler cannot know that px does not alias rec
    iz0, diz = float(rec[q, 4]), float(rec[q, 5] - rec[q, 4])
    r0, g0, b0 = float(rec[q, 6]), float(rec[q, 7]), float(rec[q, 8])
    dr, dg, db = float(rec[q, 9]) - r0, float(rec[q, 10]) - g0, float(rec[q, 11]) - b0
    a0, s0 = float(rec[q, 12]), float(rec[q, 13])
    da, ds = float(rec[q, 14]) - a0, float(rec[q, 15]) - s0
    inv_l = 1.0 / math.sqrt(l2)
    nx, ny = -ey * inv_l, ex * inv_l
    tx, ty = ex / l2, ey / l2  # t = (p - p0) . (tx, ty)
    inv_nx = 1.0 / nx if abs(nx) > 1e-9 else 0.0
    inv_tx = 1.0 / tx if abs(tx) > 1e-12 else 0.0
    for r in range(ra, rb + 1):
        dy0 = y0 + r + 0.5 - v0
        # pixel centres with |distance to the centre line| < reach and 0 <= t < 1: an interval of x
        x_lo, x_hi = float(x0), float(x0 + tw)
        bd = ny * dy0
        if inv_nx != 0.0:
            xa, xb = u0 + (-reach - bd) * inv_nx, u0 + (reach - bd) * inv_nx
            x_lo, x_hi = max(x_lo, min(xa, xb)), min(x_hi, max(xa, xb))
        elif abs(bd) >= reach:
            continue
        bt = ty * dy0
        if inv_tx != 0.0:
            xa, xb = u0 - bt * inv_tx, u0 + (1.0 - bt) * inv_tx
            x_lo, x_hi = max(x_lo, min(xa, xb)), min(x_hi, max(xa, xb))
        elif bt < 0.0 or bt >= 1.0:
            continue
        ca = max(0, math.ceil(x_lo - 0.5) - x0)
        cb = min(tw - 1, math.floor(x_hi - 0.5) - x0)
        dx_a = x0 + ca + 0.5 - u0
        t = tx * dx_a + bt
        d = nx * dx_a + bd  # signed distance of the pixel centre to the centre line, px
        for c in range(ca, cb + 1):
            if 0.0 <= t < 1.0 and -reach < d < reach:
                iz = iz0 + t * diz
                mz = px[r, c, 7]
                if mz <= 0.0 or mz * iz > 1.0:  # in front of the mesh (z < mesh z)
                    if abs(d) <= half_w and iz > px[r, c, 4]:
                        px[r, c, 4] = iz
                        px[r, c, 5] = a0 + t * da
                        px[r, c, 6] = s0 + t * ds
                    tp = px[r, c, 0]
                    if tp >= _OPAQUE_T:
                        w = tp * opacity * (min(d + half_w, 0.5) - max(d - half_w, -0.5))
                        px[r, c, 1] += w * (r0 + t * dr)
                        px[r, c, 2] += w * (g0 + t * dg)
                        px[r, c, 3] += w * (b0 + t * db)
                        px[r, c, 0] = tp - w
            t += tx
            d += nx


@numba.njit(cache=True, nogil=True)
def _block_kill(px, kill):
    """Per ``_BLOCK``-square block of the tile state ``px``: the inverse depth (1/mm) at or behind which hair can
    no longer change any of its pixels (``kill``, ``(nby, nbx)`` float64; 0: hair anywhere still counts).

    A pixel ignores a fragment at ``1/z <= k`` with ``k`` its mesh's ``1/z`` (the depth test) and, once it is
    opaque, also its truth hair's ``1/z`` (no more blending, and only a nearer line can change the truth). Both
    only grow as the tile fills, so a ``kill`` computed earlier stays a safe (lower) bound.
    """
    th, tw = px.shape[0], px.shape[1]
    for by in range(kill.shape[0]):
        for bx in range(kill.shape[1]):
            m = np.inf
            for r in range(by * _BLOCK, min(th, (by + 1) * _BLOCK)):
                for c in range(bx * _BLOCK, min(tw, (bx + 1) * _BLOCK)):
                    mz = px[r, c, 7]
                    k = 1.0 / mz if mz > 0.0 else 0.0
                    if px[r, c, 0] < _OPAQUE_T:
                        k = max(k, px[r, c, 4])
                    m = min(m, k)
            kill[by, bx] = m


@numba.njit(cache=True, nogil=True)
def _raster_tile(rec, x0, y0, px, half_w, opacity):
    """Scan-convert a tile's records (``(n, 16)``, nearest first) into its state ``px`` (see :func:`_scan_segment`).

    In dense hair most fragments land on pixels that are already opaque, behind the truth hair there or
    behind the mesh (~90 % of the fragments of a 30k-strand view): a record is skipped, exactly, when every block it touches
    ignores its nearest depth (:func:`_block_kill`, refreshed every ``_KILL_EVERY`` records).
    """
    th, tw = px.shape[0], px.shape[1]
    nby, nbx = -(-th // _BLOCK), -(-tw // _BLOCK)
    kill = np.zeros((nby, nbx), np.float64)
    reach = half_w + 0.5
    pxt = px.transpose((1, 0, 2))
    for q in range(rec.shape[0]):
        if q % _KILL_EVERY == _KILL_EVERY - 1:
            _block_kill(px, kill)
        u0, v0, u1, v1 = rec[q, 0], rec[q, 1], rec[q, 2], rec[q, 3]
        iz_near = max(rec[q, 4], rec[q, 5])
        ca = max(0, math.floor(min(u0, u1) - reach) - x0)
        cb = min(tw - 1, math.floor(max(u0, u1) + reach) - x0)
        ra = max(0, math.floor(min(v0, v1) - reach) - y0)
        rb = min(th - 1, math.floor(max(v0, v1) + reach) - y0)
        live = False
        for by in range(ra // _BLOCK, rb // _BLOCK + 1):
            for bx in range(ca // _BLOCK, cb // _BLOCK + 1):
                live |= kill[by, bx] < iz_near
        if not live:
            continue
        if abs(v1 - v0) > abs(u1 - u0):  # steep: scan the transposed tile
            _scan_segment(pxt, y0, x0, rec, q, True, half_w, opacity)
        else:
            _scan_segment(px, x0, y0, rec, q, False, half_w, opacity)


@numba.njit(cache=True, nogil=True)
def _depth_sorted(rec, key, s, e):
    """``rec[s:e]`` copied in front-to-back order: a stable counting sort of ``key`` (mm) in up to 4096 bins.

    The bins split the tile's own depth range (a few hundred mm: < 0.1 mm each), so the order is that of
    the depths up to well below the spacing of neighbouring strands, in linear time.
    """
    n = e - s
    lo, hi = np.inf, -np.inf
    for j in range(s, e):
        lo = min(lo, key[j])
        hi = max(hi, key[j])
    n_bins = min(4096, 2 * n + 16)
    scale = (n_bins - 1) / max(hi - lo, 1e-6)
    start = np.zeros(n_bins + 1, np.int64)
    bins = np.empty(n, np.int64)
    for j in range(n):
        b = int((key[s + j] - lo) * scale)
        bins[j] = b
        start[b + 1] += 1
    for b in range(n_bins):
        start[b + 1] += start[b]
    out = np.empty((n, rec.shape[1]), rec.dtype)
    for j in range(n):
        b = bins[j]
        o = start[b]
        start[b] = o + 1
        for m in range(rec.shape[1]):
            out[o, m] = rec[s + j, m]
    return out


@numba.njit(cache=True, nogil=True)
def _render_tiles(tiles, rec, key, start, n_tx, tile, half_w, opacity, mesh_rgba, mesh_z, backdrop, out_rgb, out_f, out_b):
    """Per tile of ``tiles`` (int64 ids): sort its segments by depth, scan-convert them, compose its final pixels.

    ``rec``/``key``: the binned records of :func:`_fill_tiles`, tile ``t`` (row-major, ``n_tx`` per row, ``tile``
    px square) owning ``start[t]:start[t + 1]``. ``mesh_rgba``/``mesh_z``: GL rows (bottom first) premultiplied
    mesh colour + coverage and coverage-weighted depth (the mesh occludes hair where its coverage is above
    1/2, at its mean depth there); ``backdrop`` ``(H, W, 3)``. Outputs, top-first rows: ``out_rgb`` ``(H, W, 3)``
    linear colour (hair over mesh over backdrop); ``out_f`` ``(4, H, W)`` float32 coverage, hair coverage,
    angle, depth; ``out_b`` ``(2, H, W)`` bool mask, valid (see :class:`ViewRender`).
    """
    height, width = mesh_z.shape
    top = np.float32(np.nextafter(np.float32(np.pi), np.float32(0.0)))
    for t in tiles:
        x0, y0 = (t % n_tx) * tile, (t // n_tx) * tile
        tw, th = min(tile, width - x0), min(tile, height - y0)
        px = np.zeros((th, tw, 8), np.float32)
        for r in range(th):
            gr = height - 1 - (y0 + r)
            for c in range(tw):
                px[r, c, 0] = 1.0
                px[r, c, 7] = mesh_z[gr, x0 + c] / mesh_rgba[gr, x0 + c, 3] if mesh_rgba[gr, x0 + c, 3] > 0.5 else 0.0
        s, e = start[t], start[t + 1]
        if e > s:
            _raster_tile(_depth_sorted(rec, key, s, e), x0, y0, px, half_w, opacity)
        for r in range(th):
            gy = y0 + r
            gr = height - 1 - gy
            for c in range(tw):
                gx = x0 + c
                mc = mesh_rgba[gr, gx, 3]
                tp = px[r, c, 0]
                for k in range(3):
                    out_rgb[gy, gx, k] = px[r, c, 1 + k] + tp * (mesh_rgba[gr, gx, k] + (1.0 - mc) * backdrop[gy, gx, k])
                out_f[0, gy, gx] = 1.0 - tp * (1.0 - mc)
                out_f[1, gy, gx] = 1.0 - tp
                iz = px[r, c, 4]
                ok = False
                ang = 0.0
                if iz > 0.0:
                    out_f[3, gy, gx] = 1.0 / iz
                    a, b = px[r, c, 5], px[r, c, 6]
                    if a * a + b * b >= 0.09:  # the orientations met in the pixel mostly agree
                        ok = True
                        ang = 0.5 * math.atan2(b, a)
                        if ang < 0.0:
                            ang += math.pi
                else:
                    out_f[3, gy, gx] = mesh_z[gr, gx] / mc if mc > 1e-3 else 0.0
                out_f[2, gy, gx] = min(np.float32(ang), top)
                out_b[0, gy, gx] = iz > 0.0
                out_b[1, gy, gx] = ok


@numba.njit(cache=True, inline="always")
def _band(period: float, w: float) -> float:
    """Gain of a sinusoid of ``period`` (mm) averaged over a pixel footprint of ``w`` (mm): 1 when coarse, -> 0 when
    finer than a pixel (a Gaussian footprint of sigma ``w / 2``), so the texture fades rather than aliases."""
    x = w / period
    return math.exp(-4.93 * x * x)


@numba.njit(cache=True, inline="always")
def _strip_cover(d: float, half: float, w: float) -> float:
    """Fraction of a pixel footprint ``w`` (mm) wide, centred at signed distance ``d`` (mm), that a strip of
    half-width ``half`` (mm) covers (the box filter of the hair lines)."""
    return max(0.0, min(d + half, 0.5 * w) - max(d - half, -0.5 * w)) / w


@numba.njit(cache=True, inline="always")
def _wave(x: float) -> float:
    """A cosine of period 1 in ``x``, ``≈ cos(2πx)`` to within 0.02 (a smoothstep of the triangle wave: C1, with
    harmonics below 2 %), at a few multiplies where the library cosine of a large argument costs ~30 ns."""
    y = 2.0 * abs(x - math.floor(x) - 0.5)
    return 2.0 * y * y * (3.0 - 2.0 * y) - 1.0


@numba.njit(cache=True, nogil=True, inline="always")
def _wall_texture(s, t, w, panel, panels, strips, strip_start, strip_ids, contrast):
    """Relative albedo of the textured wall at arc length ``s`` and height ``t`` (mm) in panel ``panel``, for a
    pixel footprint of ``w`` mm (see :func:`studio.render._texture_tables` for ``panels``, ``strips`` and the
    strips' arc bins ``strip_start`` / ``strip_ids``)."""
    kind, ca, sa, period, phase, amp = (
        panels[panel, 0],
        panels[panel, 1],
        panels[panel, 2],
        panels[panel, 3],
        panels[panel, 4],
        panels[panel, 5],
    )
    u = (s * ca + t * sa) / period  # along the panel's direction, in periods
    v = (-s * sa + t * ca) / period  # across it
    if kind < 0.5:  # fabric twill: diagonal ribs and the threads across them
        val = 0.75 * _wave(v + phase) * _band(period, w)
        val += 0.35 * _wave(u / 0.4) * _band(0.4 * period, w)
    elif kind < 1.5:  # wood grain: wavy lines along u, in growth rings that drift slowly
        arg = v / 1.6 + 0.35 * _wave(u / 28.0 + phase - 0.25) + 0.13 * _wave(v / 9.0 - 0.25)
        val = _wave(arg) * _band(1.6 * period, w) * (0.8 + 0.2 * _wave(u / 45.0))
    else:  # brushed: streaks along u of three incommensurate widths
        val = 0.5 * _wave(v / 0.6 + phase) * _band(0.6 * period, w)
        val += 0.4 * _wave(v / 1.13 + 2.0 * phase) * _band(1.13 * period, w)
        val += 0.4 * _wave(v / 2.37 + 3.0 * phase) * _band(2.37 * period, w)
    g = 1.0 + contrast * amp * val
    circ = 2.0 * math.pi * 1800.0
    n_bins = strip_start.shape[0] - 1
    b = min(max(int((s / circ + 0.5) * n_bins), 0), n_bins - 1)
    for i in range(strip_start[b], strip_start[b + 1]):  # tape, cables, battens that reach this arc bin
        k = strip_ids[i]
        reach = strips[k, 4] + strips[k, 5] + w
        dt = t - strips[k, 1]
        if abs(dt) > reach:
            continue
        ds = s - strips[k, 0]
        if ds > 0.5 * circ:  # the shorter way round the wall
            ds -= circ
        elif ds < -0.5 * circ:
            ds += circ
        if abs(ds) > reach:
            continue
        along = ds * strips[k, 2] + dt * strips[k, 3]
        across = -ds * strips[k, 3] + dt * strips[k, 2]
        cov = _strip_cover(across, strips[k, 5], w) * _strip_cover(along, strips[k, 4], w)
        g *= 1.0 + strips[k, 6] * cov
    return g


@numba.njit(cache=True, nogil=True, inline="always")
def _floor_texture(x, z, w, period, contrast):
    """Relative albedo of the textured floor at ``(x, z)`` (mm): planks 140 mm wide along x, dark joints, a grain;
    every term scales with ``contrast`` (0: the plain floor)."""
    q = z / 140.0
    j = math.floor(q)
    tone = ((int(j) * 2654435761) & 0xFFFF) / 65536.0  # one tone per plank (a multiplicative hash of its index)
    shade = 1.0 + 0.7 * contrast * (tone - 0.5)
    joint = _strip_cover(140.0 * (q - j - 0.5), 68.5, w)  # 1 on the plank, 0 on its 3 mm joints
    pg = 1.6 * period
    arg = z / pg + 0.32 * _wave(x / (30.0 * period) + 0.618 * j - 0.25) + 0.11 * _wave(z / (8.0 * period) - 0.25)
    grain = _wave(arg) * _band(pg, w)
    return shade * (1.0 + contrast * grain) * (1.0 - min(1.6 * contrast, 1.0) * (1.0 - joint))


@numba.njit(cache=True, nogil=True)
def _backdrop(r0, r1, c2w, intr, eye, wall, floor_col, texture, panels, strips, strip_start, strip_ids, out):
    """Rows ``r0:r1`` of ``out`` ``(H, W, 3)`` float32: the booth seen through each pixel centre (ray from ``eye``, mm).

    A cylindrical wall of radius 1.8 m around the head in 12 panels with a ceiling light ring, the floor
    1.2 m below the head centre. ``c2w``: camera→world rotation; ``intr``: fx, fy, cx, cy (COLMAP pixels).
    ``texture`` ``(3,)``: on (0: the plain booth, the other arrays unread), contrast, period (mm) of the
    procedural texture; ``panels`` ``(12, 6)``, ``strips`` ``(N, 7)`` and the strips' arc bins its seeded
    tables (:func:`studio.render._texture_tables`). Everything is a function of the ray, so a plate is exactly the
    background of a photo. Lengths by ``sqrt`` rather than ``math.hypot`` (a library call per pixel: half
    the kernel's time).
    """
    width = out.shape[1]
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    ex, ey, ez = eye[0], eye[1], eye[2]
    textured = texture[0] != 0.0
    pixel = 1.0 / min(fx, fy)  # the angle a pixel subtends (rad)
    for r in range(r0, r1):
        yn = (r + 0.5 - cy) / fy
        for c in range(width):
            xn = (c + 0.5 - cx) / fx
            dx = c2w[0, 0] * xn + c2w[0, 1] * yn + c2w[0, 2]
            dy = c2w[1, 0] * xn + c2w[1, 1] * yn + c2w[1, 2]
            dz = c2w[2, 0] * xn + c2w[2, 1] * yn + c2w[2, 2]
            dl = math.sqrt(dx * dx + dy * dy + dz * dz)
            dx, dy, dz = dx / dl, dy / dl, dz / dl
            a = dx * dx + dz * dz
            b = ex * dx + ez * dz
            cc = ex * ex + ez * ez - 1800.0 * 1800.0
            s = (-b + math.sqrt(max(b * b - a * cc, 0.0))) / max(a, 1e-6)
            px, py, pz = ex + s * dx, ey + s * dy, ez + s * dz
            if py < -1200.0 and dy < 0.0:
                sf = (-1200.0 - ey) / dy
                f = 1.0 - 0.35 * math.sqrt((ex + sf * dx) ** 2 + (ez + sf * dz) ** 2) / 1800.0
                if textured:  # footprint: distance x pixel angle / cos(incidence)
                    w = sf * pixel / max(-dy, 0.2) / dl
                    f *= _floor_texture(ex + sf * dx, ez + sf * dz, w, texture[2], texture[1])
                for k in range(3):
                    out[r, c, k] = floor_col[k] * f
            else:
                az = math.atan2(px, pz)
                h = min(max((py + 1200.0) / 3200.0, 0.0), 1.0)
                g = (0.72 + 0.45 * h) * (0.93 + 0.07 * pz / max(math.sqrt(px * px + pz * pz), 1e-9))  # cos(az)
                q = az / (2.0 * math.pi) * 12.0
                seam = abs(q - math.floor(q) - 0.5)  # 12 wall panels
                g *= 1.0 - 0.35 * _smoothstep(0.488, 0.497, seam)
                if py > 1400.0:  # ceiling light ring
                    g *= 1.15
                if textured:
                    incidence = abs(dx * px + dz * pz) / 1800.0  # cos of the angle to the wall's normal
                    w = s * pixel / max(incidence, 0.2) / dl
                    panel = int(q + 6.0) % 12  # q in [-6, 6]: the panels counted from the back
                    g *= _wall_texture(az * 1800.0, py, w, panel, panels, strips, strip_start, strip_ids, texture[1])
                for k in range(3):
                    out[r, c, k] = wall[k] * g


# ---------------------------------------------------------------------------------------------- scene preparation
@numba.njit(cache=True, nogil=True)
def _volume_occlusion_kernel(points, centre, n_el, n_az, out):
    n = points.shape[0]
    r = np.empty(n)
    b = np.empty(n, np.int64)
    rmax = np.full(n_el * n_az, -np.inf)
    rmin = np.full(n_el * n_az, np.inf)
    for i in range(n):
        dx, dy, dz = points[i, 0] - centre[0], points[i, 1] - centre[1], points[i, 2] - centre[2]
        ri = math.sqrt(dx * dx + dy * dy + dz * dz)
        el = math.acos(min(max(dy / max(ri, 1e-9), -1.0), 1.0))
        az = math.atan2(dx, dz)
        bi = min(int(el / math.pi * n_el), n_el - 1)
        bj = min(int((az + math.pi) / (2 * math.pi) * n_az), n_az - 1)
        k = bi * n_az + bj
        r[i], b[i] = ri, k
        rmax[k] = max(rmax[k], ri)
        rmin[k] = min(rmin[k], ri)
    for i in range(n):
        k = b[i]
        t = min(max((r[i] - rmin[k]) / max(rmax[k] - rmin[k], 8.0), 0.0), 1.0)
        out[i] = 0.25 + 0.75 * t * t * (3.0 - 2.0 * t)


# ---------------------------------------------------------------------------------------------- the camera
@numba.njit(cache=True, nogil=True)
def _expose(x, noise, levels, exposure, vignetting, shot_noise, read_var, lut, out):
    """One pass per pixel: exposure x vignetting, clip, shot + read noise, sRGB through ``lut`` into ``out``.

    ``x``: ``(H, W, 3)`` float32 linear image; ``noise``: ``(H, W, 3)`` uint16 random level numbers of the
    standard normal ``levels``; ``out`` uint8. Serial on purpose: the shoot develops several views at once on
    its own threads.
    """
    h, w = x.shape[0], x.shape[1]
    top = lut.shape[0] - 1
    for r in range(h):
        yy = (r - h / 2) / (h / 2)
        for c in range(w):
            xx = (c - w / 2) / (w / 2)
            g = exposure * (1.0 - vignetting * (xx * xx + yy * yy) / 2.0)
            for k in range(3):
                v = min(max(x[r, c, k] * g, 0.0), 1.0)
                v += math.sqrt(v * shot_noise + read_var) * levels[noise[r, c, k]]
                out[r, c, k] = lut[min(max(int(v * top + 0.5), 0), top)]
