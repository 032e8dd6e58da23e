"""The synthetic subject: an analytic head-and-shoulders implicit, its triangle mesh and its scalp.

Frame: millimetres, +y up, origin at the head centre, +z toward the face, +x toward the subject's left.

The head is a smooth union (log-sum-exp, blend radius ``blend_mm``) of ellipsoids (cranium, jaw, nose,
chin, ears) and capsules (neck, shoulders), plus an upper-torso ellipsoid, cut flat at ``y = floor_mm``.
Sizes follow an adult head: ~150 mm wide (ears excluded), ~195 mm deep forehead to back (~212 mm with the
nose), ~230 mm chin to crown, cranium radius ~90-97 mm.

:meth:`Head.sdf` is a signed distance (negative inside). The ellipsoid terms use the first-order
approximation ``k0 (k0 - 1) / k1`` (exact on the surface, within a few per cent near it), so values are
true distances to within ~5 % in the band of a few centimetres where hair lives; the zero set is exact.
The mesh (:meth:`Head.mesh`) is a marching-tetrahedra polygonization of the zero set with every vertex
Newton-projected onto it (|sdf| < 0.01 mm at vertices), carrying a per-vertex ``"scalp"`` label.

The scalp is the part of the cranium above a hairline: with ``u`` the unit direction from the cranium
centre in cranium-normalized coordinates, elevation ``u_y`` must exceed
``h(θ) = a + b cos θ + c cos 2θ`` where ``θ`` is the azimuth (0 at the face, π at the back): the
forehead hairline sits ~75 mm above the head centre, the line drops over the ears and down to the nape.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field

import numba
import numpy as np

from hairfit.mesh import TriangleMesh
from studio.errors import StudioError

__all__ = ["Capsule", "Ellipsoid", "Head", "HeadConfig", "default_head"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Ellipsoid:
    """An axis-aligned ellipsoid: ``center`` (3,) mm, ``radii`` (3,) mm."""

    center: tuple[float, float, float]
    radii: tuple[float, float, float]

    def eval(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Approximate signed distance ``(N,)`` and unit gradient ``(N, 3)`` at points ``(N, 3)``."""
        r = np.asarray(self.radii, dtype=p.dtype)
        q = p - np.asarray(self.center, dtype=p.dtype)
        qr = q / r
        qrr = qr / r
        k0 = np.sqrt(np.einsum("ij,ij->i", qr, qr))
        k1 = np.sqrt(np.einsum("ij,ij->i", qrr, qrr))
        k1 = np.maximum(k1, 1e-12)
        d = k0 * (k0 - 1.0) / k1
        g = qrr / k1[:, None]
        # the centre itself: any direction; pick +y and the most negative distance
        bad = k0 < 1e-9
        if bad.any():
            d[bad] = -float(min(self.radii))
            g[bad] = (0.0, 1.0, 0.0)
        return d, g


@dataclass(frozen=True)
class Capsule:
    """A capsule: segment ``a``–``b`` (mm) swept by a sphere of ``radius`` mm."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float

    def eval(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact signed distance ``(N,)`` and unit gradient ``(N, 3)``."""
        a = np.asarray(self.a, dtype=p.dtype)
        ab = np.asarray(self.b, dtype=p.dtype) - a
        ap = p - a
        t = np.clip(ap @ ab / float(ab @ ab), 0.0, 1.0)
        v = ap - t[:, None] * ab
        n = np.sqrt(np.einsum("ij,ij->i", v, v))
        g = v / np.maximum(n, 1e-12)[:, None]
        g[n < 1e-12] = (0.0, 0.0, 1.0)
        return n - self.radius, g


def _default_parts() -> tuple[tuple[str, Ellipsoid | Capsule], ...]:
    return (
        ("cranium", Ellipsoid((0.0, 12.0, -8.0), (76.0, 95.0, 97.0))),
        ("jaw", Ellipsoid((0.0, -40.0, 22.0), (60.0, 80.0, 72.0))),
        ("nose", Ellipsoid((0.0, -18.0, 92.0), (11.0, 24.0, 15.0))),
        ("chin", Ellipsoid((0.0, -106.0, 62.0), (26.0, 18.0, 20.0))),
        ("ear_l", Ellipsoid((74.0, -10.0, -8.0), (10.0, 30.0, 18.0))),
        ("ear_r", Ellipsoid((-74.0, -10.0, -8.0), (10.0, 30.0, 18.0))),
        ("neck", Capsule((0.0, -60.0, -22.0), (0.0, -230.0, -22.0), 50.0)),
        ("shoulders", Capsule((-150.0, -250.0, -22.0), (150.0, -250.0, -22.0), 55.0)),
        ("torso", Ellipsoid((0.0, -330.0, -18.0), (170.0, 105.0, 100.0))),
    )


