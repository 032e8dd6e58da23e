"""A template head-and-neck fitted to the hair cloud (and to face/neck skin points when there are any).

The paper roots its strands on "a 3D head model fitted to the input point cloud" (Hu et al. 2014, §3,
after Li et al. 2013: a template deformed to a face scan). This module does that with a generic
template and a low-dimensional deformation, and serves as a drop-in for :class:`hairfit.head.HeadModel`
(``center``, ``radii``, ``radius``, ``scalp``, ``signed_distance``, ``translated``).

**Template** (:func:`head_template`, :class:`TemplateShape`). An average adult head and neck built here
from a few smooth parts with anthropometric proportions (not any one subject's): the cranium, an
egg-shaped superellipsoid (~152 mm breadth, ~192 mm length, fuller at the back); mid-face and jaw
ellipsoids; a neck column; blended by a smooth minimum. It is star-shaped about the cranium centre, so
it is stored as a radial function ``rho(u)`` (mm) on a 2° elevation × azimuth grid of canonical
directions ``u`` (frame: +y up, +z toward the face, origin at the cranium centre). The **shape modes**
(:data:`SHAPE_MODES`) are the radial change of the surface per mm of a part dimension (cranium breadth,
front, back, top and base; face width, depth, drop and chin; neck radius and offset), a linear shape
model about the average head with the population's spread of each measure as its prior. The **scalp**
is a region of the template: directions above a generic hairline elevation ``a + b cos θ + c cos 2θ``
(θ the azimuth, 0 at the face; 30° over the forehead, -5° over the ears, -45° at the nape).

**Deformation**: ``x = t + R(ω) · s · rho(u; m) u`` — translation ``t`` (mm), rotation ``ω``
(axis-angle), a uniform scale ``s`` (tight prior: size is the modes' business) and mode weights ``m``
(mm): 18 parameters.

**Signed distance** of a world point: map it to the canonical frame ``q = Rᵀ (x - t) / s``, take
``F(q) = |q| - rho(q / |q|)`` and divide by the norm of its gradient (central differences): exact on
the surface, first-order close in the few-centimetre band where hair lives (compiled, numba).

**Fit** (:func:`fit_template_head`), robust, by Gauss-Newton on robustified residuals
(:func:`scipy.optimize.least_squares`), from the envelope ellipsoid of :func:`hairfit.head.fit_head`
(optionally also moved up and down by ``start_offsets``, the least cost winning):

* *Inner hair envelope* (always). The hair lies **on** the scalp: the cranium must stay inside the hair
  and touch its inner envelope. Hair-like points (orientation coherence, :func:`hairfit.head.hair_like`:
  random-orientation outliers drop out; open3d radius outlier removal drops isolated points) are binned
  by direction about the head centre; each bin's ``envelope_quantile`` point in radial distance is its
  envelope point. Their signed distances get an asymmetric loss, a smoothed quantile (pinball) loss at
  ``inside_share``: a point inside the template costs ``1 - inside_share`` per mm, one outside
  ``inside_share`` per mm, fading beyond ``touch_scale``: the template grows until it touches the hair
  where the hair layer is thinnest (partings, crown, flat-lying hair), which is where the visible hair
  shows the scalp, and is not drawn into thick layers far off it. The envelope's weight grows with
  elevation (full over the crown, none below ear level): hair lies flattest on the crown and hangs off
  lower down; face and neck are the skin's.
* *Skin* (when ``skin_points`` are given: a face/neck cloud, as a stereo of the skin would give). The
  start comes from an open3d point-to-point ICP with scaling of the template's face to them; then a
  two-sided Welsch loss of scale ``skin_scale`` on those within ``skin_gate`` of the head and above
  ``skin_min_elevation_deg`` (ears, nose, shoulders, clothing and stray points fall off it).
* *Priors*: modes near 0 (population spreads, :data:`SHAPE_MODES`), size near the average adult's
  (``size_sigma``), a near-upright head (``rotation_sigma_deg``).

Units: mm, world frame (+y up, +z toward the face).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field, replace

import numba as nb
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hairfit.errors import CoverError
from hairfit.head import HeadModel, fit_head, hair_rows
from hairfit.mesh import TriangleMesh

__all__ = [
    "HeadFitError",
    "HeadTemplate",
    "TemplateFitConfig",
    "TemplateHead",
    "fit_template_head",
    "head_template",
]

log = logging.getLogger(__name__)

#: Parameter layout: translation (3, mm), log scale (1), rotation vector (3, rad), mode weights (K, mm).
_T, _S, _W, _M = slice(0, 3), 3, slice(4, 7), slice(7, None)


class HeadFitError(CoverError):
    """The template head cannot be fitted (empty or malformed points, bad settings)."""


# ---------------------------------------------------------------------------------------------- template
@dataclass(frozen=True, eq=False)
class HeadTemplate:
    """A star-shaped head-and-neck template about its cranium centre (canonical frame, mm).

    Attributes:
        elevations: ``(E,)`` grid elevations, radians, -π/2..π/2.
        azimuths: ``(A,)`` grid azimuths, radians, -π..π (exclusive end; 0 at the face, +π/2 at +x).
        rho: ``(E, A)`` radial distance of the surface, mm.
        modes: ``(K, E, A)`` radial displacement of each shape mode per mm of its part dimension.
        mode_names: the modes' names.
        cranium_axes: ``(3,)`` semi-axes of the cranium (x, y, z), mm — the ``radii`` of an undeformed fit.
        hairline_deg: ``(a, b, c)``: the scalp lies above elevation ``a + b cos θ + c cos 2θ`` degrees.
    """

    elevations: np.ndarray
    azimuths: np.ndarray
    rho: np.ndarray
    modes: np.ndarray
    mode_names: tuple[str, ...]
    cranium_axes: np.ndarray
    hairline_deg: tuple[float, float, float]

    @property
    def n_modes(self) -> int:
        return len(self.mode_names)

    def field(self, weights: np.ndarray | None = None) -> np.ndarray:
        """``(E, A)`` radial distances of the surface with mode weights ``weights`` ``(K,)`` mm."""
        return self.rho if weights is None or not np.any(weights) else self.rho + np.tensordot(weights, self.modes, 1)

    def radial(self, u: np.ndarray, weights: np.ndarray | None = None, *, field: np.ndarray | None = None) -> np.ndarray:
        """``rho(u; m)`` ``(N,)`` mm at unit directions ``u`` ``(N, 3)``, bilinear on the grid (azimuth wraps);
        ``field`` (from :meth:`field`) saves summing the modes again."""
        el = np.arcsin(np.clip(u[:, 1], -1.0, 1.0))
        az = np.arctan2(u[:, 0], u[:, 2])
        de = self.elevations[1] - self.elevations[0]
        da = self.azimuths[1] - self.azimuths[0]
        fe = np.clip((el - self.elevations[0]) / de, 0.0, len(self.elevations) - 1.000001)
        fa = (az - self.azimuths[0]) / da
        i0 = np.floor(fe).astype(np.int64)
        j0 = np.floor(fa).astype(np.int64)
        te, ta = fe - i0, fa - j0
        n_a = len(self.azimuths)
        j0 %= n_a
        j1 = (j0 + 1) % n_a
        i1 = i0 + 1
        field_ = self.field(weights) if field is None else field
        return ((1 - te) * ((1 - ta) * field_[i0, j0] + ta * field_[i0, j1])
                + te * ((1 - ta) * field_[i1, j0] + ta * field_[i1, j1]))

    def scalp_directions(self, u: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: canonical unit directions ``u`` that lie in the scalp region (above the hairline)."""
        el = np.degrees(np.arcsin(np.clip(u[:, 1], -1.0, 1.0)))
        az = np.arctan2(u[:, 0], u[:, 2])
        a, b, c = self.hairline_deg
        return el > a + b * np.cos(az) + c * np.cos(2 * az)


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distance fields (blend width ``k`` mm)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _ellipsoid_gap(q: np.ndarray, centre: tuple[float, float, float], axes: tuple[float, float, float]) -> np.ndarray:
    c = np.asarray(centre, dtype=np.float64)
    k = np.linalg.norm((q - c) / np.asarray(axes, dtype=np.float64), axis=-1)
    return (k - 1.0) * np.linalg.norm(q - c, axis=-1) / np.maximum(k, 1e-9)


