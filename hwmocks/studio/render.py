"""A real rasterizer for the synthetic studio: strands, head/body mesh and booth backdrop through OpenGL.

OpenGL 3.3 core via ``moderngl`` on a headless EGL context (Mesa llvmpipe on machines without a GPU).
All strands are uploaded once into one vertex buffer (position, tangent, per-strand random value, root→tip
parameter, ambient occlusion) with a strip index buffer (GL_LINE_STRIP + primitive restart, one pixel wide),
the mesh into another; each view is then one draw of mesh → hair → backdrop (depth-tested) into two colour attachments:

* ``beauty`` (RGBA16F): linear RGB; alpha = geometry (mesh or hair) coverage.
* ``aux`` (RGBA32F): ``(cos 2θ, sin 2θ, 1, z)`` for hair, ``(0, 0, 0, z)`` for the mesh, zeros for the
  backdrop, with ``θ`` the image-plane angle of the projected strand tangent and ``z`` the camera depth (mm).

By default (``samples=0``) every pixel is sampled once at its centre (llvmpipe is 2–5x slower with MSAA); the
strand edges are then softened by :func:`develop`'s lens blur, and the maps are exact point samples. With
``samples=4`` the MSAA resolve averages each pixel's samples: ``aux.z`` becomes the hair coverage, ``aux.xy / z``
the coverage-weighted doubled-angle orientation, and ``aux.w / beauty.a`` the mean depth of the geometry.
Hair is shaded per vertex (segments are a few pixels long), so fragments only interpolate and store.

Shading: hair uses Kajiya–Kay diffuse plus two shifted specular lobes (a white primary lobe shifted toward
the tip, a hair-coloured secondary lobe shifted toward the root, as in Marschner's R and TRT), a per-strand
colour jitter, a root-darkening term and a volumetric ambient-occlusion proxy (how deep a point lies inside
the hair volume along its direction from the head centre). The mesh is Lambert-lit skin above
``clothes_below_y`` and cloth below (the scalp, when the mesh carries a ``"scalp"`` label, is tinted toward
the hair colour). The backdrop is a booth cyclorama computed per pixel from the world ray direction, so the
clean plate (:meth:`HairRenderer.render_plate`) is exactly the background of every photo.

Projection: the GL projection is built from the COLMAP intrinsics and extrinsics so that a world point lands
where :meth:`recon.colmap_model.Image.project` puts it. GL window coordinates put pixel centres at
``i + 0.5`` — COLMAP's convention — so NDC ``x = 2u/W - 1`` and ``y = 1 - 2v/H`` (rows are read back top
first). Only undistorted (``SIMPLE_PINHOLE``/``PINHOLE``) cameras can be rendered exactly.

:func:`develop` turns a linear render into a photo (lens blur, vignetting, shot + read noise, sRGB, 8 bit) and
:func:`encode_jpeg` compresses it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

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


@dataclass(frozen=True)
class HairLook:
    """Hair appearance. Colours are linear RGB in [0, 1]."""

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


@dataclass(frozen=True)
class StudioLook:
    """Booth appearance and sensor model. Colours are linear RGB in [0, 1]; directions point toward the lights."""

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
    psf_sigma: float = 0.55  # lens + demosaicing blur, Gaussian sigma in pixels (0: none)
    jpeg_quality: int = 92


@dataclass
class ViewRender:
    """One view's linear render and its ground truth, rows top first (row ``r`` ↔ ``v = r + 0.5``).

    Attributes:
        linear: ``(H, W, 3)`` float32 linear RGB (before exposure, noise and gamma).
        coverage: ``(H, W)`` float32 fraction of the pixel covered by mesh or hair.
        hair_coverage: ``(H, W)`` float32 fraction covered by visible hair.
        mask: ``(H, W)`` bool hair mask (``hair_coverage >= 0.5``).
        angle: ``(H, W)`` float32 orientation θ ∈ [0, π) (from +u toward +v), 0 where not ``valid``.
        valid: ``(H, W)`` bool, hair pixels with a well-defined orientation.
        depth: ``(H, W)`` float32 camera depth (mm) of the visible geometry, 0 on the backdrop.
    """

    linear: np.ndarray
    coverage: np.ndarray
    hair_coverage: np.ndarray
    mask: np.ndarray
    angle: np.ndarray
    valid: np.ndarray
    depth: np.ndarray


def gl_projection(camera: Camera, *, near: float = 50.0, far: float = 10000.0) -> np.ndarray:
    """``(4, 4)`` float64 OpenGL projection from COLMAP intrinsics (camera frame x right, y down, z forward).

    Maps camera point ``(X, Y, Z)`` to clip space with ``w = Z``, ``x_ndc = 2u/W - 1``, ``y_ndc = 1 - 2v/H``
    (``u = fx X/Z + cx``, ``v = fy Y/Z + cy``, COLMAP pixels), ``z_ndc`` = -1 at ``near``, +1 at ``far`` (mm).
    """
    if camera.has_distortion:
        raise StudioError(f"camera {camera.camera_id} ({camera.model}) has lens distortion; the renderer needs a pinhole camera")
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


_HAIR_VS = """
#version 330
uniform mat4 mvp;
uniform mat4 w2c;
uniform vec2 focal;
uniform vec3 eye;
uniform vec3 head_centre;
uniform vec4 lights[4];
uniform int n_lights;
uniform float ambient;
uniform vec4 spec1;   // shift, exponent, strength, unused
uniform vec4 spec2;
uniform float root_dark;
uniform float occl;
in vec3 in_pos;
in vec3 in_tan;
in vec3 in_col;
in vec3 in_attr;   // (strand random, root->tip parameter, ambient occlusion)
out vec3 v_rgb;
out vec2 v_dir2;
out float v_z;
float kk_spec(vec3 t, vec3 h, float e) {
    float th = dot(t, h);
    return pow(sqrt(max(1.0 - th * th, 0.0)), e);
}
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    vec3 pc = (w2c * vec4(in_pos, 1.0)).xyz;
    vec3 tc = mat3(w2c) * in_tan;
    float du = focal.x * (tc.x * pc.z - pc.x * tc.z);
    float dv = focal.y * (tc.y * pc.z - pc.y * tc.z);
    float n = max(length(vec2(du, dv)), 1e-12);
    vec2 d = vec2(du, dv) / n;
    v_dir2 = vec2(d.x * d.x - d.y * d.y, 2.0 * d.x * d.y);  // (cos 2θ, sin 2θ)
    v_z = pc.z;
    // Kajiya-Kay diffuse + two shifted specular lobes, shaded per vertex (segments are a few pixels long)
    vec3 T = length(in_tan) > 0.5 ? normalize(in_tan) : vec3(0.0, -1.0, 0.0);
    vec3 V = normalize(eye - in_pos);
    vec3 N = in_pos - head_centre;
    N = N - dot(N, T) * T;
    N = length(N) > 1e-6 ? normalize(N) : V;
    vec3 T1 = normalize(T + spec1.x * N);
    vec3 T2 = normalize(T + spec2.x * N);
    vec3 base = in_col;
    float ao = mix(1.0, in_attr.z, occl) * mix(1.0 - root_dark, 1.0, smoothstep(0.0, 0.35, in_attr.y));
    vec3 c = base * ambient * ao;
    float glint = 0.6 + 0.8 * fract(sin(in_attr.x * 91.7 + in_attr.y * 37.0) * 4375.5);
    for (int i = 0; i < n_lights; ++i) {
        vec3 L = lights[i].xyz;
        float tl = dot(T, L);
        float diff = sqrt(max(1.0 - tl * tl, 0.0));
        float facing = clamp(0.5 + 0.5 * dot(N, L), 0.0, 1.0);
        vec3 H = normalize(L + V);
        float s1 = spec1.z * kk_spec(T1, H, spec1.y);
        float s2 = spec2.z * kk_spec(T2, H, spec2.y) * glint;
        c += lights[i].w * facing * ao * (base * diff + vec3(s1) + base * s2);
    }
    v_rgb = c;
}
"""

_HAIR_FS = """
#version 330
in vec3 v_rgb;
in vec2 v_dir2;
in float v_z;
layout(location = 0) out vec4 out_beauty;
layout(location = 1) out vec4 out_aux;
void main() {
    out_beauty = vec4(v_rgb, 1.0);
    out_aux = vec4(v_dir2, 1.0, v_z);
}
"""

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
layout(location = 0) out vec4 out_beauty;
layout(location = 1) out vec4 out_aux;
void main() {
    vec3 N = normalize(v_nrm);
    vec3 V = normalize(eye - v_pos);
    if (dot(N, V) < 0.0) N = -N;
    float cloth = 1.0 - smoothstep(clothes_y - 8.0, clothes_y + 8.0, v_pos.y);
    vec3 albedo = mix(mix(skin, scalp_col, clamp(v_scalp, 0.0, 1.0)), clothes, cloth);
    vec3 c = albedo * ambient;
    for (int i = 0; i < n_lights; ++i) {
        vec3 L = normalize(lights[i].xyz);
        float wrap = clamp((dot(N, L) + 0.25) / 1.25, 0.0, 1.0);
        vec3 H = normalize(L + V);
        float spec = (1.0 - cloth) * 0.04 * pow(max(dot(N, H), 0.0), 24.0);
        c += lights[i].w * (albedo * wrap + vec3(spec));
    }
    out_beauty = vec4(c, 1.0);
    out_aux = vec4(0.0, 0.0, 0.0, v_z);
}
"""

