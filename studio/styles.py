"""Ground-truth hairstyles grown procedurally on the synthetic head (no physical simulation).

A style is grown in three vectorized passes, all strands (or all guides) stepped together:

1. **Roots**: ``n_strands`` area-uniform roots on the scalp (:meth:`Head.sample_scalp`); the first
   ``n_strands // wisp_strands`` become *guide* roots and every strand joins the wisp of its nearest guide.
2. **Guides**: each guide grows from its root along the scalp normal (tilted toward the comb direction),
   bending under a gravity heuristic (the direction is pulled toward ``-y`` by ``gravity`` per mm of arc),
   a comb/sweep force, and collision projection onto the head's offset surface ``sdf = layer offset``
   (strands rooted higher lie on top). A ponytail guide instead runs over the scalp to a tie point, then
   hangs from it under gravity. A parallel-transported frame ``(T, U, V)`` is carried along.
3. **Followers**: every strand samples its guide's curve by arc length and adds, in the guide's frame,
   its root offset shrunk toward the tip (wisp clumping), the style's wave (planar sinusoid) or curl
   (helix about the guide, ringlets), and a low-frequency per-strand jitter; the result is resampled to
   uniform spacing at its target length and pushed out of the head (``sdf >= 0.2`` mm beyond the root).

Everything is deterministic given ``seed`` (``np.random.default_rng(seed)``). Units: mm, project frame.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, overload

import numba
import numpy as np
from scipy.spatial import cKDTree

from hairfit.drawing import with_title, write_png
from hairfit.strands import StrandSet
from studio.errors import StudioError
from studio.head import Head, default_head

__all__ = [
    "STYLES",
    "StyleSpec",
    "describe_styles",
    "generate_style",
    "get_style",
    "preview_style_png",
    "style_names",
]

log = logging.getLogger(__name__)

#: Strand-count limits accepted by :func:`generate_style`.
MIN_STRANDS, MAX_STRANDS = 1, 200_000
#: Arc-length limits of any generated strand, mm.
MIN_LENGTH_MM, MAX_LENGTH_MM = 100.0, 600.0

_UP = np.array([0.0, 1.0, 0.0])
_OVERSHOOT = 1.25


@dataclass(frozen=True)
class StyleSpec:
    """Parameters of one procedural hairstyle (lengths in mm, forces in 1/mm).

    Attributes:
        name, description: registry key and a one-line description.
        length_mm: range of final strand lengths (arc length, mm), drawn per wisp then jittered per strand.
        points: points per strand (uniform in arc length).
        guide_steps: growth steps per guide.
        gravity: pull of the direction toward ``-y`` per mm of arc (after ``stiff_mm`` of arc at the root).
        stiff_mm: arc length over which gravity ramps in from zero (root stiffness).
        lift: weight of the scalp normal in the initial direction (vs. the comb direction, weight 1).
        comb: persistent pull toward the comb direction per mm of arc, fading over ``comb_mm``.
        comb_mm: arc length over which the comb force fades out.
        part: the parting as a segment (two points, mm): hair is combed along the scalp away from it
            (a segment on the midline is a centre part; a point in front of the face combs everything back).
        wisp_strands: mean strands per wisp (guide count = n_strands // wisp_strands).
        clump: fraction of a follower's root offset removed at the tip (0 = parallel, 1 = fully clumped).
        clump_power: clumping profile exponent along the strand.
        layer_mm: (min, max) collision offset from the head for the lowest/highest roots.
        wave_mm, wave_len_mm: planar wave amplitude and wavelength (0 amplitude = none).
        curl_mm, curl_pitch_mm: helix radius and pitch about the guide (0 radius = none).
        jitter_mm: amplitude of the low-frequency per-strand jitter.
        adhesion: pull toward the head surface (1/mm) within 25 mm of it (combed hair lies on the head).
        wrap: adhesion everywhere (short cuts) instead of only on the upper head.
        face_clear: sideways push (1/mm) on strands hanging in front of the face.
        sweep: random lateral pull per wisp (1/mm); makes wisps cross (layered).
        layered: lengths grow from crown (short) to nape (long).
        ponytail: gather at ``tie`` then hang.
        tie: tie point of the ponytail (mm); tail_mm: range of tail lengths (mm).
        braid_mm: half-width of a three-strand braid the ponytail's tail is plaited into (0 = a plain tail):
            each guide belongs to one of three sections, which cross over one another every
            ``braid_pitch_mm / 3`` mm along the tail (half as deep front to back as wide).
    """

    name: str
    description: str
    length_mm: tuple[float, float]
    points: int = 64
    guide_steps: int = 120
    gravity: float = 0.02
    stiff_mm: float = 15.0
    lift: float = 0.5
    comb: float = 0.01
    comb_mm: float = 120.0
    part: tuple[tuple[float, float, float], tuple[float, float, float]] = ((0.0, 95.0, 75.0), (0.0, 107.0, -25.0))
    wisp_strands: int = 50
    clump: float = 0.5
    clump_power: float = 1.5
    layer_mm: tuple[float, float] = (1.0, 10.0)
    wave_mm: float = 0.0
    wave_len_mm: float = 50.0
    curl_mm: float = 0.0
    curl_pitch_mm: float = 25.0
    jitter_mm: float = 1.5
    adhesion: float = 0.015
    wrap: bool = False
    face_clear: float = 0.12
    sweep: float = 0.0
    layered: bool = False
    ponytail: bool = False
    tie: tuple[float, float, float] = (0.0, 30.0, -112.0)
    tail_mm: tuple[float, float] = (180.0, 300.0)
    braid_mm: float = 0.0
    braid_pitch_mm: float = 60.0


_STYLES: tuple[StyleSpec, ...] = (
    StyleSpec(
        "short_straight",
        "short straight hair (100-150 mm) combed back and to the sides",
        (100.0, 150.0),
        points=32,
        guide_steps=80,
        gravity=0.012,
        stiff_mm=5.0,
        lift=0.35,
        comb=0.02,
        comb_mm=150.0,
        part=((0.0, 90.0, 190.0), (0.0, 90.0, 190.0)),
        wisp_strands=40,
        clump=0.3,
        layer_mm=(0.5, 8.0),
        jitter_mm=1.0,
        adhesion=0.04,
        wrap=True,
    ),
    StyleSpec(
        "long_straight",
        "long straight hair (300-550 mm), centre part, hanging past the shoulders",
        (300.0, 550.0),
        points=80,
        gravity=0.03,
        lift=0.3,
        comb=0.025,
        wisp_strands=50,
        clump=0.65,
        layer_mm=(1.0, 9.0),
    ),
    StyleSpec(
        "wavy",
        "shoulder-length wavy hair (250-450 mm): planar waves of ~70 mm wavelength about clumped wisps",
        (250.0, 450.0),
        points=100,
        gravity=0.028,
        lift=0.35,
        comb=0.025,
        part=((-25.0, 90.0, 75.0), (-25.0, 104.0, -20.0)),
        wisp_strands=60,
        clump=0.7,
        layer_mm=(1.5, 9.0),
        wave_mm=6.0,
        wave_len_mm=70.0,
    ),
    StyleSpec(
        "curly",
        "curly hair in tight ringlets (150-350 mm of strand): helices of 7 mm radius, 22 mm pitch",
        (150.0, 350.0),
        points=128,
        guide_steps=100,
        gravity=0.03,
        lift=0.6,
        comb=0.01,
        part=((0.0, 100.0, 10.0), (0.0, 100.0, 10.0)),
        wisp_strands=35,
        clump=0.85,
        clump_power=0.6,
        layer_mm=(2.0, 14.0),
        curl_mm=7.0,
        curl_pitch_mm=22.0,
        jitter_mm=0.8,
    ),
    StyleSpec(
        "layered",
        "layered cut (120-480 mm, short at the crown, long at the nape) with crossing swept wisps",
        (120.0, 480.0),
        points=80,
        gravity=0.025,
        lift=0.4,
        comb=0.025,
        part=((28.0, 88.0, 75.0), (28.0, 104.0, -20.0)),
        wisp_strands=45,
        clump=0.7,
        layer_mm=(1.0, 9.0),
        jitter_mm=2.0,
        sweep=0.012,
        layered=True,
    ),
    StyleSpec(
        "ponytail",
        "hair drawn over the scalp to a tie behind the head (y=30, z=-112), then hanging 180-300 mm",
        (100.0, 600.0),
        points=110,
        gravity=0.03,
        stiff_mm=10.0,
        wisp_strands=50,
        clump=1.0,
        layer_mm=(0.5, 3.0),
        jitter_mm=1.0,
        ponytail=True,
    ),
)
_PONYTAIL = next(spec for spec in _STYLES if spec.name == "ponytail")
STYLES: dict[str, StyleSpec] = {
    s.name: s
    for s in (
        *_STYLES,
        replace(_PONYTAIL, name="braid",
                description="hair drawn to a tie behind the head as the ponytail, its tail plaited into a three-strand braid",
                jitter_mm=0.5, tail_mm=(200.0, 280.0), braid_mm=9.0, braid_pitch_mm=60.0),
    )
}


def style_names() -> tuple[str, ...]:
    """Names of the registered styles, in registry order."""
    return tuple(STYLES)


def describe_styles() -> list[tuple[str, str]]:
    """``(name, one-line description)`` for every registered style."""
    return [(s.name, s.description) for s in STYLES.values()]


def get_style(name: str) -> StyleSpec:
    """The :class:`StyleSpec` registered as ``name``; :class:`StudioError` if unknown."""
    try:
        return STYLES[name]
    except KeyError:
        raise StudioError(f"unknown hairstyle {name!r} (known: {', '.join(STYLES)})") from None


# ====================================================================== helpers (all vectorized over rows)
def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _tangent_part(v: np.ndarray, n: np.ndarray) -> np.ndarray:
    return v - np.einsum("...i,...i->...", v, n)[..., None] * n


def _any_perpendicular(t: np.ndarray) -> np.ndarray:
    a = np.where((np.abs(t[:, 1]) < 0.9)[:, None], _UP, np.array([1.0, 0.0, 0.0]))
    return _normalize(np.cross(t, a))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _arclength(c: np.ndarray) -> np.ndarray:
    """``(R, M)`` cumulative arc length of curves ``(R, M, 3)``."""
    seg = np.linalg.norm(np.diff(c, axis=1), axis=2)
    return np.concatenate([np.zeros((c.shape[0], 1)), np.cumsum(seg, axis=1)], axis=1)


def _resample_rows(c: np.ndarray, n: int, length: np.ndarray | None = None) -> np.ndarray:
    """Resample curves ``(R, M, 3)`` to ``n`` points uniform in arc length over ``[0, length]`` (default: the whole curve).

    A curve shorter than its ``length`` is extended straight along its last segment.
    """
    c = np.ascontiguousarray(c, dtype=np.float64)
    if length is None:
        target = np.full(c.shape[0], -1.0)
    else:
        target = np.ascontiguousarray(np.broadcast_to(length, c.shape[:1]), np.float64)
    out = np.empty((c.shape[0], n, 3))
    _resample_kernel(c, target, out)
    return out


@numba.njit(parallel=True, cache=True)
def _resample_kernel(c, target, out):  # pragma: no cover - compiled
    r, m, _ = c.shape
    n = out.shape[1]
    for i in numba.prange(r):
        acc = np.empty(m)
        acc[0] = 0.0
        for k in range(1, m):
            dx = c[i, k, 0] - c[i, k - 1, 0]
            dy = c[i, k, 1] - c[i, k - 1, 1]
            dz = c[i, k, 2] - c[i, k - 1, 2]
            acc[k] = acc[k - 1] + np.sqrt(dx * dx + dy * dy + dz * dz)
        total = acc[m - 1]
        length = total if target[i] < 0 else target[i]
        j = 0
        for q in range(n):
            s = length * q / (n - 1)
            if s >= total:
                # beyond the end: continue straight along the last segment
                seg = acc[m - 1] - acc[m - 2]
                e = s - total
                for d in range(3):
                    dirn = (c[i, m - 1, d] - c[i, m - 2, d]) / seg if seg > 1e-12 else 0.0
                    out[i, q, d] = c[i, m - 1, d] + e * dirn
                continue
            while j < m - 2 and acc[j + 1] <= s:
                j += 1
            span = acc[j + 1] - acc[j]
            w = (s - acc[j]) / span if span > 1e-12 else 0.0
            w = min(max(w, 0.0), 1.0)
            for d in range(3):
                out[i, q, d] = c[i, j, d] * (1.0 - w) + c[i, j + 1, d] * w


@numba.njit(parallel=True, cache=True)
def _follow_kernel(
    curves, gu, gv, g_al, gi, clen, ou, ov, roots, tie_s, pony, clump, clump_pow,
    spread, lam, phase, amp, wave_len, wphase, wamp, curl_pitch, cphase, rr, out,
):  # pragma: no cover - compiled  # fmt: skip
    """Every follower along its guide: guide point + (clumped root offset + jitter + wave + curl) in the guide frame.

    Strand ``i`` samples its guide ``gi[i]`` at ``D`` arc lengths ``s`` in ``[0, clen[i]]``; the root
    correction (the part of the root offset along the guide) fades out over the first 20 mm.
    """
    n_s = out.shape[0]
    d_n = out.shape[1]
    m = curves.shape[1]
    two_pi = 2.0 * np.pi
    for i in numba.prange(n_s):
        g = gi[i]
        j = 0
        cx = cy = cz = 0.0
        for k in range(d_n):
            f = k / (d_n - 1)
            s = f * clen[i]
            while j < m - 2 and g_al[g, j + 1] < s:
                j += 1
            span = g_al[g, j + 1] - g_al[g, j]
            w = (s - g_al[g, j]) / span if span > 1e-12 else 0.0
            w = min(max(w, 0.0), 1.0)
            p = np.empty(3)
            u = np.empty(3)
            v = np.empty(3)
            for d in range(3):
                p[d] = curves[g, j, d] * (1.0 - w) + curves[g, j + 1, d] * w
                u[d] = gu[g, j, d] * (1.0 - w) + gu[g, j + 1, d] * w
                v[d] = gv[g, j, d] * (1.0 - w) + gv[g, j + 1, d] * w
            nu = max(np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]), 1e-12)
            nv = max(np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), 1e-12)
            if pony:
                t0 = max(tie_s[g], 1.0)
                keep = 1.0 - min(max(s / t0, 0.0), 1.0)
                after = min(max((s - tie_s[g]) / 80.0, 0.0), 1.0)
                sm = after * after * (3.0 - 2.0 * after) * (1.0 + 2.0 * after)
                cu = keep * ou[i] + sm * spread[i, 0]
                cv = keep * ov[i] + sm * spread[i, 1]
            else:
                keep = 1.0 - clump * f**clump_pow
                cu = keep * ou[i]
                cv = keep * ov[i]
            r60 = min(s / 60.0, 1.0)
            cu += amp[i, 0] * r60 * np.sin(two_pi * s / lam[i, 0] + phase[i, 0])
            cv += amp[i, 1] * r60 * np.sin(two_pi * s / lam[i, 1] + phase[i, 1])
            x = min(max(s / 30.0, 0.0), 1.0)
            ramp = x * x * (3.0 - 2.0 * x)
            if wamp[i] != 0.0:
                cu += ramp * wamp[i] * np.sin(two_pi * s / wave_len + wphase[i])
            if rr[i] != 0.0:
                ang = two_pi * s / curl_pitch + cphase[i]
                cu += ramp * rr[i] * np.cos(ang)
                cv += ramp * rr[i] * np.sin(ang)
            for d in range(3):
                p[d] += cu * u[d] / nu + cv * v[d] / nv
            if k == 0:
                cx, cy, cz = roots[i, 0] - p[0], roots[i, 1] - p[1], roots[i, 2] - p[2]
            fade = min(max(1.0 - s / 20.0, 0.0), 1.0)
            out[i, k, 0] = p[0] + cx * fade
            out[i, k, 1] = p[1] + cy * fade
            out[i, k, 2] = p[2] + cz * fade


def _transport_frames(c: np.ndarray, u0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangents and a parallel-transported normal frame ``(T, U, V)``, each ``(R, M, 3)``, of curves ``(R, M, 3)``."""
    d = np.diff(c, axis=1)
    t = np.concatenate([d[:, :1], 0.5 * (d[:, 1:] + d[:, :-1]), d[:, -1:]], axis=1)
    t = _normalize(t)
    u = np.empty_like(c)
    u[:, 0] = _any_perpendicular(t[:, 0]) if u0 is None else _normalize(_tangent_part(u0, t[:, 0]))
    for k in range(1, c.shape[1]):
        uk = _tangent_part(u[:, k - 1], t[:, k])
        bad = np.linalg.norm(uk, axis=1) < 1e-6
        if bad.any():
            uk[bad] = _any_perpendicular(t[bad, k])
        u[:, k] = _normalize(uk)
    return t, u, np.cross(t, u)


# ====================================================================== guide growth
def _comb_directions(spec: StyleSpec, roots: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Unit tangent comb directions ``(R, 3)`` at roots: along the scalp away from the parting segment, and down."""
    a = np.asarray(spec.part[0], dtype=np.float64)
    ab = np.asarray(spec.part[1], dtype=np.float64) - a
    t = np.clip((roots - a) @ ab / max(float(ab @ ab), 1e-9), 0.0, 1.0)
    v = _normalize(roots - (a + t[:, None] * ab)) - 0.3 * _UP
    v = _tangent_part(v, normals)
    # on the parting itself the direction is undefined: comb those roots backward
    weak = np.linalg.norm(v, axis=1) < 0.2
    if weak.any():
        v[weak] += _tangent_part(np.array([0.0, -0.3, -1.0]), normals[weak])
    return _normalize(v)


def _grow(
    head: Head,
    spec: StyleSpec,
    start: np.ndarray,
    direction: np.ndarray,
    length: np.ndarray,
    offset: np.ndarray,
    comb_dir: np.ndarray,
    sweep_dir: np.ndarray,
    *,
    steps: int,
    gravity_ramp: bool = True,
) -> np.ndarray:
    """Grow ``R`` curves together: ``(R, steps, 3)`` float64 points, step length ``length / (steps - 1)``."""
    r = start.shape[0]
    ds = (length / (steps - 1))[:, None]
    out = np.empty((r, steps, 3))
    pos = start.copy()
    d = _normalize(direction)
    out[:, 0] = pos
    down = -_UP
    dist, grad = head.sdf_grad(pos)
    for k in range(1, steps):
        s = (k * ds)[:, 0]
        g = spec.gravity * (np.clip(s / max(spec.stiff_mm, 1e-6), 0.0, 1.0) if gravity_ramp else np.ones_like(s))
        comb = spec.comb * np.clip(1.0 - s / spec.comb_mm, 0.0, 1.0)
        # comb and sweep act along the head surface (their tangential part at the nearest surface point)
        comb_t = _tangent_part(comb[:, None] * comb_dir + spec.sweep * sweep_dir, grad)
        force = g[:, None] * down + comb_t
        if spec.face_clear > 0:
            # keep the face clear: strands in front of it are pushed sideways, toward the nearer cheek
            front = _smoothstep((pos[:, 2] - 10.0) / 30.0) * (1.0 - _smoothstep((np.abs(pos[:, 0]) - 55.0) / 25.0))
            front *= 1.0 - _smoothstep((pos[:, 1] - 40.0) / 30.0)
            force[:, 0] += spec.face_clear * front * np.where(pos[:, 0] >= 0, 1.0, -1.0)
        if spec.adhesion > 0:
            # combed hair is pressed onto the head (all over for stiff short cuts, else only above its equator)
            near = np.clip(1.0 - (dist - offset) / 25.0, 0.0, 1.0)
            where = 1.0 if spec.wrap else _smoothstep((grad[:, 1] + 0.2) / 0.5)
            force = force - (spec.adhesion * near * where)[:, None] * grad
        d = _normalize(d + ds * force)
        new = pos + ds * d
        dist, grad = head.sdf_grad(new)
        # the layer offset is reached gradually over the first 15 mm, so strands leave the root gently
        off_k = offset * _smoothstep(s / 15.0)
        low = dist < off_k
        if low.any():
            new[low] += (off_k[low] - dist[low])[:, None] * grad[low]
            step = _normalize(new[low] - pos[low])
            new[low] = pos[low] + ds[low] * step
            dist2, grad2 = head.sdf_grad(new[low])
            new[low] += np.maximum(off_k[low] - dist2, 0.0)[:, None] * grad2
            # slide along the surface: drop only the inward part of the direction
            dl = d[low]
            inward = np.minimum(np.einsum("ij,ij->i", dl, grad2), 0.0)
            d[low] = _normalize(dl - inward[:, None] * grad2)
        dist, grad = head.sdf_grad(new)
        pos = new
        out[:, k] = pos
    return out


def _ponytail_guides(
    head: Head, spec: StyleSpec, roots: np.ndarray, offset: np.ndarray, tail_len: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Ponytail guide curves ``(G, M, 3)`` (scalp path to the tie, then the tail) and their scalp-path lengths ``(G,)``."""
    g = roots.shape[0]
    center = np.asarray(head.cranium.center)
    tie = np.asarray(spec.tie, dtype=np.float64)
    # each guide reaches the tie at its own spot within a ~9 mm gathered bundle
    tie_pts = tie + rng.normal(0.0, 4.0, (g, 3)) * np.array([1.0, 1.0, 0.3])
    tie_pts = head.push_out(tie_pts, offset_mm=2.0)
    a = _normalize(roots - center)
    b = _normalize(tie_pts - center)
    omega = np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0))[:, None]
    ms = 48
    f = np.linspace(0.0, 1.0, ms)[None, :]
    so = np.maximum(np.sin(omega), 1e-6)
    wa = np.sin((1.0 - f) * omega) / so
    wb = np.sin(f * omega) / so
    dirs = wa[..., None] * a[:, None] + wb[..., None] * b[:, None]
    rad_a = np.linalg.norm(roots - center, axis=1)[:, None]
    rad_b = np.linalg.norm(tie_pts - center, axis=1)[:, None]
    scalp = center + dirs * ((1.0 - f) * rad_a + f * rad_b)[..., None]
    # lie on the offset surface, lifting gently from the root and merging into the tie
    off = offset[:, None] * np.sin(np.pi * np.minimum(f, 0.5)) ** 2 * (1.0 - f) + 2.0 * f
    flat = head.project(scalp.reshape(-1, 3), offset_mm=off.ravel(), iterations=4).reshape(g, ms, 3)
    flat[:, 0] = roots
    flat[:, -1] = tie_pts
    scalp_len = _arclength(flat)[:, -1]
    # the tail: leave the tie backward and down, then hang
    # a braid holds its tail together: its guides leave the tie nearly parallel
    d0 = _normalize(np.array([0.0, -0.35, -1.0]) + rng.normal(0.0, 0.02 if spec.braid_mm > 0 else 0.08, (g, 3)))
    zero = np.zeros((g, 3))
    tail_spec = replace(spec, comb=0.0, sweep=0.0)
    tail = _grow(head, tail_spec, tie_pts, d0, tail_len, np.full(g, 3.0), zero, zero, steps=spec.guide_steps)
    if spec.braid_mm > 0:
        tail = _plait(tail, spec)
    return np.concatenate([flat, tail[:, 1:]], axis=1), scalp_len