@dataclass(frozen=True)
class TemplateShape:
    """Part dimensions of the template (mm, canonical frame: origin at the cranium centre).

    Defaults: an average adult, from anthropometric tables rather than any one subject — maximum head
    breadth ~152 mm, glabella–opisthocranion length ~192 mm, menton–vertex height ~220 mm, bizygomatic
    breadth ~128 mm, neck circumference ~340 mm.

    Attributes:
        cranium_breadth / cranium_front / cranium_back / cranium_top / cranium_base: the cranium, an
            egg-shaped superellipsoid (exponent 2.2): half-breadth, distance to the forehead, to the back
            of the head, to the vertex and down to the skull base.
        face_width: half-width of the mid-face (cheekbones); the jaw follows in proportion.
        face_depth: forward shift of mid-face and jaw.
        face_drop: downward shift of mid-face and jaw (the face lower under the cranium).
        chin_drop: downward shift of the jaw (a longer face).
        neck_radius: radius of the neck column.
        neck_back: backward shift of the neck column.
    """

    cranium_breadth: float = 76.0
    cranium_front: float = 92.0
    cranium_back: float = 100.0
    cranium_top: float = 90.0
    cranium_base: float = 70.0
    face_width: float = 64.0
    face_depth: float = 0.0
    face_drop: float = 0.0
    chin_drop: float = 0.0
    neck_radius: float = 54.0
    neck_back: float = 0.0

    def field(self, q: np.ndarray) -> np.ndarray:
        """Approximate signed distance (mm) of the smooth union at canonical points ``q`` ``(..., 3)``.

        Parts: the cranium; the mid-face (cheekbones to the upper lip) and the jaw, ellipsoids in front of
        and below it; the neck, a capsule behind the jaw cut flat 200 mm below the centre. Blend 18 mm.
        """
        x, y, z = q[..., 0], q[..., 1], q[..., 2]
        ay = np.where(y > 0, self.cranium_top, self.cranium_base)
        az = np.where(z > 0, self.cranium_front, self.cranium_back)
        p = 2.2
        k = (np.abs(x / self.cranium_breadth) ** p + np.abs(y / ay) ** p + np.abs(z / az) ** p) ** (1.0 / p)
        cranium = (k - 1.0) * np.linalg.norm(q, axis=-1) / np.maximum(k, 1e-9)
        fw = self.face_width / 64.0
        face = _ellipsoid_gap(q, (0.0, -45.0 - self.face_drop, 32.0 + self.face_depth), (self.face_width, 55.0, 62.0))
        jaw = _ellipsoid_gap(q, (0.0, -95.0 - self.face_drop - self.chin_drop, 40.0 + self.face_depth),
                             (48.0 * fw, 36.0, 46.0))
        a = np.array([0.0, -55.0, -20.0 - self.neck_back])
        b = np.array([0.0, -200.0, -25.0 - self.neck_back])
        ab = b - a
        t = np.clip(((q - a) @ ab) / (ab @ ab), 0.0, 1.0)
        neck = np.linalg.norm(q - (a + t[..., None] * ab), axis=-1) - self.neck_radius
        d = _smin(_smin(_smin(cranium, face, 18.0), jaw, 18.0), neck, 18.0)
        return np.maximum(d, -200.0 - y)  # the neck is cut flat


