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
   cyclorama computed per pixel from the world ray direction, so the clean plate of
   :meth:`HairRenderer.render_plate` is exactly the background of every photo.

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

:func:`develop` turns a linear render into a photo (lens blur, vignetting, shot + read noise, sRGB, 8 bit) and
:func:`encode_jpeg` compresses it.

The kernels run serially (``nogil``) on the renderer's own threads, as many as numba's thread setting
(``NUMBA_NUM_THREADS`` / :func:`numba.set_num_threads`), rather than as numba parallel loops: they compile
three times faster and can be called from several threads at once.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np
from scipy import special

from hairfit.mesh import TriangleMesh
from hairfit.strands import StrandSet
from hwmocks.errors import StudioError
from recon.colmap_model import Camera, Image

__all__ = [
    "HairLook",
    "HairRenderer",
    "StudioLook",
    "ViewRender",
    "develop",
    "encode_jpeg",
    "gl_projection",
    "simplify_for_render",
]

log = logging.getLogger(__name__)

#: hair closer to the camera than this (mm) is not drawn (the GL near plane of the mesh)
NEAR_MM = 50.0
#: the hair is scan-converted in square tiles of this many pixels (its buffers stay in the core's cache)
_TILE = 64
#: ... in blocks of this many pixels for skipping hidden segments (see _raster_tile), refreshed this often
_BLOCK = 4
_KILL_EVERY = 1024
#: segments hidden behind the mesh are dropped before binning, tested against blocks of this many pixels
_OCC_BLOCK = 8
#: a pixel whose hair transmittance fell below this takes no more hair (it is opaque to 0.1 %)
_OPAQUE_T = 1e-3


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


@dataclass(frozen=True)
class StudioLook:
    """Booth appearance and sensor model. Colours are linear RGB in [0, 1]; directions point toward the lights.

    ``psf_sigma`` is the lens + demosaicing blur (Gaussian sigma, px). The strands are anti-aliased by the
    renderer, so it models optics only (it no longer has to hide stair steps).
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

    def __post_init__(self) -> None:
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
void main() {
    vec3 N = normalize(v_nrm);
    vec3 V = normalize(eye - v_pos);
    if (dot(N, V) < 0.0) N = -N;
    float cloth = 1.0 - smoothstep(clothes_y - 8.0, clothes_y + 8.0, v_pos.y);
    vec3 albedo = mix(mix(skin, scalp_col, clamp(v_scalp, 0.0, 1.0)), clothes, cloth);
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
        nd = math.hypot(du, dv)
        if nd > 1e-12:
            du /= nd
            dv /= nd
            dir2[i, 0] = du * du - dv * dv
            dir2[i, 1] = 2.0 * du * dv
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
    whether the half exponent is an integer. Points are gathered in blocks and the lobes evaluated in
    branch-free loops the compiler vectorizes.
    """
    n_l = lights.shape[0]
    blk = 256
    idx = np.empty(blk, np.int64)
    vx, vy, vz = np.empty(blk), np.empty(blk), np.empty(blk)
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
            white[j] = 0.0
            tinted[j] = 0.0
        for k in range(n_l):
            lx, ly, lz = lights[k, 0], lights[k, 1], lights[k, 2]
            for j in range(n):
                q = idx[j]
                hx, hy, hz = lx + vx[j], ly + vy[j], lz + vz[j]
                inv = 1.0 / max(hx * hx + hy * hy + hz * hz, 1e-12)
                th = t12[q, 0] * hx + t12[q, 1] * hy + t12[q, 2] * hz
                y1[j] = max(1.0 - th * th * inv, 0.0)
                th = t12[q, 3] * hx + t12[q, 4] * hy + t12[q, 5] * hz
                y2[j] = max(1.0 - th * th * inv, 0.0)
            _power_into(y1[:n], lobes[0, 0], lobes[0, 2] > 0.5, p1[:n])
            _power_into(y2[:n], lobes[1, 0], lobes[1, 2] > 0.5, p2[:n])
            for j in range(n):
                w = light_w[idx[j], k]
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