def _plait(tail: np.ndarray, spec: StyleSpec) -> np.ndarray:
    """Ponytail tails ``(G, M, 3)`` plaited into a three-strand braid: guide ``g`` belongs to section ``g % 3``,
    which swings across the tail (``braid_mm`` wide, half as deep) a third of a period out of phase with the
    others, the swing fading in over the first 15 mm below the tie."""
    g = tail.shape[0]
    _, u, v = _transport_frames(tail, np.array([1.0, 0.0, 0.0]))
    s = _arclength(tail)[..., None]
    w = 2 * np.pi * s / spec.braid_pitch_mm + (2 * np.pi / 3) * (np.arange(g) % 3)[:, None, None]
    fade = _smoothstep(np.clip(s / 15.0, 0.0, 1.0))
    return tail + fade * spec.braid_mm * (np.sin(w) * u + 0.5 * np.sin(2 * w) * v)


# ====================================================================== the generator
@overload
def generate_style(
    name: str | StyleSpec,
    *,
    n_strands: int = ...,
    seed: int = ...,
    head: Head | None = ...,
    points: int | None = ...,
    with_wisps: Literal[False] = ...,
) -> StrandSet: ...


@overload
def generate_style(
    name: str | StyleSpec,
    *,
    n_strands: int = ...,
    seed: int = ...,
    head: Head | None = ...,
    points: int | None = ...,
    with_wisps: Literal[True],
) -> tuple[StrandSet, np.ndarray]: ...