#: The shape modes: a part dimension of :class:`TemplateShape` and its prior spread (mm, about the
#: population's standard deviation of that measure).
SHAPE_MODES: tuple[tuple[str, float], ...] = (
    ("cranium_breadth", 3.5),
    ("cranium_front", 4.0),
    ("cranium_back", 4.5),
    ("cranium_top", 5.0),
    ("cranium_base", 6.0),
    ("face_width", 4.0),
    ("face_depth", 5.0),
    ("face_drop", 6.0),
    ("chin_drop", 6.0),
    ("neck_radius", 5.0),
    ("neck_back", 6.0),
)


def _unit_directions(el: np.ndarray, az: np.ndarray) -> np.ndarray:
    e, a = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)], axis=-1)


def _outer_radius(shape: TemplateShape, u: np.ndarray) -> np.ndarray:
    """Radial distance ``(R,)`` of the outermost surface crossing along unit rays ``u`` ``(R, 3)``, mm: a 4 mm
    march to the last inside sample (the template has no part thinner than that along a ray), then bisection."""
    radii = np.arange(2.0, 300.0, 4.0)
    outside = shape.field(u[:, None, :] * radii[None, :, None]) > 0
    lo = radii[radii.size - 1 - np.argmax(~outside[:, ::-1], axis=1)]
    hi = lo + 4.0
    for _ in range(18):
        mid = 0.5 * (lo + hi)
        out = shape.field(u * mid[:, None]) > 0
        hi = np.where(out, mid, hi)
        lo = np.where(out, lo, mid)
    return 0.5 * (lo + hi)


@functools.lru_cache(maxsize=2)
def head_template(shape: TemplateShape = TemplateShape(), resolution_deg: float = 2.0) -> HeadTemplate:
    """The generic head-and-neck template and its shape modes (built once per process, about a second).

    A mode is the radial change of the surface per mm of its part dimension, ``d rho / d P_k`` (implicit
    differentiation of the smooth union at the surface: ``-(dF/dP_k) / (dF/dr)``, central differences), so
    the modes form a linear shape model about the average head.
    """
    el = np.radians(np.arange(-90.0, 90.0 + 1e-9, resolution_deg))
    az = np.radians(np.arange(-180.0, 180.0, resolution_deg))
    u = _unit_directions(el, az).reshape(-1, 3)
    rho = _outer_radius(shape, u)
    x0 = u * rho[:, None]
    h = 0.5
    d_r = (shape.field(x0 + h * u) - shape.field(x0 - h * u)) / (2 * h)
    modes = []
    for name, _ in SHAPE_MODES:
        v = getattr(shape, name)
        plus = replace(shape, **{name: v + 1.0}).field(x0)
        minus = replace(shape, **{name: v - 1.0}).field(x0)
        modes.append((-(plus - minus) / 2.0 / np.maximum(d_r, 0.05)).reshape(el.size, az.size))
    axes = np.array([shape.cranium_breadth, shape.cranium_top, 0.5 * (shape.cranium_front + shape.cranium_back)])
    return HeadTemplate(el, az, rho.reshape(el.size, az.size), np.stack(modes), tuple(n for n, _ in SHAPE_MODES), axes,
                        hairline_deg=(-6.0, 37.5, -1.5))