@numba.njit(cache=True, nogil=True)
def _backdrop(r0, r1, c2w, intr, eye, wall, floor_col, out):
    """Rows ``r0:r1`` of ``out`` ``(H, W, 3)`` float32: the booth seen through each pixel centre (ray from ``eye``, mm).

    A cylindrical wall of radius 1.8 m around the head in 12 panels with a ceiling light ring, the floor
    1.2 m below the head centre. ``c2w``: camera→world rotation; ``intr``: fx, fy, cx, cy (COLMAP pixels).
    """
    width = out.shape[1]
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    ex, ey, ez = eye[0], eye[1], eye[2]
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
                f = 1.0 - 0.35 * math.hypot(ex + sf * dx, ez + sf * dz) / 1800.0
                for k in range(3):
                    out[r, c, k] = floor_col[k] * f
            else:
                az = math.atan2(px, pz)
                h = min(max((py + 1200.0) / 3200.0, 0.0), 1.0)
                g = (0.72 + 0.45 * h) * (0.93 + 0.07 * pz / max(math.hypot(px, pz), 1e-9))  # cos(az)
                q = az / (2.0 * math.pi) * 12.0
                seam = abs(q - math.floor(q) - 0.5)  # 12 wall panels
                g *= 1.0 - 0.35 * _smoothstep(0.488, 0.497, seam)
                if py > 1400.0:  # ceiling light ring
                    g *= 1.15
                for k in range(3):
                    out[r, c, k] = wall[k] * g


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


def _vertex_normals(mesh: TriangleMesh) -> np.ndarray:
    v = mesh.vertices.astype(np.float64)
    f = mesh.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # area-weighted
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)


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