@dataclass(frozen=True)
class HeadConfig:
    """Shape of the synthetic subject.

    Attributes:
        parts: named primitives of the smooth union (the first must be named ``"cranium"``).
        blend_mm: log-sum-exp blend radius (mm); larger rounds the seams more.
        floor_mm: the body is cut flat at this height (mm, ``y``), closing the mesh.
        hairline: coefficients ``(a, b, c)`` of the hairline elevation ``a + b cos θ + c cos 2θ``.
    """

    parts: tuple[tuple[str, Ellipsoid | Capsule], ...] = field(default_factory=_default_parts)
    blend_mm: float = 6.0
    floor_mm: float = -330.0
    hairline: tuple[float, float, float] = (0.04, 0.66, -0.08)


class Head:
    """The subject's head and shoulders as an analytic implicit (mm, project frame)."""

    def __init__(self, config: HeadConfig | None = None) -> None:
        self.config = config or HeadConfig()
        names = [n for n, _ in self.config.parts]
        if not names or names[0] != "cranium":
            raise StudioError("the first head part must be the cranium")
        if self.config.blend_mm <= 0:
            raise StudioError(f"blend_mm must be > 0, got {self.config.blend_mm}")
        cranium = self.config.parts[0][1]
        if not isinstance(cranium, Ellipsoid):
            raise StudioError("the cranium must be an ellipsoid")
        self._cranium = cranium
        prims = [p for _, p in self.config.parts]
        self._ell = np.array([[*p.center, *p.radii] for p in prims if isinstance(p, Ellipsoid)], dtype=np.float64).reshape(-1, 6)
        self._cap = np.array([[*p.a, *p.b, p.radius] for p in prims if isinstance(p, Capsule)], dtype=np.float64).reshape(-1, 7)

    @property
    def cranium(self) -> Ellipsoid:
        """The cranium: the first part of the union (the scalp and the hairline are defined on it)."""
        return self._cranium

    # ------------------------------------------------------------------ implicit
    def sdf_grad(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``(N,)`` float64 (mm, < 0 inside) and unit outward gradient ``(N, 3)`` float64."""
        p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        dist = np.empty(p.shape[0])
        grad = np.empty((p.shape[0], 3))
        kernel = _sdf_kernel if p.shape[0] >= 20_000 else _sdf_kernel_serial
        kernel(p, self._ell, self._cap, float(self.config.blend_mm), float(self.config.floor_mm), dist, grad)
        return dist, grad

    def sdf_grad_numpy(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reference (pure numpy) version of :meth:`sdf_grad`, used by the tests to check the compiled kernel."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        k = self.config.blend_mm
        ds, gs = zip(*(prim.eval(p) for _, prim in self.config.parts), strict=True)
        d = np.stack(ds)  # (K, N)
        m = d.min(axis=0)
        w = np.exp(-(d - m) / k)
        sw = w.sum(axis=0)
        dist = m - k * np.log(sw)
        w /= sw
        grad = np.einsum("kn,kni->ni", w, np.stack(gs))
        floor = self.config.floor_mm - p[:, 1]
        below = floor > dist
        dist = np.where(below, floor, dist)
        grad[below] = (0.0, -1.0, 0.0)
        grad /= np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)
        return dist, grad

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance ``(N,)`` float64, mm (negative inside the head/body)."""
        return self.sdf_grad(points)[0]

    def inside(self, points: np.ndarray, *, tolerance_mm: float = 0.0) -> np.ndarray:
        """``(N,)`` bool: points deeper than ``tolerance_mm`` inside the head/body."""
        return self.sdf(points) < -tolerance_mm

    def normals(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)`` float64 unit outward normals (the implicit's gradient)."""
        return self.sdf_grad(points)[1]

    def project(self, points: np.ndarray, *, offset_mm: float | np.ndarray = 0.0, iterations: int = 4) -> np.ndarray:
        """Move points onto the level set ``sdf == offset_mm`` along the gradient (Newton steps); ``(N, 3)`` float64."""
        p = np.array(points, dtype=np.float64).reshape(-1, 3)
        off = np.broadcast_to(np.asarray(offset_mm, dtype=np.float64), p.shape[:1])
        for _ in range(iterations):
            d, g = self.sdf_grad(p)
            p -= (d - off)[:, None] * g
        return p

    def push_out(self, points: np.ndarray, *, offset_mm: float | np.ndarray = 0.0, iterations: int = 3) -> np.ndarray:
        """Points with ``sdf < offset_mm`` projected onto ``sdf == offset_mm``; others unchanged. ``(N, 3)`` float64."""
        p = np.array(points, dtype=np.float64).reshape(-1, 3)
        off = np.broadcast_to(np.asarray(offset_mm, dtype=np.float64), p.shape[:1])
        idx = np.arange(p.shape[0])
        for _ in range(iterations):
            d, g = self.sdf_grad(p[idx])
            low = d < off[idx]
            if not low.any():
                break
            idx, d, g = idx[low], d[low], g[low]
            # a small overshoot so the result lands on the safe side of the approximate distance
            p[idx] -= ((d - off[idx]) * 1.02 - 1e-3)[:, None] * g
        return p

    # ------------------------------------------------------------------ scalp
    def is_scalp(self, points: np.ndarray, *, max_distance_mm: float = 3.0, margin: float = 0.0) -> np.ndarray:
        """``(N,)`` bool: points on (within ``max_distance_mm`` of) the cranium and above the hairline.

        ``margin`` (unit-sphere elevation, ~95 mm per unit) moves the hairline up for the test.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cr = self._cranium
        u = (p - np.asarray(cr.center)) / np.asarray(cr.radii)
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
        theta = np.arctan2(u[:, 0], u[:, 2])
        a, b, c = self.config.hairline
        above = u[:, 1] > a + b * np.cos(theta) + c * np.cos(2 * theta) + margin
        d_cr, _ = cr.eval(p)
        near = np.abs(d_cr) < max_distance_mm
        on_surface = np.abs(self.sdf(p)) < max_distance_mm
        return above & near & on_surface

    def sample_scalp(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` root positions ``(n, 3)`` float64 on the scalp, area-uniform, with unit normals ``(n, 3)``.

        Samples the scalp triangles of the mesh by area, projects onto the implicit (|sdf| < 1e-3 mm) and
        keeps points at least ~0.5 mm inside the hairline (so float32 rounding keeps them on the scalp).
        """
        if n < 1:
            raise StudioError(f"need at least one root, got {n}")
        v, f, area = self._scalp_triangles()
        prob = area / area.sum()
        out = np.empty((0, 3))
        while out.shape[0] < n:  # triangles straddling the hairline yield a few rejects
            m = int((n - out.shape[0]) * 1.05) + 8
            tri = rng.choice(f.shape[0], size=m, p=prob)
            r1 = np.sqrt(rng.random(m))
            r2 = rng.random(m)
            a, b, c = v[f[tri, 0]], v[f[tri, 1]], v[f[tri, 2]]
            p = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
            p = self.project(p, iterations=5)
            out = np.concatenate([out, p[self.is_scalp(p, max_distance_mm=0.5, margin=0.005)]])
        out = out[:n]
        return out, self.normals(out)

    def scalp_area(self) -> float:
        """Area of the scalp region, mm² (from the mesh)."""
        return float(self._scalp_triangles()[2].sum())

    @functools.cached_property
    def _scalp_cache(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mesh = self.mesh(resolution_mm=3.0)
        v = mesh.vertices.astype(np.float64)
        f = mesh.faces
        cent = v[f].mean(axis=1)
        keep = self.is_scalp(cent)
        f = f[keep]
        area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        return v, f, area

    def _scalp_triangles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._scalp_cache

    # ------------------------------------------------------------------ mesh
    def mesh(self, *, resolution_mm: float = 4.0) -> TriangleMesh:
        """Triangle mesh of the surface (marching tetrahedra, vertices projected onto the implicit).

        Vertex labels: ``"scalp"`` (V,) uint8 (1 on the scalp); faces wind counter-clockwise seen from outside.
        """
        if not 1.0 <= resolution_mm <= 20.0:
            raise StudioError(f"mesh resolution must be in [1, 20] mm, got {resolution_mm}")
        return _cached_mesh(self, float(resolution_mm))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """A box ``(lo, hi)`` (mm) that contains the whole surface."""
        los, his = [], []
        for _, prim in self.config.parts:
            if isinstance(prim, Ellipsoid):
                c, r = np.asarray(prim.center), np.asarray(prim.radii)
                los.append(c - r)
                his.append(c + r)
            else:
                a, b = np.asarray(prim.a), np.asarray(prim.b)
                los.append(np.minimum(a, b) - prim.radius)
                his.append(np.maximum(a, b) + prim.radius)
        lo, hi = np.min(los, axis=0) - 2 * self.config.blend_mm, np.max(his, axis=0) + 2 * self.config.blend_mm
        lo[1] = max(lo[1], self.config.floor_mm - 1.0)
        return lo, hi


@numba.njit(cache=True, inline="always")
def _lse_add(d, gx, gy, gz, m, sw, ax, ay, az, k):  # pragma: no cover - compiled
    """Online log-sum-exp: fold one term (distance d, gradient g) into (min m, weight sum sw, weighted gradient a)."""
    if d < m:
        r = np.exp(-(m - d) / k)
        return d, sw * r + 1.0, ax * r + gx, ay * r + gy, az * r + gz
    w = np.exp(-(d - m) / k)
    return m, sw + w, ax + w * gx, ay + w * gy, az + w * gz


@numba.njit(cache=True)
def _sdf_point(x, y, z, ell, cap, k, floor):  # pragma: no cover - compiled
    """Smooth-union distance and (unnormalized) gradient at one point."""
    m = np.inf
    sw = ax = ay = az = 0.0
    for j in range(ell.shape[0]):
        qx = (x - ell[j, 0]) / ell[j, 3]
        qy = (y - ell[j, 1]) / ell[j, 4]
        qz = (z - ell[j, 2]) / ell[j, 5]
        rx, ry, rz = qx / ell[j, 3], qy / ell[j, 4], qz / ell[j, 5]
        k0 = np.sqrt(qx * qx + qy * qy + qz * qz)
        k1 = max(np.sqrt(rx * rx + ry * ry + rz * rz), 1e-12)
        if k0 < 1e-9:
            d = -min(ell[j, 3], min(ell[j, 4], ell[j, 5]))
            gx, gy, gz = 0.0, 1.0, 0.0
        else:
            d = k0 * (k0 - 1.0) / k1
            gx, gy, gz = rx / k1, ry / k1, rz / k1
        m, sw, ax, ay, az = _lse_add(d, gx, gy, gz, m, sw, ax, ay, az, k)
    for c in range(cap.shape[0]):
        bx, by, bz = cap[c, 3] - cap[c, 0], cap[c, 4] - cap[c, 1], cap[c, 5] - cap[c, 2]
        px, py, pz = x - cap[c, 0], y - cap[c, 1], z - cap[c, 2]
        t = (px * bx + py * by + pz * bz) / (bx * bx + by * by + bz * bz)
        t = min(max(t, 0.0), 1.0)
        vx, vy, vz = px - t * bx, py - t * by, pz - t * bz
        nn = np.sqrt(vx * vx + vy * vy + vz * vz)
        if nn < 1e-12:
            gx, gy, gz = 0.0, 0.0, 1.0
        else:
            gx, gy, gz = vx / nn, vy / nn, vz / nn
        m, sw, ax, ay, az = _lse_add(nn - cap[c, 6], gx, gy, gz, m, sw, ax, ay, az, k)
    d = m - k * np.log(sw)
    if floor - y > d:
        return floor - y, 0.0, -1.0, 0.0
    return d, ax, ay, az


@numba.njit(cache=True)
def _store(i, d, gx, gy, gz, dist, grad):  # pragma: no cover - compiled
    gn = max(np.sqrt(gx * gx + gy * gy + gz * gz), 1e-12)
    dist[i] = d
    grad[i, 0], grad[i, 1], grad[i, 2] = gx / gn, gy / gn, gz / gn


@numba.njit(parallel=True, cache=True)
def _sdf_kernel(p, ell, cap, k, floor, dist, grad):  # pragma: no cover - compiled
    for i in numba.prange(p.shape[0]):
        d, gx, gy, gz = _sdf_point(p[i, 0], p[i, 1], p[i, 2], ell, cap, k, floor)
        _store(i, d, gx, gy, gz, dist, grad)


@numba.njit(cache=True)
def _sdf_kernel_serial(p, ell, cap, k, floor, dist, grad):  # pragma: no cover - compiled
    """The same without threads (small batches: thread start-up would dominate)."""
    for i in range(p.shape[0]):
        d, gx, gy, gz = _sdf_point(p[i, 0], p[i, 1], p[i, 2], ell, cap, k, floor)
        _store(i, d, gx, gy, gz, dist, grad)


@functools.lru_cache(maxsize=8)
def _cached_mesh(head: Head, h: float) -> TriangleMesh:
    lo, hi = head.bounds()
    lo = lo - 2 * h
    hi = hi + 2 * h
    axes = [np.arange(lo[i], hi[i] + h, h) for i in range(3)]
    shape = (axes[0].size, axes[1].size, axes[2].size)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    vals = head.sdf(grid)
    verts, faces = _marching_tetrahedra(grid, vals, shape)
    verts = head.project(verts, iterations=4)
    # orient every face outward (normal along the gradient at its centroid)
    cent = verts[faces].mean(axis=1)
    nrm = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    flip = np.einsum("ij,ij->i", nrm, head.normals(cent)) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    scalp = head.is_scalp(verts)
    log.debug("head mesh at %.1f mm: %d vertices, %d faces", h, verts.shape[0], faces.shape[0])
    return TriangleMesh(verts.astype(np.float32), faces.astype(np.int64), vertex_labels={"scalp": scalp.astype(np.uint8)})


# Kuhn decomposition of the unit cube into 6 tetrahedra sharing the 000-111 diagonal (conforming across cells).
def _kuhn_tets() -> np.ndarray:
    tets = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        c = np.zeros(3, dtype=int)
        path = [c.copy()]
        for ax in perm:
            c[ax] += 1
            path.append(c.copy())
        tets.append(path)
    return np.asarray(tets)  # (6, 4, 3) corner offsets


def _marching_tetrahedra(grid: np.ndarray, vals: np.ndarray, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Zero-set triangles of a sampled scalar field; returns welded vertices ``(V, 3)`` and faces ``(F, 3)``."""
    nx, ny, nz = shape
    v3 = vals.reshape(shape)
    # cells whose 8 corners straddle zero
    corners = [v3[i : nx - 1 + i, j : ny - 1 + j, k : nz - 1 + k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    cmin = np.minimum.reduce(corners)
    cmax = np.maximum.reduce(corners)
    ci, cj, ck = np.nonzero((cmin < 0) & (cmax >= 0))
    offs = _kuhn_tets()  # (6, 4, 3)
    gi = ci[:, None, None] + offs[None, :, :, 0]
    gj = cj[:, None, None] + offs[None, :, :, 1]
    gk = ck[:, None, None] + offs[None, :, :, 2]
    node = ((gi * ny + gj) * nz + gk).reshape(-1, 4)  # (M, 4) global node ids
    tv = vals[node]
    ins = tv < 0
    n_in = ins.sum(axis=1)
    order = np.argsort(~ins, axis=1, kind="stable")  # inside corners first
    node_o = np.take_along_axis(node, order, axis=1)

    edges: list[np.ndarray] = []  # each (T, 3, 2) node pairs making a triangle
    one = n_in == 1
    three = n_in == 3
    two = n_in == 2
    if one.any():
        t = node_o[one]
        edges.append(np.stack([np.stack([t[:, 0], t[:, k]], axis=1) for k in (1, 2, 3)], axis=1))
    if three.any():
        t = node_o[three]
        edges.append(np.stack([np.stack([t[:, 3], t[:, k]], axis=1) for k in (0, 1, 2)], axis=1))
    if two.any():
        t = node_o[two]
        ac = np.stack([t[:, 0], t[:, 2]], axis=1)
        ad = np.stack([t[:, 0], t[:, 3]], axis=1)
        bd = np.stack([t[:, 1], t[:, 3]], axis=1)
        bc = np.stack([t[:, 1], t[:, 2]], axis=1)
        edges.append(np.stack([ac, ad, bd], axis=1))
        edges.append(np.stack([ac, bd, bc], axis=1))
    e = np.concatenate(edges)  # (T, 3, 2)
    e = np.sort(e, axis=2)
    n_nodes = vals.size
    keys = e[..., 0].astype(np.int64) * n_nodes + e[..., 1]
    uniq, inv = np.unique(keys.ravel(), return_inverse=True)
    i0, i1 = uniq // n_nodes, uniq % n_nodes
    f0, f1 = vals[i0], vals[i1]
    t = np.clip(f0 / np.where(f0 - f1 == 0, 1e-12, f0 - f1), 0.0, 1.0)
    verts = grid[i0] + t[:, None] * (grid[i1] - grid[i0])
    faces = inv.reshape(-1, 3)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    return verts, faces


@functools.lru_cache(maxsize=1)
def default_head() -> Head:
    """The standard subject (shared instance; its mesh and scalp sampler are cached)."""
    return Head()