# ---------------------------------------------------------------------------------------------- the fitted head
@dataclass(frozen=True, eq=False)
class TemplateHead:
    """The template deformed to a subject: a :class:`hairfit.head.HeadModel` drop-in (mm, world frame).

    Attributes:
        center: ``(3,)`` the cranium centre (the translation ``t``).
        radii: ``(3,)`` the deformed cranium's semi-axes (template cranium axes × scale), mm.
        scalp: the scalp region of the deformed mesh (outward faces, vertex label ``scalp`` = 1).
        mesh: the whole deformed head-and-neck mesh (vertex label ``scalp``).
        rotation: ``(3, 3)`` canonical → world rotation.
        scale: ``(3,)`` anisotropic scale.
        weights: ``(K,)`` shape-mode weights, mm.
        template: the :class:`HeadTemplate`.
        report: JSON-ready summary of the fit.
    """

    center: np.ndarray
    radii: np.ndarray
    scalp: TriangleMesh
    mesh: TriangleMesh
    rotation: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    template: HeadTemplate = field(repr=False)
    report: dict[str, object] = field(default_factory=dict, repr=False)

    @property
    def radius(self) -> float:
        """Mean cranium semi-axis, mm (the boundary radius of the example databases)."""
        return float(np.mean(self.radii))

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance ``(N,)`` mm (< 0 inside the head and neck) and unit outward gradient ``(N, 3)``."""
        return _signed_distance(self.template, self.center, self.rotation, self.scale, self.weights,
                                np.asarray(points, dtype=np.float64).reshape(-1, 3))

    def translated(self, offset: np.ndarray) -> TemplateHead:
        """The same head moved by ``offset`` ``(3,)`` mm."""
        off = np.asarray(offset, dtype=np.float64).reshape(3)
        move = lambda m: TriangleMesh(m.vertices + off, m.faces, m.vertex_labels)  # noqa: E731
        return TemplateHead(self.center + off, self.radii, move(self.scalp), move(self.mesh), self.rotation, self.scale,
                            self.weights, self.template, self.report)


def _signed_distance(tpl: HeadTemplate, t: np.ndarray, rot: np.ndarray, s: np.ndarray, m: np.ndarray,
                     x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = np.ascontiguousarray(((x - t) @ rot) / s)
    kernel = _radial_gap_parallel if len(q) >= 20_000 else _radial_gap  # threads only pay on large batches
    f0, grad = kernel(q, np.ascontiguousarray(tpl.field(m)), float(tpl.elevations[0]),
                           float(tpl.elevations[1] - tpl.elevations[0]), float(tpl.azimuths[0]),
                           float(tpl.azimuths[1] - tpl.azimuths[0]), 0.25)
    g = grad / s  # gradient of F through the scale, still in the rotated frame
    n = np.maximum(np.linalg.norm(g, axis=1), 1e-9)
    return f0 / n, (g / n[:, None]) @ rot.T


@nb.njit(cache=True, inline="always")
def _gap_at(x, y, z, field, el0, de, az0, da):  # pragma: no cover - compiled
    """``|q| - rho(q / |q|)`` at one canonical point (bilinear ``rho``, azimuth wrapping)."""
    r = max(np.sqrt(x * x + y * y + z * z), 1e-9)
    el = np.arcsin(min(max(y / r, -1.0), 1.0))
    az = np.arctan2(x, z)
    n_e, n_a = field.shape
    fe = min(max((el - el0) / de, 0.0), n_e - 1.000001)
    fa = (az - az0) / da
    i0 = int(np.floor(fe))
    j = np.floor(fa)
    te, ta = fe - i0, fa - j
    j0 = int(j) % n_a
    j1 = (j0 + 1) % n_a
    rho = ((1 - te) * ((1 - ta) * field[i0, j0] + ta * field[i0, j1])
           + te * ((1 - ta) * field[i0 + 1, j0] + ta * field[i0 + 1, j1]))
    return r - rho


@nb.njit(cache=True)
def _gap_row(q, i, field, el0, de, az0, da, h, f0, grad):  # pragma: no cover - compiled
    """Row ``i`` of :func:`_radial_gap`'s outputs."""
    x, y, z = q[i, 0], q[i, 1], q[i, 2]
    f0[i] = _gap_at(x, y, z, field, el0, de, az0, da)
    grad[i, 0] = (_gap_at(x + h, y, z, field, el0, de, az0, da) - _gap_at(x - h, y, z, field, el0, de, az0, da)) / (2 * h)
    grad[i, 1] = (_gap_at(x, y + h, z, field, el0, de, az0, da) - _gap_at(x, y - h, z, field, el0, de, az0, da)) / (2 * h)
    grad[i, 2] = (_gap_at(x, y, z + h, field, el0, de, az0, da) - _gap_at(x, y, z - h, field, el0, de, az0, da)) / (2 * h)


