"""The synthetic studio's renderer: anti-aliased hair strands, an occluding head/body mesh and the booth backdrop.

Every strand is drawn as a thin **anti-aliased line** with a hair shading model; the head/body mesh goes
through OpenGL. The split follows the profile on Mesa's llvmpipe (the CPU OpenGL we render with): its cost is
per primitive (set-up and binning, ~0.3 µs each), not per pixel, so the ~2.3 M segments of a 30k-strand style
cost ~0.75 CPU-s per view as aliased one-pixel GL lines and ~1.3 CPU-s as camera-facing quads, before any
shading or blending — 66 views would not fit the 60 s budget on two cores. A segment covers only ~6 x 2
pixels, so our own scan converter (numba) draws it with analytic coverage in a fraction of that. Per view:

1. **Mesh** (OpenGL 3.3 core via ``moderngl`` on a headless EGL context; only when there is a mesh): one
   depth-tested draw into ``RGBA16F`` premultiplied colour (alpha = coverage) and ``R32F`` camera depth (mm),
   optionally multisampled (``samples``) for smooth silhouettes, read back once per attachment.
2. **Hair points** (numba, on every core): project every point with the COLMAP pinhole model in float64
   (``u = fx X/Z + cx``, ``v = fy Y/Z + cy``, pixel centres at ``i + 0.5``) with the image-plane direction of
   its tangent; drop the segments hidden behind the mesh over their whole footprint (a third, typically);
   colour the points of the others: Kajiya–Kay diffuse plus two shifted specular lobes (a white primary
   lobe shifted toward the tip, a hair-coloured secondary lobe shifted toward the root, as in Marschner's R
   and TRT), a per-strand colour jitter, a root-darkening term and a volumetric ambient-occlusion proxy (how
   deep a point lies inside the hair volume along its direction from the head centre). The
   view-independent part (diffuse, shifted tangents, light weights) is computed once per renderer; only
   the camera changes.
3. **Binning**: each segment's record (end points, ``1/z``, colours, orientations) goes into every
   64-px tile its footprint touches.
4. **Scan conversion** (numba, tiles on every core, each in the core's cache): a tile's records are sorted
   front to back (counting sort of the depth); each is a line ``HairLook.line_width_px`` wide and a pixel
   takes its coverage by the pixel's 1-px box footprint,
   ``c(d) = max(0, min(d + w/2, 1/2) - max(d - w/2, -1/2))``, ``d`` the signed distance (px) of the pixel
   centre to the segment's centre line — a 2-px tent for the default 1-px line: the same area as a
   one-pixel line, without stair steps. Fragments behind the mesh (its depth at the pixel centre) are
   dropped; the rest composite front to back (``C += T a c``, ``T *= 1 - a``) and a pixel takes no more
   colour once its transmittance ``T`` is below 1e-3. Segments that can no longer change any pixel they
   touch (opaque and behind the truth hair there, or behind the mesh) are skipped per 4-px block — most of
   them in dense hair.
5. **Compose**: ``linear = C + T (mesh + (1 - mesh coverage) backdrop)``; the backdrop is a booth
   cyclorama computed per pixel from the world ray direction (plain, or with the procedural texture of
   :class:`StudioTextures`), so the clean plate of :meth:`HairRenderer.render_plate` is exactly the
   background of every photo.

Truth maps stay exact labels (not anti-aliased): a pixel is **hair** when its centre lies inside a visible
strand's line (``|d| <= w/2``, in front of the mesh); its orientation and depth are those of the nearest
such strand (perspective-correct: ``1/z`` is interpolated along the projected segment). The truth maps do not
depend on the storage order of the strands (colours only where segments lie at the same depth to within the
sort's bins), and nothing depends on the number of threads.

Projection: the GL projection of the mesh (:func:`gl_projection`) is built from the COLMAP intrinsics and
extrinsics, and the hair is projected with the same model, so a world point lands where
:meth:`recon.colmap_model.Image.project` puts it. GL window coordinates put pixel centres at ``i + 0.5`` —
COLMAP's convention — so NDC ``x = 2u/W - 1`` and ``y = 1 - 2v/H`` (GL rows are read back bottom first).
Only undistorted (``SIMPLE_PINHOLE``/``PINHOLE``) cameras can be rendered exactly.

:func:`studio.camera.develop` turns a linear render into a photo (lens blur, vignetting, shot + read noise, sRGB, 8 bit) and
:func:`studio.camera.encode_jpeg` compresses it.

The numba kernels live in :mod:`studio._raster`; this module holds the looks, the GL mesh pass and
the orchestration. The kernels run serially (``nogil``) on the renderer's own threads, as many as numba's
thread setting (``NUMBA_NUM_THREADS`` / :func:`numba.set_num_threads`) or a view's ``threads``, rather than
as numba parallel loops: they compile three times faster and can be called from several threads at once.
So a shoot can also draw several views at once, one thread each (:meth:`HairRenderer.render` is thread-safe:
per-view buffers per call, every GL call on the renderer's one GL thread), which keeps every core busy
without a barrier per kernel.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numba
import numpy as np

from hairfit.mesh import TriangleMesh
from hairfit.strands import StrandSet
from recon.colmap_model import Camera, Image
from studio._raster import (
    _OCC_BLOCK,
    _TILE,
    _backdrop,
    _cull_and_count,
    _fill_tiles,
    _hair_static,
    _mesh_occluders,
    _project,
    _render_tiles,
    _shade,
    _volume_occlusion_kernel,
)
from studio.errors import StudioError

if TYPE_CHECKING:
    import moderngl

__all__ = [
    "HairLook",
    "HairRenderer",
    "StudioLook",
    "StudioTextures",
    "ViewRender",
    "gl_projection",
    "simplify_for_render",
]

log = logging.getLogger(__name__)

#: hair closer to the camera than this (mm) is not drawn (the GL near plane of the mesh)
NEAR_MM = 50.0


def _check_unit(name: str, value: float, *, lo: float = 0.0, hi: float = 1.0) -> None:
    if not (lo <= value <= hi):
        raise StudioError(f"{name} must be in [{lo}, {hi}], got {value}")


def _check_rgb(name: str, rgb: tuple[float, float, float]) -> None:
    if len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
        raise StudioError(f"{name} must be three linear RGB values in [0, 1], got {rgb}")


@dataclass(frozen=True)
class HairLook:
    """Hair appearance. Colours are linear RGB in [0, 1].

    ``line_width_px`` is the drawn width of one strand in pixels. A real hair (~0.08 mm) is ~0.1 px wide at
    booth distance, but a 30k-strand style has far fewer strands than a head (~100k), so each stands for a
    small wisp; 1 px keeps the density of hair in the photos. ``opacity`` scales every strand's coverage.
    """

    colour: tuple[float, float, float] = (0.060, 0.030, 0.015)
    colour_jitter: float = 0.35
    primary_shift: float = -0.10
    primary_exponent: float = 90.0
    primary_strength: float = 0.22
    secondary_shift: float = 0.14
    secondary_exponent: float = 18.0
    secondary_strength: float = 0.9
    root_darkening: float = 0.45
    occlusion: float = 0.8
    line_width_px: float = 1.0
    opacity: float = 1.0

    def __post_init__(self) -> None:
        _check_rgb("HairLook.colour", self.colour)
        _check_unit("HairLook.colour_jitter", self.colour_jitter)
        _check_unit("HairLook.root_darkening", self.root_darkening)
        _check_unit("HairLook.occlusion", self.occlusion)
        _check_unit("HairLook.line_width_px", self.line_width_px, lo=0.05, hi=8.0)
        _check_unit("HairLook.opacity", self.opacity)
        for name in ("primary_exponent", "secondary_exponent"):
            _check_unit(f"HairLook.{name}", getattr(self, name), lo=1.0, hi=1e4)
        for name in ("primary_strength", "secondary_strength"):
            _check_unit(f"HairLook.{name}", getattr(self, name), hi=10.0)


#: the kinds of :class:`StudioTextures`
TEXTURE_KINDS = ("plain", "textured")
#: the clothing patterns of :class:`StudioTextures`
CLOTHES_PATTERNS = ("stripes", "knit")


@dataclass(frozen=True)
class StudioTextures:
    """Procedural texture of the booth, the clothes and the skin: what a real booth photo holds besides hair.

    ``kind="plain"`` (the default) is the flat booth: a grey cyclorama in 12 panels, flat clothes and skin;
    every other setting is then ignored and the renders are those of a look without textures, to the bit.
    ``kind="textured"`` adds structure with strong oriented edges, the kind that fools hair segmentation
    and orientation filters:

    * **backdrop** (a function of the world ray only, so a clean plate stays exactly the background of every
      photo): each of the 12 wall panels gets a fabric twill, a wood grain or brushed stripes at its own
      angle, amplitude ``backdrop_contrast`` (relative to the wall's albedo) and period about
      ``backdrop_period_mm`` (mm on the wall, which is ~1.7 mm a pixel at booth distance); ``backdrop_strips``
      long high-contrast strips (tape, cables, battens: 3-12 mm wide, 0.3-0.9 m long, any angle) lie across
      the wall at heights where head silhouettes fall (±0.9 m); the floor gets planks with a grain (of
      contrast ``backdrop_contrast`` too: 0 and no strips give the plain booth behind a textured subject).
    * **clothes** (below ``StudioLook.clothes_below_y``): ``clothes_pattern`` ``"stripes"`` (horizontal
      bands) or ``"knit"`` (chevron stitches in columns), period ``clothes_period_mm`` (mm on the body),
      mixed toward a light yarn colour by ``clothes_contrast``; a ribbed collar band at the top either way.
    * **skin**: fine oriented pore noise of relative amplitude ``skin_contrast`` and two brows of hair-like
      strokes, darkened by the factor ``brows`` (0: no brows).

    Patterns are band-limited to the pixel footprint (they fade rather than alias when they get finer than a
    pixel). ``seed`` draws the panels' textures and the strips; the same seed gives the same booth.
    """

    kind: str = "plain"
    seed: int = 0
    backdrop_contrast: float = 0.35
    backdrop_period_mm: float = 7.0
    backdrop_strips: int = 40
    clothes_pattern: str = "stripes"
    clothes_contrast: float = 0.85
    clothes_period_mm: float = 16.0
    skin_contrast: float = 0.12
    brows: float = 0.75

    def __post_init__(self) -> None:
        if self.kind not in TEXTURE_KINDS:
            raise StudioError(f"StudioTextures.kind must be one of {', '.join(TEXTURE_KINDS)}, got {self.kind!r}")
        if self.clothes_pattern not in CLOTHES_PATTERNS:
            raise StudioError(
                f"StudioTextures.clothes_pattern must be one of {', '.join(CLOTHES_PATTERNS)}, got {self.clothes_pattern!r}"
            )
        for name in ("backdrop_contrast", "clothes_contrast", "skin_contrast", "brows"):
            _check_unit(f"StudioTextures.{name}", getattr(self, name))
        for name in ("backdrop_period_mm", "clothes_period_mm"):
            _check_unit(f"StudioTextures.{name}", getattr(self, name), lo=0.5, hi=1000.0)
        if not 0 <= self.backdrop_strips <= 256:
            raise StudioError(f"StudioTextures.backdrop_strips must be in [0, 256], got {self.backdrop_strips}")

    @property
    def textured(self) -> bool:
        return self.kind == "textured"


@dataclass(frozen=True)
class StudioLook:
    """Booth appearance and sensor model. Colours are linear RGB in [0, 1]; directions point toward the lights.

    ``psf_sigma`` is the lens + demosaicing blur (Gaussian sigma, px). The strands are anti-aliased by the
    renderer, so it models optics only (it no longer has to hide stair steps). ``texture``: the procedural
    texture of the backdrop, clothes and skin (:class:`StudioTextures`; plain by default).
    """

    skin: tuple[float, float, float] = (0.56, 0.34, 0.25)
    clothes: tuple[float, float, float] = (0.05, 0.07, 0.11)
    clothes_below_y: float = -150.0
    backdrop: tuple[float, float, float] = (0.42, 0.44, 0.47)
    floor: tuple[float, float, float] = (0.16, 0.16, 0.17)
    ambient: float = 0.22
    lights: tuple[tuple[float, float, float, float], ...] = (
        (0.45, 0.55, 0.75, 0.95),  # key: front-left, above (x, y, z, intensity)
        (-0.70, 0.25, 0.55, 0.45),  # fill: front-right
        (0.00, 1.00, 0.05, 0.50),  # top
        (0.15, 0.45, -0.90, 0.55),  # rim from behind
    )
    exposure: float = 1.25
    shot_noise: float = 1.0 / 1500.0  # variance per unit of linear signal
    read_noise: float = 0.0025  # standard deviation, linear units
    vignetting: float = 0.25  # brightness loss at the image corners
    psf_sigma: float = 0.4  # lens + demosaicing blur, Gaussian sigma in pixels (0: none)
    jpeg_quality: int = 92
    texture: StudioTextures = StudioTextures()

    def __post_init__(self) -> None:
        if not isinstance(self.texture, StudioTextures):
            raise StudioError(f"StudioLook.texture must be a StudioTextures, got {type(self.texture).__name__}")
        for name in ("skin", "clothes", "backdrop", "floor"):
            _check_rgb(f"StudioLook.{name}", getattr(self, name))
        if not 1 <= len(self.lights) <= 4:
            raise StudioError(f"StudioLook.lights must hold 1 to 4 lights, got {len(self.lights)}")
        for light in self.lights:
            if len(light) != 4 or math.hypot(*light[:3]) < 1e-9 or light[3] < 0:
                raise StudioError(f"StudioLook.lights entries must be (x, y, z, intensity >= 0) with a direction, got {light}")
        _check_unit("StudioLook.ambient", self.ambient, hi=4.0)
        _check_unit("StudioLook.exposure", self.exposure, hi=100.0)
        _check_unit("StudioLook.vignetting", self.vignetting)
        _check_unit("StudioLook.psf_sigma", self.psf_sigma, hi=10.0)
        if self.shot_noise < 0 or self.read_noise < 0:
            raise StudioError(f"StudioLook noise must be >= 0, got shot {self.shot_noise}, read {self.read_noise}")
        if not 1 <= self.jpeg_quality <= 100:
            raise StudioError(f"StudioLook.jpeg_quality must be in [1, 100], got {self.jpeg_quality}")


@dataclass
class ViewRender:
    """One view's linear render and its ground truth, rows top first (row ``r`` ↔ ``v = r + 0.5``).

    Attributes:
        linear: ``(H, W, 3)`` float32 linear RGB (before exposure, noise and gamma), hair anti-aliased.
        coverage: ``(H, W)`` float32 fraction of the pixel covered by mesh or hair (``1 - T (1 - mesh)``).
        hair_coverage: ``(H, W)`` float32 fraction covered by visible hair (``1 - T``, anti-aliased).
        mask: ``(H, W)`` bool hair label: the pixel centre lies inside a visible strand's line.
        angle: ``(H, W)`` float32 orientation θ ∈ [0, π) (from +u toward +v) of the nearest strand there,
            0 where not ``valid``.
        valid: ``(H, W)`` bool, hair pixels with a well-defined orientation.
        depth: ``(H, W)`` float32 camera depth (mm) of the nearest hair where ``mask``, else of the mesh,
            0 on the backdrop.
    """

    linear: np.ndarray
    coverage: np.ndarray
    hair_coverage: np.ndarray
    mask: np.ndarray
    angle: np.ndarray
    valid: np.ndarray
    depth: np.ndarray


def gl_projection(camera: Camera, *, near: float = NEAR_MM, far: float = 10000.0) -> np.ndarray:
    """``(4, 4)`` float64 OpenGL projection from COLMAP intrinsics (camera frame x right, y down, z forward).

    Maps camera point ``(X, Y, Z)`` to clip space with ``w = Z``, ``x_ndc = 2u/W - 1``, ``y_ndc = 1 - 2v/H``
    (``u = fx X/Z + cx``, ``v = fy Y/Z + cy``, COLMAP pixels), ``z_ndc`` = -1 at ``near``, +1 at ``far`` (mm).
    """
    _require_pinhole(camera)
    fx, fy = camera.focal
    cx, cy = camera.principal_point
    w, h = camera.width, camera.height
    return np.array(
        [
            [2 * fx / w, 0.0, 2 * cx / w - 1, 0.0],
            [0.0, -2 * fy / h, 1 - 2 * cy / h, 0.0],
            [0.0, 0.0, (far + near) / (far - near), -2 * far * near / (far - near)],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )


def _require_pinhole(camera: Camera) -> None:
    if camera.has_distortion:
        raise StudioError(f"camera {camera.camera_id} ({camera.model}) has lens distortion; the renderer needs a pinhole camera")


_MESH_VS = """
#version 330
uniform mat4 mvp;
uniform mat4 w2c;
in vec3 in_pos;
in vec3 in_nrm;
in float in_scalp;
out vec3 v_pos;
out vec3 v_nrm;
out float v_scalp;
out float v_z;
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_pos = in_pos;
    v_nrm = in_nrm;
    v_scalp = in_scalp;
    v_z = (w2c * vec4(in_pos, 1.0)).z;
}
"""

# The mesh's fragment shader. Without TEXTURED (the plain look) it is the flat-albedo shader, token for token;
# _init_gl defines TEXTURED for StudioTextures(kind="textured"): patterned clothes, pores and brows.
_MESH_FS = """
#version 330
uniform vec3 eye;
uniform vec4 lights[4];
uniform int n_lights;
uniform float ambient;
uniform vec3 skin;
uniform vec3 clothes;
uniform vec3 scalp_col;
uniform float clothes_y;
in vec3 v_pos;
in vec3 v_nrm;
in float v_scalp;
in float v_z;
layout(location = 0) out vec4 out_colour;  // linear RGB, alpha 1 (coverage after the MSAA resolve)
layout(location = 1) out float out_z;      // camera depth, mm
#ifdef TEXTURED
uniform vec4 tex_clothes;  // pattern (0 stripes, 1 knit), contrast, period (mm), 0
uniform vec3 tex_skin;     // pore contrast, brow darkening, seed phase
const vec3 yarn = vec3(0.62, 0.60, 0.55);
const float TAU = 6.2831853;
// gain of a sinusoid of this period (mm) over a pixel footprint fw (mm): it fades instead of aliasing
float band(float period, float fw) {
    float x = fw / period;
    return exp(-4.93 * x * x);
}
// sharpened stripes in [0, 1], fading to their mean as they get finer than a pixel
float stripe(float x, float period, float fw) {
    return 0.5 + 0.5 * clamp(3.0 * cos(TAU * x / period), -1.0, 1.0) * band(period, fw);
}
float hash3(vec3 p) {
    p = fract(p * 0.3183099 + vec3(0.71, 0.113, 0.419));
    p *= 17.0;
    return fract(p.x * p.y * p.z * (p.x + p.y + p.z));
}
float value_noise(vec3 x) {  // trilinear value noise in [0, 1], one lattice cell per unit
    vec3 i = floor(x);
    vec3 f = x - i;
    f = f * f * (3.0 - 2.0 * f);
    float n00 = mix(hash3(i), hash3(i + vec3(1, 0, 0)), f.x);
    float n10 = mix(hash3(i + vec3(0, 1, 0)), hash3(i + vec3(1, 1, 0)), f.x);
    float n01 = mix(hash3(i + vec3(0, 0, 1)), hash3(i + vec3(1, 0, 1)), f.x);
    float n11 = mix(hash3(i + vec3(0, 1, 1)), hash3(i + vec3(1, 1, 1)), f.x);
    return mix(mix(n00, n10, f.y), mix(n01, n11, f.y), f.z);
}
vec3 clothes_albedo(vec3 p, float fw) {
    vec2 r = p.xz - vec2(0.0, -22.0);  // around the neck's axis
    float arc = atan(r.x, r.y) * length(r);  // mm around the body (a seam at the back)
    float contrast = tex_clothes.y, period = tex_clothes.z;
    float pattern;
    if (p.y > clothes_y - 28.0) {
        pattern = 0.55 + 0.45 * stripe(arc, 4.0, fw);  // ribbed collar: fine vertical ribs
    } else if (tex_clothes.x < 0.5) {
        pattern = stripe(p.y, period, fw);  // horizontal stripes
    } else {  // knit: columns of chevron stitches, dark gaps between the columns
        float col = 0.5 * period;
        float f = fract(arc / col) - 0.5;
        float stitch = 0.35 * period;
        pattern = stripe(p.y + 1.4 * stitch * abs(f), stitch, 2.0 * fw) * (0.55 + 0.45 * stripe(arc, col, fw));
    }
    return mix(clothes, yarn, contrast * pattern);
}
vec3 skin_albedo(vec3 p, float fw) {
    // pores: fine noise stretched along y (2.5 x 0.8 mm cells)
    float pores = 2.0 * value_noise(p * vec3(1.25, 0.4, 1.25) + vec3(tex_skin.z)) - 1.0;
    float g = 1.0 + tex_skin.x * pores * band(1.6, fw);
    // brows: strokes along an arch above each eye, on the face only
    float ax = abs(p.x);
    float t = (ax - 31.0) / 20.0;
    if (p.z > 45.0 && abs(t) < 1.0) {
        float centre = 27.0 + 6.0 * (1.0 - t * t);
        float half_w = 4.5 * (1.0 - 0.45 * (t + 1.0) * 0.5);
        float d = p.y - centre;
        float in_brow = 1.0 - smoothstep(half_w - 1.0, half_w + 1.0, abs(d));
        in_brow *= 1.0 - smoothstep(0.8, 1.0, abs(t));
        float across = ax * 0.34 - d * 0.94;  // strokes slanted ~20 deg up and outward
        float strokes = stripe(across, 1.3, fw);
        g *= 1.0 - tex_skin.y * in_brow * (0.55 + 0.45 * strokes);
    }
    return skin * g;
}
#endif
void main() {
    vec3 N = normalize(v_nrm);
    vec3 V = normalize(eye - v_pos);
    if (dot(N, V) < 0.0) N = -N;
    float cloth = 1.0 - smoothstep(clothes_y - 8.0, clothes_y + 8.0, v_pos.y);
#ifdef TEXTURED
    float fw = max(length(dFdx(v_pos)), length(dFdy(v_pos)));  // the pixel's footprint on the surface, mm
    vec3 albedo = mix(mix(skin_albedo(v_pos, fw), scalp_col, clamp(v_scalp, 0.0, 1.0)), clothes_albedo(v_pos, fw), cloth);
#else
    vec3 albedo = mix(mix(skin, scalp_col, clamp(v_scalp, 0.0, 1.0)), clothes, cloth);
#endif
    vec3 c = albedo * ambient;
    for (int i = 0; i < n_lights; ++i) {
        vec3 L = lights[i].xyz;
        float wrap = clamp((dot(N, L) + 0.25) / 1.25, 0.0, 1.0);
        vec3 H = normalize(L + V);
        float spec = (1.0 - cloth) * 0.04 * pow(max(dot(N, H), 0.0), 24.0);
        c += lights[i].w * (albedo * wrap + vec3(spec));
    }
    out_colour = vec4(c, 1.0);
    out_z = v_z;
}
"""


#: the wall's strips are found per pixel through this many bins of arc length
_STRIP_BINS = 64


def _texture_tables(texture: StudioTextures) -> tuple[np.ndarray, ...]:
    """The backdrop kernel's texture arrays (:func:`studio._raster._backdrop`), drawn from ``texture.seed``.

    Returns ``knobs`` ``(3,)`` float64 (on, contrast, period mm; all 0 for the plain booth), ``panels``
    ``(12, 6)`` float64 per wall panel (kind 0 twill / 1 grain / 2 brushed, cos and sin of its direction,
    period mm, phase in periods, amplitude), ``strips`` ``(N, 7)`` float64 (arc position and height of the
    centre mm, cos and sin of the direction, half length and half width mm, relative contrast) and the
    strips that reach each of ``_STRIP_BINS`` bins of arc length ``[-πR, πR)``: ``strip_ids[start[b]:start[b + 1]]``
    (int64; a strip's reach is its half length + half width + 20 mm, more than a pixel's footprint).
    """
    if not texture.textured:
        return np.zeros(3), np.zeros((12, 6)), np.zeros((0, 7)), np.zeros(_STRIP_BINS + 1, np.int64), np.zeros(0, np.int64)
    rng = np.random.default_rng([texture.seed, 0x7E47])
    period = texture.backdrop_period_mm
    angle = rng.uniform(0.0, np.pi, 12)
    panels = np.stack(
        [
            rng.integers(0, 3, 12).astype(np.float64),
            np.cos(angle),
            np.sin(angle),
            period * rng.uniform(0.7, 1.4, 12),
            rng.uniform(0.0, 1.0, 12),
            rng.uniform(0.6, 1.0, 12),
        ],
        axis=1,
    )
    n = texture.backdrop_strips
    theta = rng.uniform(0.0, np.pi, n)
    dark = rng.random(n) < 0.5
    strips = np.stack(
        [
            rng.uniform(-np.pi, np.pi, n) * 1800.0,
            rng.uniform(-900.0, 900.0, n),
            np.cos(theta),
            np.sin(theta),
            rng.uniform(150.0, 450.0, n),
            rng.uniform(1.5, 6.0, n),
            np.where(dark, rng.uniform(-0.75, -0.45, n), rng.uniform(0.5, 0.9, n)),
        ],
        axis=1,
    )
    circ = 2 * np.pi * 1800.0
    bin_mm = circ / _STRIP_BINS
    members: list[list[int]] = [[] for _ in range(_STRIP_BINS)]
    for k, (s0, reach) in enumerate(zip(strips[:, 0], strips[:, 4] + strips[:, 5] + 20.0, strict=True)):
        lo, hi = math.floor((s0 - reach + circ / 2) / bin_mm), math.floor((s0 + reach + circ / 2) / bin_mm)
        for b in range(lo, hi + 1):
            members[b % _STRIP_BINS].append(k)
    start = np.zeros(_STRIP_BINS + 1, np.int64)
    start[1:] = np.cumsum([len(m) for m in members])
    ids = np.array([k for m in members for k in m], np.int64)
    knobs = np.array([1.0, texture.backdrop_contrast, period])
    return knobs, np.ascontiguousarray(panels), np.ascontiguousarray(strips), start, ids


# ---------------------------------------------------------------------------------------------- scene preparation
def _turning_curvature(strands: StrandSet) -> np.ndarray:
    """``(P,)`` float32 turning angle / mean edge length at interior points (1/mm), 0 at strand ends."""
    p = strands.points
    e = np.diff(p, axis=0)
    ln = np.linalg.norm(e, axis=1)
    e0, e1, l0, l1 = e[:-1], e[1:], ln[:-1], ln[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", e0, e1) / (l0 * l1)
        k = np.arccos(np.clip(cos, -1.0, 1.0)) / (0.5 * (l0 + l1))
    kappa = np.zeros(p.shape[0], dtype=np.float32)
    kappa[1:-1] = np.where(np.isfinite(k), k, 0.0)
    kappa[strands.offsets[:-1]] = 0.0
    kappa[strands.offsets[1:] - 1] = 0.0
    return kappa


def simplify_for_render(strands: StrandSet, *, tolerance_mm: float = 0.15, max_spacing_mm: float = 8.0) -> StrandSet:
    """Resample each strand to fewer, evenly spaced points where that keeps it within ``tolerance_mm``.

    A chord ``c`` across an arc of radius ``R`` deviates by the sagitta ``c² / 8R``; each strand gets the
    spacing ``min(max_spacing_mm, sqrt(8 R tolerance))`` for its tight bends (1.5 × RMS curvature) and
    never more points than it had. At 1.2 m a pixel is ~0.7 mm, so the default stays within ~0.2 px.
    """
    if strands.n_strands == 0 or strands.n_points <= 2 * strands.n_strands:
        return strands
    kappa = _turning_curvature(strands)
    # a strand's representative tight bend: 1.5 x its RMS curvature (a helix's κ; isolated kinks count less)
    rms = np.sqrt(np.add.reduceat(kappa.astype(np.float64) ** 2, strands.offsets[:-1]) / strands.counts)
    k95 = np.maximum(1.5 * rms, 1e-6)
    spacing = np.minimum(max_spacing_mm, np.sqrt(8.0 * tolerance_mm / k95))
    new_counts = np.maximum(2, np.ceil(strands.lengths() / spacing).astype(np.int64) + 1)
    new_counts = np.minimum(new_counts, np.maximum(strands.counts, 2))
    if (new_counts >= strands.counts).all():
        return strands
    single = strands.counts < 2
    if single.any():
        new_counts[single] = 2
    return strands.resample_counts(new_counts)


def _uniform(prog: moderngl.Program, name: str) -> moderngl.Uniform:
    """The uniform ``name`` of the mesh shader (moderngl types ``prog[name]`` as any kind of program member)."""
    return cast("moderngl.Uniform", prog[name])


def _vertex_normals(mesh: TriangleMesh) -> np.ndarray:
    v = mesh.vertices.astype(np.float64)
    f = mesh.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # area-weighted
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def _volume_occlusion(points: np.ndarray, centre: np.ndarray, *, bins: tuple[int, int] = (48, 96)) -> np.ndarray:
    """``(P,)`` float32 in [0.25, 1]: 0.25 deep inside the hair volume, 1 on its outer surface.

    Per direction bin from ``centre`` (``bins`` = elevation x azimuth), a point's depth is its radius between
    the bin's innermost and outermost hair point (mm; bins thinner than 8 mm count as surface).
    """
    out = np.ones(points.shape[0], np.float32)
    if points.shape[0]:
        _volume_occlusion_kernel(np.ascontiguousarray(points, np.float32), np.asarray(centre, np.float64), bins[0], bins[1], out)
    return out


class _ViewBuffers:
    """One view's working memory: the projected hair, the tile records, the mesh read-back and the backdrop.

    A renderer keeps a few of these (one per view being drawn at the same moment), so that several threads can
    render views at once while the view-independent hair data is shared. Shapes: ``P`` hair points, ``S``
    segments, ``H x W`` pixels; records grow as a view needs (~1.8 M x 64 B for a 30k-strand style).
    """

    def __init__(self, height: int, width: int, n_tiles: int, n_points: int, n_segments: int) -> None:
        f4 = np.float32
        self.tile_start = np.zeros(n_tiles + 1, np.int64)
        self.rec = np.zeros((0, 16), f4)  # per-tile segment records (see _fill_tiles)
        self.key = np.zeros(0, f4)
        self.gl_rgba = np.zeros((height, width, 4), f4)  # mesh pass read-back (GL rows: bottom first)
        self.gl_z = np.zeros((height, width), f4)
        self.occluder = np.full((-(-height // _OCC_BLOCK), -(-width // _OCC_BLOCK)), np.inf, f4)
        self.plate = np.zeros((height, width, 3), f4)  # the backdrop of camera plate_key
        self.plate_key: tuple | None = None
        self.uvz = np.zeros((n_points, 3), f4)
        self.rgb = np.zeros((n_points, 3), f4)
        self.dir2 = np.zeros((n_points, 2), f4)
        self.visible = np.zeros(n_segments, np.uint8)
        self.needed = np.zeros(n_points, np.uint8)


class HairRenderer:
    """Renders one scene (strands + mesh) from many COLMAP cameras of the same image size.

    Args:
        strands: the hair (mm, world frame); per-point ``color`` is used when present.
        mesh: head/body mesh (mm) that occludes hair, or None (then no OpenGL context is needed).
        width, height: image size in pixels (every rendered camera must have it).
        hair, studio: appearance.
        samples: MSAA samples of the mesh pass (clamped to the context's maximum; 0, the default: one sample
            per pixel). They smooth the mesh silhouettes only — the strands are always anti-aliased
            analytically — and cost ~0.13 CPU-s per view on llvmpipe (4 samples, 864 x 1296).
        seed: seeds the per-strand colour jitter.
        head_centre: ``(3,)`` mm, the centre used for hair normals and the occlusion proxy.
        simplify_mm: drop strand points that :func:`simplify_for_render` finds redundant at this tolerance
            (mm; None keeps every point). Fewer segments render faster; the deviation is sub-pixel.

    The strands are prepared once (tangents, colours, occlusion, segment list) and every view reuses them.
    :meth:`render` and :meth:`render_plate` may be called from several threads at once: each call takes a
    set of per-view buffers of its own (kept for reuse, one set per concurrent call), and every OpenGL call
    runs on the renderer's one GL thread, which owns the context (a GL context is current on one thread).
    A view's kernels run on ``threads`` threads (numba's setting by default); a caller that draws views on
    several threads of its own passes ``threads=1``. ``n_hair_segments`` is the number of line segments
    drawn per view. Use as a context manager or call :meth:`close` to release the GL context and threads.
    """

    def __init__(
        self,
        strands: StrandSet | None,
        mesh: TriangleMesh | None,
        *,
        width: int,
        height: int,
        hair: HairLook = HairLook(),
        studio: StudioLook = StudioLook(),
        samples: int = 0,
        seed: int = 0,
        head_centre: tuple[float, float, float] = (0.0, 0.0, 0.0),
        simplify_mm: float | None = 0.15,
    ) -> None:
        self.width, self.height = int(width), int(height)
        if self.width <= 0 or self.height <= 0:
            raise StudioError(f"image size must be positive, got {width}x{height}")
        if samples < 0:
            raise StudioError(f"samples must be >= 0, got {samples}")
        self.hair, self.studio = hair, studio
        self.head_centre = np.asarray(head_centre, dtype=np.float64).reshape(3)
        self.ctx: moderngl.Context | None = None
        self.samples = 0
        self._lock = threading.Lock()  # guards the free buffers and the kernel thread pool
        self._pools: dict[int, ThreadPoolExecutor] = {}
        self._gl_thread: ThreadPoolExecutor | None = None
        self._free: list[_ViewBuffers] = []
        h, w = self.height, self.width
        lights = np.array([light for light in studio.lights[:4]], dtype=np.float64).reshape(-1, 4)
        lights[:, :3] /= np.linalg.norm(lights[:, :3], axis=1, keepdims=True)
        self._lights = np.ascontiguousarray(lights)
        self._texture = _texture_tables(studio.texture)
        self._n_tx, self._n_ty = -(-w // _TILE), -(-h // _TILE)
        self._no_rgba = np.zeros((h, w, 4), np.float32)  # "no mesh" (read only)
        self._no_z = np.zeros((h, w), np.float32)
        self.n_hair_segments = 0
        self._seg: np.ndarray | None = None
        self._n_points = 0
        if strands is not None and simplify_mm is not None:
            strands = simplify_for_render(strands, tolerance_mm=simplify_mm)
        if strands is not None and strands.n_points > 1:
            self._prepare_hair(strands, seed)
        self._mesh_vao: moderngl.VertexArray | None = None
        if mesh is not None and mesh.faces.size:
            self._gl_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hair-render-gl")
            try:
                self._gl_thread.submit(self._init_gl, mesh, samples).result()
            except BaseException:
                self.close()
                raise

    # ------------------------------------------------------------------ setup
    def _prepare_hair(self, strands: StrandSet, seed: int) -> None:
        rng = np.random.default_rng([seed, 0x4A1E])
        n_p = strands.n_points
        rand = rng.random(strands.n_strands).astype(np.float32)
        lengths = strands.lengths()
        with np.errstate(invalid="ignore", divide="ignore"):
            u = strands.arclength() / np.repeat(np.where(lengths > 0, lengths, 1.0), strands.counts)
        if strands.color is not None:
            col = strands.color.astype(np.float32)
        else:
            col = np.broadcast_to(np.asarray(self.hair.colour, np.float32), (n_p, 3))
        jitter = 1.0 + self.hair.colour_jitter * (rand - 0.5) * 2.0
        f4 = np.float32
        self._pos = np.ascontiguousarray(strands.points, dtype=f4)
        self._tan = np.ascontiguousarray(strands.tangents(), dtype=f4)
        self._col = np.ascontiguousarray(col * np.repeat(jitter, strands.counts)[:, None], dtype=f4)
        occ = _volume_occlusion(strands.points, self.head_centre)
        attr = np.ascontiguousarray(np.stack([np.repeat(rand, strands.counts), u.astype(f4), occ], axis=1), dtype=f4)
        hl = self.hair
        self._t12 = np.zeros((n_p, 6), f4)
        self._diffuse = np.zeros((n_p, 3), f4)
        self._light_w = np.zeros((n_p, 4), f4)
        self._glint = np.zeros(n_p, f4)
        args = (
            self._pos,
            self._tan,
            self._col,
            attr,
            self.head_centre,
            self._lights,
            np.array([self.studio.ambient, hl.root_darkening, hl.occlusion], np.float64),
            np.array([hl.primary_shift, hl.secondary_shift], np.float64),
            self._t12,
            self._diffuse,
            self._light_w,
            self._glint,
        )
        self._in_parallel(_hair_static, n_p, args, self._threads(None))
        # segment k joins points seg[k] and seg[k] + 1 of the same strand
        joins = np.ones(n_p - 1, dtype=bool)
        joins[strands.offsets[1:-1] - 1] = False
        self._seg = np.flatnonzero(joins).astype(np.int64)
        self.n_hair_segments = int(self._seg.size)
        self._n_points = n_p

        def lobe(exponent: float, strength: float) -> list[float]:
            half = exponent / 2.0  # x**e = (1 - (T.H)²)**(e/2)
            return [half, strength, float(half == round(half) and half <= 4096)]

        self._lobes = np.array(
            [lobe(hl.primary_exponent, hl.primary_strength), lobe(hl.secondary_exponent, hl.secondary_strength)], np.float64
        )

    def _init_gl(self, mesh: TriangleMesh, samples: int) -> None:
        """Create the context and the mesh's GL objects (on the GL thread, like every other GL call)."""
        import moderngl

        self._mgl = moderngl
        try:
            # moderngl's stub types **settings as dict values; the keyword values are plain strings
            ctx = self.ctx = moderngl.create_standalone_context(backend="egl")  # type: ignore[arg-type]
        except Exception as exc:
            raise StudioError(f"cannot create a headless OpenGL (EGL) context: {exc}") from exc
        self.samples = int(min(samples, ctx.max_samples))
        log.debug("GL renderer %s, %d samples", ctx.info.get("GL_RENDERER"), self.samples)
        size = (self.width, self.height)
        self._fbo = ctx.framebuffer(
            [
                ctx.renderbuffer(size, 4, samples=self.samples, dtype="f2"),
                ctx.renderbuffer(size, 1, samples=self.samples, dtype="f4"),
            ],
            ctx.depth_renderbuffer(size, samples=self.samples),
        )
        self._resolved = (
            ctx.framebuffer([ctx.renderbuffer(size, 4, dtype="f2"), ctx.renderbuffer(size, 1, dtype="f4")])
            if self.samples
            else self._fbo
        )
        tex = self.studio.texture
        fs = _MESH_FS.replace("#version 330\n", "#version 330\n#define TEXTURED\n", 1) if tex.textured else _MESH_FS
        prog = self._mesh_prog = ctx.program(vertex_shader=_MESH_VS, fragment_shader=fs)
        nrm = _vertex_normals(mesh)
        scalp = mesh.vertex_labels.get("scalp")
        scalp = np.zeros(mesh.vertices.shape[0], np.float32) if scalp is None else np.asarray(scalp, np.float32)
        data = np.ascontiguousarray(np.hstack([mesh.vertices, nrm, scalp[:, None]]), dtype="f4")
        self._mesh_vbo = ctx.buffer(data.tobytes())
        self._mesh_ibo = ctx.buffer(mesh.faces.astype(np.uint32).tobytes())
        self._mesh_vao = ctx.vertex_array(
            prog,
            [(self._mesh_vbo, "3f 3f 1f", "in_pos", "in_nrm", "in_scalp")],
            index_buffer=self._mesh_ibo,
            index_element_size=4,
        )
        st, hl = self.studio, self.hair
        lights = np.zeros((4, 4), np.float32)
        lights[: len(self._lights)] = self._lights
        _uniform(prog, "lights").write(lights.tobytes())
        _uniform(prog, "n_lights").value = len(self._lights)
        _uniform(prog, "ambient").value = st.ambient
        _uniform(prog, "skin").value = st.skin
        _uniform(prog, "clothes").value = st.clothes
        _uniform(prog, "scalp_col").value = tuple(0.5 * np.asarray(hl.colour) + 0.5 * np.asarray(st.skin) * 0.4)
        _uniform(prog, "clothes_y").value = st.clothes_below_y
        if tex.textured:
            pattern = float(CLOTHES_PATTERNS.index(tex.clothes_pattern))
            _uniform(prog, "tex_clothes").value = (pattern, tex.clothes_contrast, tex.clothes_period_mm, 0.0)
            phase = float(np.random.default_rng([tex.seed, 0x5C1A]).uniform(0.0, 1000.0))
            _uniform(prog, "tex_skin").value = (tex.skin_contrast, tex.brows, phase)

    # ------------------------------------------------------------------ rendering
    def _check_camera(self, camera: Camera) -> None:
        if (camera.width, camera.height) != (self.width, self.height):
            raise StudioError(
                f"camera {camera.camera_id} is {camera.width}x{camera.height}, renderer is {self.width}x{self.height}"
            )
        _require_pinhole(camera)

    def _mesh_pass(self, camera: Camera, image: Image, buf: _ViewBuffers) -> None:
        """Draw the mesh into the GL buffers and read them back into ``buf.gl_rgba`` / ``buf.gl_z`` (GL thread only)."""
        mgl, ctx, prog, vao = self._mgl, self.ctx, self._mesh_prog, self._mesh_vao
        assert ctx is not None and vao is not None  # _init_gl made them: render passes the mesh only then
        w2c = image.world_to_camera
        _uniform(prog, "mvp").write((gl_projection(camera) @ w2c).T.astype("f4").tobytes())
        _uniform(prog, "w2c").write(w2c.T.astype("f4").tobytes())
        _uniform(prog, "eye").value = tuple(float(x) for x in image.centre)
        self._fbo.use()
        ctx.viewport = (0, 0, self.width, self.height)
        self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.disable(mgl.CULL_FACE | mgl.BLEND)
        ctx.enable(mgl.DEPTH_TEST)
        ctx.depth_func = "<="
        vao.render(mgl.TRIANGLES)
        if self.samples:
            ctx.copy_framebuffer(self._resolved, self._fbo)
        self._resolved.read_into(buf.gl_rgba, components=4, attachment=0, dtype="f4")
        self._resolved.read_into(buf.gl_z, components=1, attachment=1, dtype="f4")

    @staticmethod
    def _camera_key(camera: Camera, image: Image) -> tuple:
        return (camera.width, camera.height, camera.params.tobytes(), image.qvec.tobytes(), image.tvec.tobytes())

    def _backdrop_for(self, camera: Camera, image: Image, buf: _ViewBuffers, n_threads: int) -> np.ndarray:
        """The booth behind this camera in ``buf.plate`` (kept with the camera's key: a photo and its plate share it)."""
        key = self._camera_key(camera, image)
        if key != buf.plate_key:
            fx, fy = camera.focal
            cx, cy = camera.principal_point
            args = (
                np.ascontiguousarray(image.rotation.T),
                np.array([fx, fy, cx, cy], np.float64),
                np.asarray(image.centre, np.float64),
                np.asarray(self.studio.backdrop, np.float64),
                np.asarray(self.studio.floor, np.float64),
                *self._texture,
                buf.plate,
            )
            buf.plate_key = None  # not valid while it is being written
            self._in_parallel(_backdrop, self.height, args, n_threads)
            buf.plate_key = key
        return buf.plate

    def _bin_hair(self, camera: Camera, image: Image, buf: _ViewBuffers, n_threads: int) -> None:
        """Project the hair for this camera, drop the segments hidden behind ``buf.occluder``, colour the points of
        the others and bin those into tiles (``buf.rec``/``key``/``tile_start``)."""
        fx, fy = camera.focal
        cx, cy = camera.principal_point
        rot = np.ascontiguousarray(image.rotation, dtype=np.float64)
        intr = np.array([fx, fy, cx, cy], np.float64)
        seg = self._seg
        assert seg is not None  # render bins the hair only when there is some
        n_p, n_s = self._pos.shape[0], seg.size
        tvec = np.asarray(image.tvec, np.float64)
        self._in_parallel(_project, n_p, (self._pos, self._tan, rot, tvec, intr, buf.uvz, buf.dir2), n_threads)
        box = (self.width, self.height, 0.5 * self.hair.line_width_px + 0.5, NEAR_MM)
        # per chunk of segments (one per thread) and tile: how many records, then where each chunk writes its
        # own, so that every tile holds its records in segment order, however many threads there are
        edges = np.linspace(0, n_s, n_threads + 1).astype(np.int64)
        chunks = list(itertools.pairwise(int(e) for e in edges))
        counts = np.zeros((len(chunks), buf.tile_start.size - 1), np.int64)
        buf.needed[:] = 0
        cull = (seg, buf.uvz, *box, buf.occluder, _TILE, self._n_tx, buf.visible, buf.needed)
        self._run([(_cull_and_count, (lo, hi, *cull, counts[c])) for c, (lo, hi) in enumerate(chunks)], n_threads)
        eye = np.asarray(image.centre, np.float64)
        shade = (buf.needed, self._pos, self._col, self._t12, self._diffuse, self._light_w, self._glint, eye, self._lights)
        self._in_parallel(_shade, n_p, (*shade, self._lobes, buf.rgb), n_threads)
        start = buf.tile_start
        start[0] = 0
        np.cumsum(counts.sum(axis=0), out=start[1:])
        cursors = start[:-1] + np.cumsum(counts, axis=0) - counts
        if start[-1] > buf.rec.shape[0]:
            buf.rec = np.zeros((int(start[-1] * 1.1) + 1024, 16), np.float32)
            buf.key = np.zeros(buf.rec.shape[0], np.float32)
        fill = (seg, buf.visible, buf.uvz, buf.rgb, buf.dir2, *box, _TILE, self._n_tx)
        self._run([(_fill_tiles, (lo, hi, *fill, cursors[c], buf.rec, buf.key)) for c, (lo, hi) in enumerate(chunks)], n_threads)

    def render(
        self, camera: Camera, image: Image, *, hair: bool = True, mesh: bool = True, threads: int | None = None
    ) -> ViewRender:
        """Render one view (linear, noise-free) with its hair mask, orientation map and depth.

        ``threads``: how many threads this view's kernels use (None: numba's setting); the result does not
        depend on it. Safe to call from several threads at once.
        """
        self._check_camera(camera)
        n_threads = self._threads(threads)
        buf = self._take_buffers()
        try:
            return self._render_into(camera, image, buf, n_threads, hair=hair, mesh=mesh)
        finally:
            self._give_buffers(buf)

    def _render_into(
        self, camera: Camera, image: Image, buf: _ViewBuffers, n_threads: int, *, hair: bool, mesh: bool
    ) -> ViewRender:
        backdrop = self._backdrop_for(camera, image, buf, n_threads)
        if mesh and self._mesh_vao is not None:
            assert self._gl_thread is not None  # made with the mesh's GL objects
            self._gl_thread.submit(self._mesh_pass, camera, image, buf).result()
            rgba, mz = buf.gl_rgba, buf.gl_z
        else:
            rgba, mz = self._no_rgba, self._no_z
        if hair and self._seg is not None:
            if rgba is buf.gl_rgba:
                _mesh_occluders(rgba, mz, buf.occluder)
            else:
                buf.occluder[:] = np.inf
            self._bin_hair(camera, image, buf, n_threads)
        else:
            buf.tile_start[:] = 0
        h, w = self.height, self.width
        linear = np.empty((h, w, 3), np.float32)
        maps = np.empty((4, h, w), np.float32)
        flags = np.empty((2, h, w), bool)
        args = (
            buf.rec,
            buf.key,
            buf.tile_start,
            self._n_tx,
            _TILE,
            0.5 * self.hair.line_width_px,
            float(self.hair.opacity),
            rgba,
            mz,
            backdrop,
            linear,
            maps,
            flags,
        )
        # tiles differ 1000-fold in work: deal them, costliest first, into a few chunks per thread that the
        # threads take as they come free
        order = np.argsort(-np.diff(buf.tile_start), kind="stable")
        n_chunks = 4 * n_threads if n_threads > 1 else 1
        calls = [(_render_tiles, (np.ascontiguousarray(order[k::n_chunks]), *args)) for k in range(min(n_chunks, order.size))]
        self._run(calls, n_threads)
        return ViewRender(linear, maps[0], maps[1], flags[0], maps[2], flags[1], maps[3])

    def render_plate(self, camera: Camera, image: Image, *, threads: int | None = None) -> np.ndarray:
        """``(H, W, 3)`` float32 linear RGB of the empty booth seen by this camera (no hair, no mesh pass).

        Reuses the backdrop of a :meth:`render` of the same camera when its buffers still hold it.
        """
        self._check_camera(camera)
        key = self._camera_key(camera, image)
        with self._lock:
            for buf in reversed(self._free):
                if buf.plate_key == key:
                    return buf.plate.copy()
        buf = self._take_buffers()
        try:
            return self._backdrop_for(camera, image, buf, self._threads(threads)).copy()
        finally:
            self._give_buffers(buf)

    # ------------------------------------------------------------------ buffers and threads
    def _take_buffers(self) -> _ViewBuffers:
        """A free set of per-view buffers (the one released last: it most likely holds the caller's backdrop)."""
        with self._lock:
            if self._free:
                return self._free.pop()
        n_s = 0 if self._seg is None else int(self._seg.size)
        return _ViewBuffers(self.height, self.width, self._n_tx * self._n_ty, self._n_points, n_s)

    def _give_buffers(self, buf: _ViewBuffers) -> None:
        with self._lock:
            self._free.append(buf)

    @staticmethod
    def _threads(threads: int | None) -> int:
        """Threads to use: ``threads``, or numba's setting (``NUMBA_NUM_THREADS``, :func:`numba.set_num_threads`)."""
        if threads is None:
            return max(1, numba.get_num_threads())
        if threads < 1:
            raise StudioError(f"threads must be >= 1, got {threads}")
        return int(threads)

    def _run(self, calls: Sequence[tuple[Callable, tuple]], n_threads: int) -> None:
        """Run nogil kernel calls on ``n_threads`` of the renderer's threads (in list order, as threads come free)."""
        if len(calls) == 1 or n_threads == 1:
            for fn, args in calls:
                fn(*args)
            return
        with self._lock:  # one pool per thread count, so that a concurrent caller's pool is never shut down
            pool = self._pools.get(n_threads)
            if pool is None:
                pool = self._pools[n_threads] = ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="hair-render")
        futures = [pool.submit(fn, *args) for fn, args in calls]
        for f in futures:
            f.result()

    def _in_parallel(self, kernel: Callable, n: int, args: tuple, n_threads: int) -> None:
        """``kernel(lo, hi, *args)`` over ``range(n)`` split into one contiguous chunk per thread."""
        edges = np.linspace(0, n, n_threads + 1).astype(np.int64)
        self._run([(kernel, (int(lo), int(hi), *args)) for lo, hi in itertools.pairwise(edges) if hi > lo], n_threads)

    def close(self) -> None:
        for pool in getattr(self, "_pools", {}).values():
            pool.shutdown()
        self._pools = {}
        gl = getattr(self, "_gl_thread", None)
        if gl is not None:
            if self.ctx is not None:
                gl.submit(self.ctx.release).result()
                self.ctx = None
            gl.shutdown()
            self._gl_thread = None
        self._free = []

    def __enter__(self) -> HairRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