_BACK_VS = """
#version 330
in vec2 in_xy;
void main() { gl_Position = vec4(in_xy, 0.999999, 1.0); }
"""

_BACK_FS = """
#version 330
uniform mat3 c2w;        // camera -> world rotation
uniform vec4 intr;       // fx, fy, cx, cy
uniform float height;
uniform vec3 eye;
uniform vec3 wall;
uniform vec3 floor_col;
layout(location = 0) out vec4 out_beauty;
layout(location = 1) out vec4 out_aux;
const float PI = 3.14159265;
void main() {
    float u = gl_FragCoord.x;
    float v = height - gl_FragCoord.y;
    vec3 d = normalize(c2w * vec3((u - intr.z) / intr.x, (v - intr.w) / intr.y, 1.0));
    // a cylindrical booth wall of radius 1.8 m around the head, floor 1.2 m below the head centre
    float a = d.x * d.x + d.z * d.z;
    float b = eye.x * d.x + eye.z * d.z;
    float cc = eye.x * eye.x + eye.z * eye.z - 1800.0 * 1800.0;
    float s = (-b + sqrt(max(b * b - a * cc, 0.0))) / max(a, 1e-6);
    vec3 p = eye + s * d;
    vec3 col;
    if (p.y < -1200.0 && d.y < 0.0) {
        float sf = (-1200.0 - eye.y) / d.y;
        vec3 q = eye + sf * d;
        float r = length(q.xz) / 1800.0;
        col = floor_col * (1.0 - 0.35 * r);
    } else {
        float az = atan(p.x, p.z);
        float h = clamp((p.y + 1200.0) / 3200.0, 0.0, 1.0);
        col = wall * (0.72 + 0.45 * h) * (0.93 + 0.07 * cos(az));
        float seam = abs(fract(az / (2.0 * PI) * 12.0) - 0.5);   // 12 wall panels
        col *= 1.0 - 0.35 * smoothstep(0.488, 0.497, seam);
        if (p.y > 1400.0) col *= 1.15;                       // ceiling light ring
    }
    out_beauty = vec4(col, 0.0);
    out_aux = vec4(0.0);
}
"""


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