@nb.njit(cache=True)
def _radial_gap(q, field, el0, de, az0, da, h):  # pragma: no cover - compiled
    """``F(q) = |q| - rho(q/|q|)`` ``(N,)`` and its gradient ``(N, 3)`` (central differences of step ``h`` mm)."""
    n = q.shape[0]
    f0 = np.empty(n)
    grad = np.empty((n, 3))
    for i in range(n):
        _gap_row(q, i, field, el0, de, az0, da, h, f0, grad)
    return f0, grad


@nb.njit(cache=True, parallel=True)
def _radial_gap_parallel(q, field, el0, de, az0, da, h):  # pragma: no cover - compiled
    """:func:`_radial_gap` over threads."""
    n = q.shape[0]
    f0 = np.empty(n)
    grad = np.empty((n, 3))
    for i in nb.prange(n):
        _gap_row(q, i, field, el0, de, az0, da, h, f0, grad)
    return f0, grad


@functools.lru_cache(maxsize=2)
def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere vertices ``(V, 3)`` and outward faces ``(F, 3)`` (open3d midpoint subdivision)."""
    import open3d as o3d

    ico = o3d.geometry.TriangleMesh.create_icosahedron(1.0).subdivide_midpoint(number_of_iterations=subdivisions)
    v = np.asarray(ico.vertices, dtype=np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.asarray(ico.triangles, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    inward = (n * v[f].mean(axis=1)).sum(axis=1) < 0
    f[inward] = f[inward][:, ::-1]
    return v, f


def _deformed_meshes(tpl: HeadTemplate, t: np.ndarray, rot: np.ndarray, s: np.ndarray, m: np.ndarray,
                     subdivisions: int) -> tuple[TriangleMesh, TriangleMesh]:
    u, faces = _icosphere(subdivisions)
    local = u * tpl.radial(u, m)[:, None]
    verts = t + (local * s) @ rot.T
    label = tpl.scalp_directions(u).astype(np.float32)
    whole = TriangleMesh(verts, faces, {"scalp": label})
    return whole, whole.submesh(label[faces].min(axis=1) > 0)


# ---------------------------------------------------------------------------------------------- fitting
@dataclass(frozen=True)
class TemplateFitConfig:
    """Parameters of :func:`fit_template_head` (lengths mm, angles degrees).

    Attributes:
        n_directions: direction bins (Fibonacci) for the inner hair envelope.
        envelope_quantile: a bin's envelope point is this quantile of its points' radial distances.
        min_bin_points: bins with fewer hair points give no envelope point.
        envelope_min_elevation_deg: envelope points count fully above this elevation (canonical, from the
            cranium centre) and fade out linearly over ``envelope_fade_deg`` below it: hair lies flat on the
            crown and hangs off the head lower down, in layers that thicken downward (measured on the
            synthetic styles: 0-3 mm over the crown, 10-20 mm at ear level for wavy and curly hair), and the
            face and neck are not hair's at all.
        envelope_fade_deg: see above.
        inside_share: the quantile loss's level: about this share of the envelope ends up inside.
        inside_scale: mm, the loss is quadratic within this distance of the surface (smoothing).
        touch_scale: mm, envelope points farther outside than this pull less and less (the hair there is
            thick, it says little of the scalp).
        skin_scale: mm, Welsch scale of the skin residuals.
        skin_weight: weight of the skin term against the hair term (each a mean over its points). Low: the
            template's face and neck differ from any one person's more than its cranium does, so the skin
            anchors the fit without reshaping the cranium (measured: ``benchmarks/RESULTS.md``).
        data_weight: both data terms are worth this many observations against the priors.
        size_sigma: prior spread of the log scale (the template's size is the average adult's).
        mode_sigma_factor: the shape modes' prior spreads (:data:`SHAPE_MODES`, population standard
            deviations) times this.
        rotation_sigma_deg: prior spread of each rotation component.
        max_points: the fit uses a seeded subset of at most this many hair points.
        outlier_radius / outlier_neighbours: points with fewer than this many neighbours within this
            radius are dropped before the envelope (open3d radius outlier removal).
        coherence_neighbours / min_coherence / min_hair_share: the hair-like filter (as
            :class:`hairfit.head.HeadConfig`).
        rounds: envelope re-binning rounds about the refitted centre (one more with skin points: the
            first round fits the hair alone).
        max_evaluations: least-squares evaluations per round.
        start_offsets: mm, the fit is run from the start head moved up by each of these (the envelope of a
            thick hair layer can hold more than one inscribed fit) and the one of least cost is kept. One
            start by default: on the synthetic grid the least cost of (-10, 0, 10) picked a worse fit as
            often as a better one (``benchmarks/RESULTS.md``).
        skin_gate: mm, only skin points this close to the previous round's head take part (shoulders,
            clothing and far outliers do not belong to a head-and-neck template).
        max_start_rotation_deg: the skin registration that starts the fit is dropped beyond this tilt.
        skin_min_elevation_deg: ... and only those above this elevation from the cranium centre (forehead,
            temples, ears, the back of the head where it is bare): the skin that bounds the cranium. The
            face below and the neck differ most between people and from the template; shoulders and
            clothing are no part of it.
        max_skin_points: the skin term uses a seeded subset of at most this many points.
        mesh_subdivisions: icosphere subdivisions of the output mesh (5: ~3 mm edges over the cranium).
        seed: random seed.
    """

    n_directions: int = 600
    envelope_quantile: float = 0.05
    min_bin_points: int = 4
    envelope_min_elevation_deg: float = 40.0
    envelope_fade_deg: float = 60.0
    inside_share: float = 0.02
    inside_scale: float = 1.0
    touch_scale: float = 5.0
    skin_scale: float = 4.0
    skin_weight: float = 0.1
    data_weight: float = 300.0
    size_sigma: float = 0.01
    mode_sigma_factor: float = 1.0
    rotation_sigma_deg: float = 5.0
    max_points: int = 60_000
    outlier_radius: float = 6.0
    outlier_neighbours: int = 4
    coherence_neighbours: int = 12
    min_coherence: float = 0.8
    min_hair_share: float = 0.2
    rounds: int = 2
    max_evaluations: int = 60
    start_offsets: tuple[float, ...] = (0.0,)
    skin_gate: float = 20.0
    max_start_rotation_deg: float = 25.0
    skin_min_elevation_deg: float = -20.0
    max_skin_points: int = 3000
    mesh_subdivisions: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.inside_share < 0.5:
            raise HeadFitError(f"template inside_share must be in (0, 0.5), got {self.inside_share}")
        if not 0 <= self.envelope_quantile < 1:
            raise HeadFitError(f"template envelope_quantile must be in [0, 1), got {self.envelope_quantile}")
        for name in ("inside_scale", "touch_scale", "skin_scale", "data_weight", "size_sigma",
                     "mode_sigma_factor", "rotation_sigma_deg", "outlier_radius", "envelope_fade_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise HeadFitError(f"template {name} must be a positive number, got {v}")
        if not self.start_offsets:
            raise HeadFitError("template start_offsets must name at least one offset (mm)")
        if self.skin_weight < 0 or self.n_directions < 20 or self.rounds < 1 or not 0 <= self.mesh_subdivisions <= 7:
            raise HeadFitError("template needs skin_weight >= 0, n_directions >= 20, rounds >= 1, "
                               f"mesh_subdivisions in 0..7; got {self}")


def _points(name: str, a: np.ndarray | None, minimum: int) -> np.ndarray:
    if a is None:
        return np.zeros((0, 3))
    p = np.asarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise HeadFitError(f"template head fit: {name} must have shape (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise HeadFitError(f"template head fit: {name} hold NaN or infinite values")
    if len(p) < minimum:
        raise HeadFitError(f"template head fit needs at least {minimum} {name}, got {len(p)}")
    return p


def _radius_inliers(p: np.ndarray, radius: float, neighbours: int) -> np.ndarray:
    """``(N,)`` bool: points with at least ``neighbours`` others within ``radius`` mm (open3d)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    _, keep = pc.remove_radius_outlier(nb_points=neighbours + 1, radius=radius)
    mask = np.zeros(len(p), dtype=bool)
    mask[np.asarray(keep, dtype=np.int64)] = True
    return mask