def generate_style(
    name: str | StyleSpec,
    *,
    n_strands: int = 25_000,
    seed: int = 0,
    head: Head | None = None,
    points: int | None = None,
    with_wisps: bool = False,
) -> StrandSet | tuple[StrandSet, np.ndarray]:
    """Grow the named ground-truth hairstyle.

    Args:
        name: a registered style name (see :func:`style_names`) or a :class:`StyleSpec`.
        n_strands: number of strands, 1..200000 (10k-60k is the realistic range).
        seed: seed of ``np.random.default_rng``; equal seeds give identical hair.
        head: the subject (default: :func:`default_head`).
        points: points per strand (default: the style's ``points``), 4..512.
        with_wisps: also return each strand's wisp (guide) index, ``(S,)`` int64.

    Returns:
        A :class:`StrandSet` (mm, root first, every strand ``points`` points, lengths in [100, 600] mm,
        roots on the scalp, no point inside the head); with ``with_wisps=True``, the pair
        ``(strands, wisp)``.
    """
    spec = name if isinstance(name, StyleSpec) else get_style(name)
    if not isinstance(n_strands, int | np.integer) or not MIN_STRANDS <= n_strands <= MAX_STRANDS:
        raise StudioError(f"strand count must be an integer in [{MIN_STRANDS}, {MAX_STRANDS}], got {n_strands!r}")
    n_pts = spec.points if points is None else int(points)
    if not 4 <= n_pts <= 512:
        raise StudioError(f"points per strand must be in [4, 512], got {points}")
    head = head or default_head()
    rng = np.random.default_rng(seed)
    t_start = time.perf_counter()
    s = int(n_strands)

    roots, normals = head.sample_scalp(s, rng)
    n_guides = max(1, min(s, s // max(spec.wisp_strands, 1)))
    groot, gnorm = roots[:n_guides], normals[:n_guides]
    wisp = cKDTree(groot).query(roots, k=1)[1]
    wisp[:n_guides] = np.arange(n_guides)

    y_lo, y_hi = -60.0, 107.0
    elev = np.clip((roots[:, 1] - y_lo) / (y_hi - y_lo), 0.0, 1.0)
    layer = spec.layer_mm[0] + (spec.layer_mm[1] - spec.layer_mm[0]) * elev

    # ---------------------------------------------------------------- target lengths (final arc length)
    lo, hi = spec.length_mm
    if spec.layered:
        base = lo + (hi - lo) * (1.0 - elev[:n_guides]) ** 1.2
        g_len = base * rng.uniform(0.85, 1.1, n_guides)
    else:
        g_len = rng.uniform(lo, hi, n_guides)
    # keep 2 % inside the limits: the final collision pass changes lengths by a little
    strand_len = np.clip(g_len[wisp] * rng.uniform(0.85, 1.0, s), MIN_LENGTH_MM * 1.05, MAX_LENGTH_MM * 0.97)

    # curl/wave lengthen a strand relative to its guide's centre curve
    if spec.curl_mm > 0:
        curl_r = spec.curl_mm * rng.uniform(0.85, 1.15, n_guides)
        stretch = np.sqrt(1.0 + (2 * np.pi * curl_r / spec.curl_pitch_mm) ** 2)
    else:
        curl_r = np.zeros(n_guides)
        stretch = np.ones(n_guides)
    if spec.wave_mm > 0:
        stretch = stretch * (1.0 + (np.pi * spec.wave_mm / spec.wave_len_mm) ** 2 * 0.9)
    # followers are built ~25 % longer than needed along their guide, then cut at their exact length
    centre_len = strand_len / stretch[wisp] * _OVERSHOOT

    # ---------------------------------------------------------------- guides
    comb_dir = _comb_directions(spec, groot, gnorm)
    sweep_dir = np.zeros((n_guides, 3))
    if spec.sweep > 0:
        side = _normalize(np.cross(gnorm, comb_dir))
        sweep_dir = side * rng.choice([-1.0, 1.0], n_guides)[:, None] * rng.uniform(0.3, 1.0, n_guides)[:, None]
    g_off = layer[:n_guides] + curl_r + spec.wave_mm
    if spec.ponytail:
        tail_len = rng.uniform(*spec.tail_mm, s)
        g_tail = np.zeros(n_guides)
        np.maximum.at(g_tail, wisp, tail_len * _OVERSHOOT)
        curves, scalp_len = _ponytail_guides(head, spec, groot, layer[:n_guides], g_tail, rng)
        curves = _resample_rows(curves, spec.guide_steps * 2)
        g_total = _arclength(curves)[:, -1]
        # followers reach the tie with their guide, then hang for their own tail length
        strand_len = np.clip(scalp_len[wisp] + tail_len, MIN_LENGTH_MM * 1.05, MAX_LENGTH_MM * 0.97)
        centre_len = np.minimum(strand_len * _OVERSHOOT, g_total[wisp])
        tie_s = scalp_len
    else:
        g_max = np.zeros(n_guides)
        np.maximum.at(g_max, wisp, centre_len)
        d0 = _normalize(spec.lift * gnorm + comb_dir)
        curves = _grow(head, spec, groot, d0, g_max, g_off, comb_dir, sweep_dir, steps=spec.guide_steps)
        g_total = _arclength(curves)[:, -1]
        tie_s = None
    _, gu, gv = _transport_frames(curves)

    # ---------------------------------------------------------------- followers
    # arc-length samples along each strand's guide (dense; resampled to n_pts at the end)
    n_dense = n_pts + n_pts // 2 if spec.curl_mm > 0 else n_pts + n_pts // 4
    gi = wisp
    off = roots - groot[gi]  # root offset of each follower in its guide's root frame
    ou = np.einsum("ij,ij->i", off, gu[gi, 0])
    ov = np.einsum("ij,ij->i", off, gv[gi, 0])
    spread = rng.normal(0.0, 3.5, (s, 2)) if tie_s is not None else np.zeros((s, 2))
    # low-frequency per-strand jitter, growing from the root
    lam = rng.uniform(80.0, 220.0, (s, 2))
    phase = rng.uniform(0.0, 2 * np.pi, (s, 2))
    amp = spec.jitter_mm * rng.uniform(0.5, 1.0, (s, 2))
    wphase, wamp, cphase, rr = (np.zeros(s) for _ in range(4))
    if spec.wave_mm > 0:
        wphase = rng.uniform(0.0, 2 * np.pi, n_guides)[gi] + rng.normal(0.0, 0.15, s)
        wamp = spec.wave_mm * rng.uniform(0.8, 1.2, n_guides)[gi]
    if spec.curl_mm > 0:
        cphase = rng.uniform(0.0, 2 * np.pi, n_guides)[gi] + rng.normal(0.0, 0.2, s)
        rr = curl_r[gi] * rng.uniform(0.9, 1.1, s)
    pts = np.empty((s, n_dense, 3))
    _follow_kernel(
        np.ascontiguousarray(curves), np.ascontiguousarray(gu), np.ascontiguousarray(gv), _arclength(curves),
        gi.astype(np.int64), centre_len, ou, ov, roots,
        tie_s if tie_s is not None else np.zeros(n_guides), tie_s is not None, float(spec.clump), float(spec.clump_power),
        spread, lam, phase, amp, float(spec.wave_len_mm), wphase, wamp, float(spec.curl_pitch_mm), cphase, rr, pts,
    )  # fmt: skip

    # final length control and uniform spacing
    pts = _resample_rows(pts, n_pts, strand_len)
    pts = _resolve_collisions(head, pts, roots)
    pts = _enforce_lengths(head, pts, roots, strand_len)
    counts = np.full(s, n_pts, dtype=np.int64)
    strands = StrandSet.from_counts(pts.reshape(-1, 3), counts)
    log.info("style %s: %d strands x %d points in %.2f s", spec.name, s, n_pts, time.perf_counter() - t_start)
    if with_wisps:
        return strands, wisp.astype(np.int64)
    return strands


def _enforce_lengths(head: Head, pts: np.ndarray, roots: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Re-cut (or extend at the tip) the few strands the collision pass pushed outside [100, 600] mm."""
    for _ in range(4):
        length = _arclength(pts)[:, -1]
        bad = np.flatnonzero((length < MIN_LENGTH_MM) | (length > MAX_LENGTH_MM))
        if bad.size == 0:
            break
        fixed = _resample_rows(pts[bad], pts.shape[1], target[bad])
        pts[bad] = _resolve_collisions(head, fixed, roots[bad])
    return pts


def _resolve_collisions(head: Head, pts: np.ndarray, roots: np.ndarray) -> np.ndarray:
    """Push every non-root point out to ``sdf >= 0.2`` mm; roots set exactly. ``(S, N, 3)`` in and out."""
    s, n, _ = pts.shape
    body = pts[:, 1:].reshape(-1, 3)
    body = head.push_out(body, offset_mm=0.2, iterations=10)
    pts[:, 1:] = body.reshape(s, n - 1, 3)
    pts[:, 0] = roots
    return pts


# ====================================================================== preview
def preview_style_png(
    strands: StrandSet,
    head: Head | None,
    path: str | Path,
    *,
    max_strands: int = 3000,
    view_px: int = 420,
    title: str | None = None,
) -> Path:
    """Write a 3-view (front, left side, back) orthographic line drawing of hair on the head as a PNG.

    The head mesh is drawn as shaded triangles and the strands as polylines, painter-sorted by depth
    per primitive (so hair behind the head is hidden). ``max_strands`` strands are drawn (a fixed subset).
    Returns the path written.
    """
    import cv2

    head = head or default_head()
    mesh = head.mesh(resolution_mm=5.0)
    v = mesh.vertices.astype(np.float64)
    faces = mesh.faces
    keep_f = v[faces].mean(axis=1)[:, 1] > -300.0
    faces = faces[keep_f]
    fn = mesh.face_normals()[keep_f]
    sel = strands
    if strands.n_strands > max_strands:
        idx = np.linspace(0, strands.n_strands - 1, max_strands).astype(np.int64)
        sel = strands.select(idx)
    p = sel.points.astype(np.float64)
    seg_mask = sel._segment_mask()
    a_idx = np.flatnonzero(seg_mask)
    wisp_col = np.repeat(np.arange(sel.n_strands) % 7, sel.counts)[a_idx]

    lo = np.array([-230.0, -340.0])
    hi = np.array([230.0, 150.0])
    scale = view_px / float(max(hi - lo))
    w_px = int((hi[0] - lo[0]) * scale)
    h_px = int((hi[1] - lo[1]) * scale)
    # view rotations: columns are (screen-x, screen-y, toward-viewer) axes in world coordinates
    views = {
        "front": (np.array([-1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])),
        "left side": (np.array([0, 0, 1.0]), np.array([0, 1.0, 0]), np.array([1.0, 0, 0])),
        "back": (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, -1.0])),
    }
    light = _normalize(np.array([0.3, 0.6, 1.0]))
    panels = []
    for label, (ex, ey, ez) in views.items():
        img = np.full((h_px, w_px, 3), 255, np.uint8)

        def to_px(q: np.ndarray, ex: np.ndarray = ex, ey: np.ndarray = ey) -> np.ndarray:
            x = (q @ ex - lo[0]) * scale
            y = (hi[1] - q @ ey) * scale
            return np.stack([x, y], axis=-1)

        tri2 = to_px(v[faces])  # (F, 3, 2)
        # triangles are sorted a few mm back so hair lying on the skin is drawn over it
        tri_depth = (v[faces] @ ez).mean(axis=1) - 6.0
        front_facing = fn @ ez > 0
        # shading: lambert with the light fixed to the viewer
        shade = np.clip(0.35 + 0.65 * np.abs(fn @ (light[0] * ex + light[1] * ey + light[2] * ez)), 0, 1)
        seg_a = to_px(p[a_idx])
        seg_b = to_px(p[a_idx + 1])
        seg_depth = 0.5 * (p[a_idx] + p[a_idx + 1]) @ ez
        items_depth = np.concatenate([tri_depth[front_facing], seg_depth])
        n_tri = int(front_facing.sum())
        order = np.argsort(items_depth, kind="stable")
        tri_sel = tri2[front_facing]
        shade_sel = shade[front_facing]
        hair_d = (seg_depth - seg_depth.min()) / max(float(np.ptp(seg_depth)), 1e-6)
        palette = np.array([[30, 50, 90], [35, 60, 105], [25, 45, 80], [40, 70, 115], [30, 55, 100], [20, 40, 75], [45, 75, 120]])
        tri_i = (tri_sel * 16).astype(np.int32)
        sa = (seg_a * 16).astype(np.int32)
        sb = (seg_b * 16).astype(np.int32)
        for it in order:
            if it < n_tri:
                c = shade_sel[it]
                col = (int(150 * c + 40), int(175 * c + 45), int(215 * c + 40))
                cv2.fillConvexPoly(img, tri_i[it], col, lineType=cv2.LINE_AA, shift=4)
            else:
                k = it - n_tri
                base = palette[wisp_col[k]] * (0.6 + 0.8 * hair_d[k])
                cv2.line(img, tuple(sa[k]), tuple(sb[k]), tuple(int(x) for x in np.clip(base, 0, 255)), 1, cv2.LINE_AA, shift=4)
        cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        panels.append(img)
    out = np.concatenate(panels, axis=1)
    return write_png(path, with_title(out, title) if title else out)