def _volume_occlusion(points: np.ndarray, centre: np.ndarray, *, bins: tuple[int, int] = (48, 96)) -> np.ndarray:
    """``(P,)`` float32 in [0, 1]: 0 deep inside the hair volume, 1 on its outer surface (per direction bin)."""
    d = points.astype(np.float64) - centre
    r = np.linalg.norm(d, axis=1)
    if r.size == 0:
        return np.ones(0, np.float32)
    el = np.arccos(np.clip(d[:, 1] / np.maximum(r, 1e-9), -1, 1))
    az = np.arctan2(d[:, 0], d[:, 2])
    bi = np.minimum((el / np.pi * bins[0]).astype(np.int64), bins[0] - 1)
    bj = np.minimum(((az + np.pi) / (2 * np.pi) * bins[1]).astype(np.int64), bins[1] - 1)
    b = bi * bins[1] + bj
    rmax = np.full(bins[0] * bins[1], -np.inf)
    rmin = np.full(bins[0] * bins[1], np.inf)
    np.maximum.at(rmax, b, r)
    np.minimum.at(rmin, b, r)
    t = (r - rmin[b]) / np.maximum(rmax[b] - rmin[b], 8.0)
    t = np.clip(t, 0.0, 1.0)
    return (0.25 + 0.75 * t * t * (3 - 2 * t)).astype(np.float32)