def _fibonacci(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    y = 1 - 2 * i / n
    r = np.sqrt(1 - y**2)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.column_stack([r * np.sin(phi), y, r * np.cos(phi)])


def _envelope(hair: np.ndarray, centre: np.ndarray, rot: np.ndarray, cfg: TemplateFitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Inner-envelope points ``(B, 3)`` of the hair about ``centre`` and their weights ``(B,)``."""
    q = (hair - centre) @ rot
    d = np.linalg.norm(q, axis=1)
    ok = d > 1e-6
    q, d, pts = q[ok], d[ok], hair[ok]
    dirs = _fibonacci(cfg.n_directions)
    _, b = cKDTree(dirs).query(q / d[:, None])
    order = np.lexsort((d, b))
    bins = b[order]
    counts = np.bincount(bins, minlength=cfg.n_directions)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    good = counts >= cfg.min_bin_points
    pick = starts[good] + np.floor(cfg.envelope_quantile * (counts[good] - 1)).astype(np.int64)
    env = pts[order[pick]]
    el = np.degrees(np.arcsin(np.clip(dirs[good][:, 1], -1.0, 1.0)))
    w = np.clip((el - cfg.envelope_min_elevation_deg) / cfg.envelope_fade_deg + 1.0, 0.0, 1.0)
    keep = w > 0
    return env[keep], w[keep]


def _robust_hair(r: np.ndarray, cfg: TemplateFitConfig) -> np.ndarray:
    """Residuals whose squares are twice the smoothed quantile loss of signed distances ``r`` (mm)."""
    tau, delta, c = cfg.inside_share, cfg.inside_scale, cfg.touch_scale
    a = np.where(r < 0, 1.0 - tau, tau)
    ar = np.abs(r)
    beyond = ar - delta
    rho = np.where(ar < delta, 0.5 * ar**2 / delta, 0.5 * delta + np.where(r < 0, beyond, c * -np.expm1(-beyond / c)))
    return np.sign(r) * np.sqrt(2.0 * a * rho)


def _robust_skin(r: np.ndarray, cfg: TemplateFitConfig) -> np.ndarray:
    """Residuals whose squares are twice the Welsch loss of skin distances ``r`` (mm): redescending, so ears,
    nose, clothing and stray points beyond a few ``skin_scale`` pull nothing."""
    c = cfg.skin_scale
    return np.sign(r) * c * np.sqrt(-np.expm1(-((r / c) ** 2)))


def _similarity_start(skin: np.ndarray, tpl: HeadTemplate, t0: np.ndarray, s0: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Rotation ``(3, 3)``, translation ``(3,)`` and scale of the template's face, ears and upper neck
    registered to the skin points by point-to-point ICP with scaling (open3d), from ``(t0, s0)`` with shrinking
    correspondence distances (40, 20, 10 mm)."""
    import open3d as o3d
    from open3d.pipelines import registration as reg

    u, _ = _icosphere(5)
    el = np.degrees(np.arcsin(u[:, 1]))
    sel = ~tpl.scalp_directions(u) & (el > -70.0)
    model = u[sel] * tpl.radial(u[sel])[:, None]
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(model))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(skin))
    tr = np.eye(4)
    tr[:3, :3] *= s0
    tr[:3, 3] = t0
    est = reg.TransformationEstimationPointToPoint(with_scaling=True)
    stop = reg.ICPConvergenceCriteria(max_iteration=30)
    for dist in (40.0, 20.0, 10.0):
        tr = np.asarray(reg.registration_icp(src, dst, dist, tr, est, stop).transformation)
    scale = float(np.cbrt(np.linalg.det(tr[:3, :3])))
    return tr[:3, :3] / scale, tr[:3, 3].copy(), scale