def _volume_occlusion(points: np.ndarray, centre: np.ndarray, *, bins: tuple[int, int] = (48, 96)) -> np.ndarray:
    """``(P,)`` float32 in [0.25, 1]: 0.25 deep inside the hair volume, 1 on its outer surface.

    Per direction bin from ``centre`` (``bins`` = elevation x azimuth), a point's depth is its radius between
    the bin's innermost and outermost hair point (mm; bins thinner than 8 mm count as surface).
    """
    out = np.ones(points.shape[0], np.float32)
    if points.shape[0]:
        _volume_occlusion_kernel(np.ascontiguousarray(points, np.float32), np.asarray(centre, np.float64), bins[0], bins[1], out)
    return out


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

    The strands are prepared once (tangents, colours, occlusion, segment list) and every view reuses them and
    the per-view buffers, so a renderer draws one view at a time (not thread-safe). ``n_hair_segments`` is the
    number of line segments drawn per view. Use as a context manager or call :meth:`close` to release the
    GL context.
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
        self.ctx = None
        self.samples = 0
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0
        h, w = self.height, self.width
        lights = np.array([light for light in studio.lights[:4]], dtype=np.float64).reshape(-1, 4)
        lights[:, :3] /= np.linalg.norm(lights[:, :3], axis=1, keepdims=True)
        self._lights = np.ascontiguousarray(lights)
        self._n_tx, self._n_ty = -(-w // _TILE), -(-h // _TILE)
        self._tile_start = np.zeros(self._n_tx * self._n_ty + 1, np.int64)
        self._rec = np.zeros((0, 16), np.float32)  # per-tile segment records, grown as needed
        self._key = np.zeros(0, np.float32)
        self._gl_rgba = np.zeros((h, w, 4), np.float32)  # mesh pass read-back (GL rows: bottom first)
        self._gl_z = np.zeros((h, w), np.float32)
        self._no_rgba = np.zeros((h, w, 4), np.float32)
        self._no_z = np.zeros((h, w), np.float32)
        self._occluder = np.full((-(-h // _OCC_BLOCK), -(-w // _OCC_BLOCK)), np.inf, np.float32)
        self._plate = np.zeros((h, w, 3), np.float32)
        self._plate_key: tuple | None = None
        self.n_hair_segments = 0
        self._seg = None
        if strands is not None and simplify_mm is not None:
            strands = simplify_for_render(strands, tolerance_mm=simplify_mm)
        if strands is not None and strands.n_points > 1:
            self._prepare_hair(strands, seed)
        self._mesh_vao = None
        if mesh is not None and mesh.faces.size:
            self._init_gl(mesh, samples)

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
        self._in_parallel(_hair_static, n_p, args)
        # segment k joins points seg[k] and seg[k] + 1 of the same strand
        joins = np.ones(n_p - 1, dtype=bool)
        joins[strands.offsets[1:-1] - 1] = False
        self._seg = np.flatnonzero(joins).astype(np.int64)
        self.n_hair_segments = int(self._seg.size)
        self._uvz = np.zeros((n_p, 3), f4)
        self._rgb = np.zeros((n_p, 3), f4)
        self._dir2 = np.zeros((n_p, 2), f4)
        self._visible = np.zeros(self._seg.size, np.uint8)
        self._needed = np.zeros(n_p, np.uint8)

        def lobe(exponent: float, strength: float) -> list[float]:
            half = exponent / 2.0  # x**e = (1 - (T.H)²)**(e/2)
            return [half, strength, float(half == round(half) and half <= 4096)]

        self._lobes = np.array(
            [lobe(hl.primary_exponent, hl.primary_strength), lobe(hl.secondary_exponent, hl.secondary_strength)], np.float64
        )

    def _init_gl(self, mesh: TriangleMesh, samples: int) -> None:
        import moderngl

        self._mgl = moderngl
        try:
            self.ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as exc:
            raise StudioError(f"cannot create a headless OpenGL (EGL) context: {exc}") from exc
        ctx = self.ctx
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
        prog = self._mesh_prog = ctx.program(vertex_shader=_MESH_VS, fragment_shader=_MESH_FS)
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
        prog["lights"].write(lights.tobytes())
        prog["n_lights"].value = len(self._lights)
        prog["ambient"].value = st.ambient
        prog["skin"].value = st.skin
        prog["clothes"].value = st.clothes
        prog["scalp_col"].value = tuple(0.5 * np.asarray(hl.colour) + 0.5 * np.asarray(st.skin) * 0.4)
        prog["clothes_y"].value = st.clothes_below_y

    # ------------------------------------------------------------------ rendering
    def _check_camera(self, camera: Camera) -> None:
        if (camera.width, camera.height) != (self.width, self.height):
            raise StudioError(
                f"camera {camera.camera_id} is {camera.width}x{camera.height}, renderer is {self.width}x{self.height}"
            )
        _require_pinhole(camera)

    def _mesh_pass(self, camera: Camera, image: Image) -> None:
        """Draw the mesh into the GL buffers and read them back into ``_gl_rgba`` / ``_gl_z``."""
        mgl, ctx, prog = self._mgl, self.ctx, self._mesh_prog
        w2c = image.world_to_camera
        prog["mvp"].write((gl_projection(camera) @ w2c).T.astype("f4").tobytes())
        prog["w2c"].write(w2c.T.astype("f4").tobytes())
        prog["eye"].value = tuple(float(x) for x in image.centre)
        self._fbo.use()
        ctx.viewport = (0, 0, self.width, self.height)
        self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.disable(mgl.CULL_FACE | mgl.BLEND)
        ctx.enable(mgl.DEPTH_TEST)
        ctx.depth_func = "<="
        self._mesh_vao.render(mgl.TRIANGLES)
        if self.samples:
            ctx.copy_framebuffer(self._resolved, self._fbo)
        self._resolved.read_into(self._gl_rgba, components=4, attachment=0, dtype="f4")
        self._resolved.read_into(self._gl_z, components=1, attachment=1, dtype="f4")

    def _backdrop_for(self, camera: Camera, image: Image) -> np.ndarray:
        """The booth behind this camera (cached for the last camera: a photo and its plate share it)."""
        key = (camera.width, camera.height, camera.params.tobytes(), image.qvec.tobytes(), image.tvec.tobytes())
        if key != self._plate_key:
            fx, fy = camera.focal
            cx, cy = camera.principal_point
            args = (
                np.ascontiguousarray(image.rotation.T),
                np.array([fx, fy, cx, cy], np.float64),
                np.asarray(image.centre, np.float64),
                np.asarray(self.studio.backdrop, np.float64),
                np.asarray(self.studio.floor, np.float64),
                self._plate,
            )
            self._in_parallel(_backdrop, self.height, args)
            self._plate_key = key
        return self._plate

    def _bin_hair(self, camera: Camera, image: Image, occluder: np.ndarray) -> None:
        """Project the hair for this camera, drop the hidden segments, colour the points of the others and bin
        those into tiles (``_rec``/``_key``/``_tile_start``)."""
        fx, fy = camera.focal
        cx, cy = camera.principal_point
        rot = np.ascontiguousarray(image.rotation, dtype=np.float64)
        intr = np.array([fx, fy, cx, cy], np.float64)
        n_p, n_s = self._pos.shape[0], self._seg.size
        tvec = np.asarray(image.tvec, np.float64)
        self._in_parallel(_project, n_p, (self._pos, self._tan, rot, tvec, intr, self._uvz, self._dir2))
        box = (self.width, self.height, 0.5 * self.hair.line_width_px + 0.5, NEAR_MM)
        # per chunk of segments (one per thread) and tile: how many records, then where each chunk writes its
        # own, so that every tile holds its records in segment order, however many threads there are
        edges = np.linspace(0, n_s, self._threads() + 1).astype(np.int64)
        chunks = list(itertools.pairwise(int(e) for e in edges))
        counts = np.zeros((len(chunks), self._tile_start.size - 1), np.int64)
        self._needed[:] = 0
        cull = (self._seg, self._uvz, *box, occluder, _TILE, self._n_tx, self._visible, self._needed)
        self._run([(_cull_and_count, (lo, hi, *cull, counts[c])) for c, (lo, hi) in enumerate(chunks)])
        eye = np.asarray(image.centre, np.float64)
        shade = (self._needed, self._pos, self._col, self._t12, self._diffuse, self._light_w, self._glint, eye, self._lights)
        self._in_parallel(_shade, n_p, (*shade, self._lobes, self._rgb))
        start = self._tile_start
        start[0] = 0
        np.cumsum(counts.sum(axis=0), out=start[1:])
        cursors = start[:-1] + np.cumsum(counts, axis=0) - counts
        if start[-1] > self._rec.shape[0]:
            self._rec = np.zeros((int(start[-1] * 1.1) + 1024, 16), np.float32)
            self._key = np.zeros(self._rec.shape[0], np.float32)
        fill = (self._seg, self._visible, self._uvz, self._rgb, self._dir2, *box, _TILE, self._n_tx)
        self._run([(_fill_tiles, (lo, hi, *fill, cursors[c], self._rec, self._key)) for c, (lo, hi) in enumerate(chunks)])

    def render(self, camera: Camera, image: Image, *, hair: bool = True, mesh: bool = True) -> ViewRender:
        """Render one view (linear, noise-free) with its hair mask, orientation map and depth."""
        self._check_camera(camera)
        backdrop = self._backdrop_for(camera, image)
        if mesh and self._mesh_vao is not None:
            self._mesh_pass(camera, image)
            rgba, mz = self._gl_rgba, self._gl_z
        else:
            rgba, mz = self._no_rgba, self._no_z
        if hair and self._seg is not None:
            occluder = self._occluder
            if rgba is self._gl_rgba:
                _mesh_occluders(rgba, mz, occluder)
            else:
                occluder[:] = np.inf
            self._bin_hair(camera, image, occluder)
        else:
            self._tile_start[:] = 0
        h, w = self.height, self.width
        linear = np.empty((h, w, 3), np.float32)
        maps = np.empty((4, h, w), np.float32)
        flags = np.empty((2, h, w), bool)
        args = (
            self._rec,
            self._key,
            self._tile_start,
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
        order = np.argsort(-np.diff(self._tile_start), kind="stable")
        n_chunks = 4 * self._threads()
        self._run([(_render_tiles, (np.ascontiguousarray(order[k::n_chunks]), *args)) for k in range(min(n_chunks, order.size))])
        return ViewRender(linear, maps[0], maps[1], flags[0], maps[2], flags[1], maps[3])

    # ------------------------------------------------------------------ threads
    @staticmethod
    def _threads() -> int:
        """Threads to use: numba's setting (``NUMBA_NUM_THREADS``, :func:`numba.set_num_threads`)."""
        return max(1, numba.get_num_threads())

    def _run(self, calls: list[tuple[Callable, tuple]]) -> None:
        """Run nogil kernel calls on the renderer's threads (in order of the list, as threads come free)."""
        n = self._threads()
        if len(calls) == 1 or n == 1:
            for fn, args in calls:
                fn(*args)
            return
        if self._pool is None or self._pool_size != n:
            if self._pool is not None:
                self._pool.shutdown()
            self._pool, self._pool_size = ThreadPoolExecutor(max_workers=n, thread_name_prefix="hair-render"), n
        futures = [self._pool.submit(fn, *args) for fn, args in calls]
        for f in futures:
            f.result()

    def _in_parallel(self, kernel: Callable, n: int, args: tuple) -> None:
        """``kernel(lo, hi, *args)`` over ``range(n)`` split into one contiguous chunk per thread."""
        edges = np.linspace(0, n, self._threads() + 1).astype(np.int64)
        self._run([(kernel, (int(lo), int(hi), *args)) for lo, hi in itertools.pairwise(edges) if hi > lo])

    def render_plate(self, camera: Camera, image: Image) -> np.ndarray:
        """``(H, W, 3)`` float32 linear RGB of the empty booth seen by this camera."""
        self._check_camera(camera)
        return self._backdrop_for(camera, image).copy()

    def close(self) -> None:
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown()
            self._pool = None
        if getattr(self, "ctx", None) is not None:
            self.ctx.release()
            self.ctx = None

    def __enter__(self) -> HairRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------- the camera
_SRGB_LUT_SIZE = 4096


def _srgb_lut() -> np.ndarray:
    x = np.linspace(0.0, 1.0, _SRGB_LUT_SIZE)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)


_LUT = _srgb_lut()
#: the standard normal distribution in 65536 equally likely levels (its quantiles at the level centres, float32):
#: 16 random bits per sample index it, ten times cheaper than drawing normals (tails cut at 4.3 sigma)
_NORMAL_LEVELS = special.ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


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


def develop(linear: np.ndarray, *, rng: np.random.Generator, studio: StudioLook = StudioLook()) -> np.ndarray:
    """Linear RGB ``(H, W, 3)`` → ``(H, W, 3)`` uint8 sRGB photo: lens blur, exposure, vignetting, shot + read noise.

    Deterministic in ``rng`` (it draws ``H x W x 3`` 16-bit numbers: the levels of the normal noise samples).
    """
    import cv2

    x = np.ascontiguousarray(linear, dtype=np.float32)
    if x.ndim != 3 or x.shape[2] != 3:
        raise StudioError(f"develop needs an (H, W, 3) linear image, got shape {x.shape}")
    if studio.psf_sigma > 0:
        x = cv2.GaussianBlur(x, (0, 0), studio.psf_sigma)
    noise = rng.integers(0, 65536, size=x.shape, dtype=np.uint16)
    out = np.empty(x.shape, np.uint8)
    _expose(x, noise, _NORMAL_LEVELS, studio.exposure, studio.vignetting, studio.shot_noise, studio.read_noise**2, _LUT, out)
    return out


def encode_jpeg(rgb: np.ndarray, *, quality: int = 92) -> bytes:
    """``(H, W, 3)`` uint8 RGB → JPEG bytes (OpenCV)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise StudioError("JPEG encoding failed")
    return buf.tobytes()