class HairRenderer:
    """Renders one scene (strands + mesh) from many COLMAP cameras of the same image size.

    Args:
        strands: the hair (mm, world frame); per-point ``color`` is used when present.
        mesh: head/body mesh (mm) that occludes hair, or None.
        width, height: image size in pixels (every rendered camera must have it).
        hair, studio: appearance.
        samples: MSAA samples (clamped to the context's maximum). 0 (the default) rasterizes at one sample
            per pixel — 2-5x faster on llvmpipe; :func:`develop`'s lens blur then smooths the strand edges, and
            the mask / orientation / depth maps are point-sampled at pixel centres.
        seed: seeds the per-strand colour jitter.
        head_centre: ``(3,)`` mm, the centre used for hair normals and the occlusion proxy.
        simplify_mm: drop strand points that :func:`simplify_for_render` finds redundant at this tolerance
            (mm; None keeps every point). Fewer segments render faster; the deviation is sub-pixel.

    Use as a context manager or call :meth:`close` to release the GL context.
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
        import moderngl

        self._mgl = moderngl
        self.width, self.height = int(width), int(height)
        self.hair, self.studio = hair, studio
        self.head_centre = np.asarray(head_centre, dtype=np.float64)
        try:
            self.ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as exc:
            raise StudioError(f"cannot create a headless OpenGL (EGL) context: {exc}") from exc
        self.samples = int(min(samples, self.ctx.max_samples))
        ctx = self.ctx
        log.debug("GL renderer %s, %d samples", ctx.info.get("GL_RENDERER"), self.samples)
        size = (self.width, self.height)
        self._fbo = ctx.framebuffer(
            [
                ctx.renderbuffer(size, 4, samples=self.samples, dtype="f2"),
                ctx.renderbuffer(size, 4, samples=self.samples, dtype="f4"),
            ],
            ctx.depth_renderbuffer(size, samples=self.samples),
        )
        self._resolved = (
            ctx.framebuffer([ctx.renderbuffer(size, 4, dtype="f2"), ctx.renderbuffer(size, 4, dtype="f4")])
            if self.samples
            else self._fbo
        )
        self._hair_prog = ctx.program(vertex_shader=_HAIR_VS, fragment_shader=_HAIR_FS)
        self._mesh_prog = ctx.program(vertex_shader=_MESH_VS, fragment_shader=_MESH_FS)
        self._back_prog = ctx.program(vertex_shader=_BACK_VS, fragment_shader=_BACK_FS)
        tri = np.array([[-1, -1], [3, -1], [-1, 3]], dtype="f4")
        self._back_vao = ctx.vertex_array(self._back_prog, [(ctx.buffer(tri.tobytes()), "2f", "in_xy")])
        if strands is not None and simplify_mm is not None:
            strands = simplify_for_render(strands, tolerance_mm=simplify_mm)
        self.n_hair_segments = 0
        self._hair_vao = self._upload_hair(strands, seed) if strands is not None and strands.n_points > 1 else None
        self._mesh_vao = self._upload_mesh(mesh) if mesh is not None and mesh.faces.size else None
        self._set_static_uniforms()

    # ------------------------------------------------------------------ setup
    def _upload_hair(self, strands: StrandSet, seed: int):
        rng = np.random.default_rng([seed, 0x4A1E])
        n_p = strands.n_points
        tan = strands.tangents()
        rand = rng.random(strands.n_strands).astype(np.float32)
        lengths = strands.lengths()
        with np.errstate(invalid="ignore", divide="ignore"):
            u = strands.arclength() / np.repeat(np.where(lengths > 0, lengths, 1.0), strands.counts)
        if strands.color is not None:
            col = strands.color.astype(np.float32)
        else:
            col = np.broadcast_to(np.asarray(self.hair.colour, np.float32), (n_p, 3))
        jitter = 1.0 + self.hair.colour_jitter * (rand - 0.5) * 2.0
        col = col * np.repeat(jitter, strands.counts)[:, None]
        occ = _volume_occlusion(strands.points, self.head_centre)
        attr = np.stack([np.repeat(rand, strands.counts), u.astype(np.float32), occ], axis=1)
        data = np.ascontiguousarray(np.hstack([strands.points, tan, col, attr]), dtype="f4")
        # one GL_LINE_STRIP per strand, separated by the primitive-restart index (moderngl enables
        # GL_PRIMITIVE_RESTART_FIXED_INDEX: 0xFFFFFFFF for 4-byte indices); each vertex is shaded once
        n_s = strands.n_strands
        idx = np.full(n_p + n_s, 0xFFFFFFFF, dtype=np.uint32)
        idx[np.arange(n_p) + np.repeat(np.arange(n_s), strands.counts)] = np.arange(n_p, dtype=np.uint32)
        self.n_hair_segments = int(n_p - n_s)

        ctx = self.ctx
        self._hair_vbo = ctx.buffer(data.tobytes())
        self._hair_ibo = ctx.buffer(idx.tobytes())
        return ctx.vertex_array(
            self._hair_prog,
            [(self._hair_vbo, "3f 3f 3f 3f", "in_pos", "in_tan", "in_col", "in_attr")],
            index_buffer=self._hair_ibo,
            index_element_size=4,
        )

    def _upload_mesh(self, mesh: TriangleMesh):
        nrm = _vertex_normals(mesh)
        scalp = mesh.vertex_labels.get("scalp")
        scalp = np.zeros(mesh.vertices.shape[0], np.float32) if scalp is None else np.asarray(scalp, np.float32)
        data = np.ascontiguousarray(np.hstack([mesh.vertices, nrm, scalp[:, None]]), dtype="f4")
        ctx = self.ctx
        self._mesh_vbo = ctx.buffer(data.tobytes())
        self._mesh_ibo = ctx.buffer(mesh.faces.astype(np.uint32).tobytes())
        return ctx.vertex_array(
            self._mesh_prog,
            [(self._mesh_vbo, "3f 3f 1f", "in_pos", "in_nrm", "in_scalp")],
            index_buffer=self._mesh_ibo,
            index_element_size=4,
        )

    def _set_static_uniforms(self) -> None:
        st, hl = self.studio, self.hair
        lights = np.zeros((4, 4), np.float32)
        for i, (x, y, z, w) in enumerate(st.lights[:4]):
            d = np.array([x, y, z], float)
            lights[i, :3] = d / np.linalg.norm(d)
            lights[i, 3] = w
        for prog in (self._hair_prog, self._mesh_prog):
            prog["lights"].write(lights.tobytes())
            prog["n_lights"].value = min(len(st.lights), 4)
            prog["ambient"].value = st.ambient
        hp = self._hair_prog
        hp["head_centre"].value = tuple(self.head_centre)
        hp["spec1"].value = (hl.primary_shift, hl.primary_exponent, hl.primary_strength, 0.0)
        hp["spec2"].value = (hl.secondary_shift, hl.secondary_exponent, hl.secondary_strength, 0.0)
        hp["root_dark"].value = hl.root_darkening
        hp["occl"].value = hl.occlusion
        mp = self._mesh_prog
        mp["skin"].value = st.skin
        mp["clothes"].value = st.clothes
        mp["scalp_col"].value = tuple(0.5 * np.asarray(hl.colour) + 0.5 * np.asarray(st.skin) * 0.4)
        mp["clothes_y"].value = st.clothes_below_y
        bp = self._back_prog
        bp["height"].value = float(self.height)
        bp["wall"].value = st.backdrop
        bp["floor_col"].value = st.floor

    # ------------------------------------------------------------------ rendering
    def _set_view(self, camera: Camera, image: Image) -> None:
        if (camera.width, camera.height) != (self.width, self.height):
            raise StudioError(
                f"camera {camera.camera_id} is {camera.width}x{camera.height}, renderer is {self.width}x{self.height}"
            )
        w2c = image.world_to_camera
        mvp = gl_projection(camera) @ w2c
        eye = tuple(float(x) for x in image.centre)
        fx, fy = camera.focal
        cx, cy = camera.principal_point
        for prog in (self._hair_prog, self._mesh_prog):
            prog["mvp"].write(mvp.T.astype("f4").tobytes())
            prog["w2c"].write(w2c.T.astype("f4").tobytes())
            prog["eye"].value = eye
        self._hair_prog["focal"].value = (fx, fy)
        bp = self._back_prog
        bp["c2w"].write(image.rotation.astype("f4").tobytes())  # column-major upload of R.T = R^-1
        bp["intr"].value = (fx, fy, cx, cy)
        bp["eye"].value = eye

    def _draw(self, *, hair: bool, mesh: bool) -> None:
        mgl = self._mgl
        ctx = self.ctx
        self._fbo.use()
        ctx.viewport = (0, 0, self.width, self.height)
        self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.disable(mgl.CULL_FACE | mgl.BLEND)
        ctx.enable(mgl.DEPTH_TEST)
        ctx.depth_func = "<="
        if mesh and self._mesh_vao is not None:
            self._mesh_vao.render(mgl.TRIANGLES)
        if hair and self._hair_vao is not None:
            self._hair_vao.render(mgl.LINE_STRIP)
        self._back_vao.render(mgl.TRIANGLES)
        if self.samples:
            ctx.copy_framebuffer(self._resolved, self._fbo)

    def _read(self, attachment: int, dtype: str) -> np.ndarray:
        raw = self._resolved.read(components=4, attachment=attachment, dtype=dtype)
        arr = np.frombuffer(raw, dtype=np.float16 if dtype == "f2" else np.float32).reshape(self.height, self.width, 4)
        return arr[::-1]  # GL rows are bottom first

    def render(self, camera: Camera, image: Image, *, hair: bool = True, mesh: bool = True) -> ViewRender:
        """Render one view (linear, noise-free) with its hair mask, orientation map and depth."""
        self._set_view(camera, image)
        self._draw(hair=hair, mesh=mesh)
        beauty = self._read(0, "f2")
        aux = self._read(1, "f4")
        linear = beauty[..., :3].astype(np.float32)
        coverage = np.clip(beauty[..., 3].astype(np.float32), 0.0, 1.0)
        hcov = np.clip(aux[..., 2], 0.0, 1.0)
        mask = hcov >= 0.5
        # orientation only where there is hair: θ = atan2(sin 2θ, cos 2θ) / 2 mod π
        rows, cols = np.nonzero(mask)
        vec = aux[rows, cols, :2]
        strength = np.hypot(vec[:, 0], vec[:, 1])
        ok = strength >= 0.3 * np.maximum(hcov[rows, cols], 1e-6)
        valid = np.zeros(mask.shape, dtype=bool)
        valid[rows[ok], cols[ok]] = True
        angle = np.zeros(mask.shape, dtype=np.float32)
        angle[rows[ok], cols[ok]] = np.mod(0.5 * np.arctan2(vec[ok, 1], vec[ok, 0]), np.pi)
        np.minimum(angle, np.nextafter(np.float32(np.pi), np.float32(0)), out=angle)  # float32 rounding must not reach π
        with np.errstate(invalid="ignore", divide="ignore"):
            depth = np.where(coverage > 1e-3, aux[..., 3] / np.maximum(coverage, 1e-3), 0.0).astype(np.float32)
        return ViewRender(linear, coverage, hcov.copy(), mask, angle, valid, depth)

    def render_plate(self, camera: Camera, image: Image) -> np.ndarray:
        """``(H, W, 3)`` float32 linear RGB of the empty booth seen by this camera."""
        self._set_view(camera, image)
        self._draw(hair=False, mesh=False)
        return self._read(0, "f2")[..., :3].astype(np.float32)

    def close(self) -> None:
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


@dataclass
class _VignetteCache:
    shape: tuple[int, int] = (0, 0)
    strength: float = -1.0
    gain: np.ndarray = field(default_factory=lambda: np.ones((0, 0), np.float32))


_vignette = _VignetteCache()


def _vignette_gain(h: int, w: int, strength: float) -> np.ndarray:
    if _vignette.shape != (h, w) or _vignette.strength != strength:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        _vignette.gain = (1.0 - strength * r2 / 2.0).astype(np.float32)[..., None]
        _vignette.shape, _vignette.strength = (h, w), strength
    return _vignette.gain


def develop(linear: np.ndarray, *, rng: np.random.Generator, studio: StudioLook = StudioLook()) -> np.ndarray:
    """Linear RGB ``(H, W, 3)`` → ``(H, W, 3)`` uint8 sRGB photo: exposure, vignetting, shot + read noise."""
    import cv2

    h, w = linear.shape[:2]
    x = np.ascontiguousarray(linear, dtype=np.float32)
    if studio.psf_sigma > 0:
        x = cv2.GaussianBlur(x, (0, 0), studio.psf_sigma)
    x = x * np.float32(studio.exposure) * _vignette_gain(h, w, studio.vignetting)
    np.clip(x, 0.0, 1.0, out=x)
    sigma = np.sqrt(x * np.float32(studio.shot_noise) + np.float32(studio.read_noise**2))
    x += sigma * rng.standard_normal(x.shape, dtype=np.float32)
    idx = np.clip(x * (_SRGB_LUT_SIZE - 1) + 0.5, 0, _SRGB_LUT_SIZE - 1).astype(np.int32)
    return _LUT[idx]


def encode_jpeg(rgb: np.ndarray, *, quality: int = 92) -> bytes:
    """``(H, W, 3)`` uint8 RGB → JPEG bytes (OpenCV)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise StudioError("JPEG encoding failed")
    return buf.tobytes()