def fit_template_head(points: np.ndarray, *, orientations: np.ndarray | None = None, skin_points: np.ndarray | None = None,
                      config: TemplateFitConfig | None = None, initial: HeadModel | None = None) -> TemplateHead:
    """Fit the template head to a hair cloud's points ``(N, 3)`` mm (outliers allowed); see the module docstring.

    Args:
        points: the hair cloud's points, mm, world frame.
        orientations: its ``(N, 3)`` sign-free orientations; with them only hair-like points make the
            envelope (skin and random-orientation outliers drop out).
        skin_points: optional ``(M, 3)`` face/neck surface points (a stereo of the skin), mm; outliers allowed.
        config: fitting parameters.
        initial: a head to start from (default :func:`hairfit.head.fit_head` of the points).

    Returns:
        The fitted :class:`TemplateHead`.
    """
    cfg = config or TemplateFitConfig()
    pts = _points("hair points", points, 20)
    skin = _points("skin points", skin_points, 0) if skin_points is not None else np.zeros((0, 3))
    if skin_points is not None and 0 < len(skin) < 10:
        raise HeadFitError(f"template head fit needs at least 10 skin points when any are given, got {len(skin)}")
    if orientations is not None and np.asarray(orientations).shape != pts.shape:
        raise HeadFitError(f"orientations must have the points' shape {pts.shape}, got {np.asarray(orientations).shape}")
    rng = np.random.default_rng(cfg.seed)
    hair = pts[hair_rows(pts, orientations, max_points=cfg.max_points, neighbours=cfg.coherence_neighbours,
                         min_coherence=cfg.min_coherence, min_share=cfg.min_hair_share, rng=rng, what="template head")]
    dense = _radius_inliers(hair, cfg.outlier_radius, cfg.outlier_neighbours)
    if dense.sum() >= 20:
        hair = hair[dense]
    if len(skin) > cfg.max_skin_points:
        skin = skin[np.sort(rng.choice(len(skin), cfg.max_skin_points, replace=False))]

    tpl = head_template()
    start = initial if initial is not None else fit_head(pts, initial_center=np.zeros(3), orientations=orientations)
    # the envelope of the visible hair lies outside the scalp: start a little inside it
    s0 = float(np.mean(np.maximum(np.asarray(start.radii, dtype=np.float64) - 4.0, 20.0) / tpl.cranium_axes))
    t0, w0 = np.asarray(start.center, dtype=np.float64), np.zeros(3)
    if len(skin):
        rot_s, t_s, sc = _similarity_start(skin, tpl, t0, s0)
        angle = np.degrees(Rotation.from_matrix(rot_s).magnitude())
        if angle <= cfg.max_start_rotation_deg and abs(np.log(sc / s0)) <= 0.2:
            t0, s0, w0 = t_s, sc, Rotation.from_matrix(rot_s).as_rotvec()
        else:
            log.info("template head: the skin registration is implausible (%.0f°, scale %.2f); starting from the hair",
                     angle, sc)
    x = np.concatenate([t0, [np.log(s0)], w0, np.zeros(tpl.n_modes)])
    sig_r = np.radians(cfg.rotation_sigma_deg)
    sig_m = np.array([sd for _, sd in SHAPE_MODES]) * cfg.mode_sigma_factor
    x_scale = np.r_[np.full(3, 5.0), 0.03, np.full(3, 0.05), np.full(tpl.n_modes, 3.0)]

    def unpack(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return v[_T], np.full(3, np.exp(v[_S])), Rotation.from_rotvec(v[_W]).as_matrix(), v[_M]

    def priors(v: np.ndarray) -> np.ndarray:
        return np.concatenate([[v[_S] / cfg.size_sigma], v[_W] / sig_r, v[_M] / sig_m])

    def solve(x: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """Rounds of envelope binning, skin gating and least squares from ``x``: (x, cost, envelope, gated skin)."""
        env = np.zeros((0, 3))
        gated = np.zeros((0, 3))
        cost = float("nan")
        # round 0 fits the hair alone; the skin points near that head then join (re-gated every round)
        for rnd in range(cfg.rounds + (1 if len(skin) else 0)):
            t, s, rot, m = unpack(x)
            env, w_env = _envelope(hair, t, rot, cfg)
            if len(env) < 12:
                raise HeadFitError(f"template head fit: only {len(env)} envelope directions hold hair points")
            a_env = np.sqrt(cfg.data_weight * w_env / w_env.sum())
            if len(skin) and rnd > 0:
                near = np.abs(_signed_distance(tpl, t, rot, s, m, skin)[0]) <= cfg.skin_gate
                # the template's neck is cut flat and has no shoulders: only skin above the given elevation
                q = ((skin - t) @ rot) / s
                near &= q[:, 1] >= np.sin(np.radians(cfg.skin_min_elevation_deg)) * np.linalg.norm(q, axis=1)
                gated = skin[near]
                if len(gated) < 10:
                    log.info("template head: only %d skin points near the head; fitting the hair alone", len(gated))
                    gated = np.zeros((0, 3))
            a_skin = np.sqrt(cfg.data_weight * cfg.skin_weight / len(gated)) if len(gated) else 0.0

            def residuals(v: np.ndarray, env: np.ndarray = env, a_env: np.ndarray = a_env, gated: np.ndarray = gated,
                          a_skin: float = a_skin) -> np.ndarray:
                t, s, rot, m = unpack(v)
                parts = [a_env * _robust_hair(_signed_distance(tpl, t, rot, s, m, env)[0], cfg)]
                if len(gated):
                    parts.append(a_skin * _robust_skin(_signed_distance(tpl, t, rot, s, m, gated)[0], cfg))
                parts.append(priors(v))
                return np.concatenate(parts)

            result = least_squares(residuals, x, method="trf", x_scale=x_scale, max_nfev=cfg.max_evaluations)
            x, cost = result.x, float(result.cost)
            log.debug("template head round %d: cost %.2f after %d evaluations (status %d)", rnd, cost, result.nfev,
                      result.status)
        return x, cost, env, gated

    best: tuple[np.ndarray, float, np.ndarray, np.ndarray] | None = None
    for dy in cfg.start_offsets:
        x_try = x.copy()
        x_try[1] += dy
        got = solve(x_try)
        log.debug("template head start %+.0f mm: cost %.2f", dy, got[1])
        if best is None or got[1] < best[1]:
            best = got
    assert best is not None
    x, cost, env, gated = best
    t, s, rot, m = unpack(x)
    whole, scalp = _deformed_meshes(tpl, t, rot, s, m, cfg.mesh_subdivisions)
    d_env = _signed_distance(tpl, t, rot, s, m, env)[0]
    report: dict[str, object] = {
        "center_mm": t.round(3).tolist(), "scale": round(float(s[0]), 4),
        "rotation_deg": np.degrees(Rotation.from_matrix(rot).as_rotvec()).round(2).tolist(),
        "modes_mm": dict(zip(tpl.mode_names, m.round(2).tolist(), strict=True)),
        "envelope_points": len(env), "envelope_inside_share": round(float(np.mean(d_env < 0)), 4),
        "envelope_gap_median_mm": round(float(np.median(d_env)), 2), "skin_points": len(skin),
        "skin_points_used": len(gated), "cost": round(cost, 3),
    }
    if len(gated):
        d_skin = _signed_distance(tpl, t, rot, s, m, gated)[0]
        report["skin_median_abs_mm"] = round(float(np.median(np.abs(d_skin))), 2)
    log.info("template head: centre %s mm, scale %s, modes %s", np.round(t, 1), np.round(s, 3), np.round(m, 1))
    mode = dict(zip(tpl.mode_names, m, strict=True))
    axes = tpl.cranium_axes + np.array([mode["cranium_breadth"], mode["cranium_top"],
                                        0.5 * (mode["cranium_front"] + mode["cranium_back"])])
    return TemplateHead(t, axes * s, scalp, whole, rot, s, m, tpl, report)
