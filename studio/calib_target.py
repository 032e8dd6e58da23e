"""A synthetic calibration shoot: a richly textured target in a textured booth, seen by the virtual rig.

Structure-from-motion needs texture that every camera sees and that neighbouring cameras recognise. The
scene here is what a booth technician would set up: a cube (default 360 mm, turned 45° about +y and tipped
so that every ring camera sees two or three faces) at the head position, inside the booth's cylindrical
wall (radius 1.8 m), floor and ceiling, all covered in a random multi-scale blob texture (band-pass filtered
white noise, deterministic in ``seed``). The walls put features at 2–3 m behind the 1.2 m cube, across the
whole image, which is what pins down focal length and distortion.

The renderer is an exact numpy ray caster: one ray per pixel centre (COLMAP convention, top-left pixel centre
at (0.5, 0.5)), through the camera's own model — lens distortion included, undistorted by fixed-point
iterations — so the images agree with :meth:`recon.colmap_model.Image.project` to far below a pixel. Shading
is Lambert with a fixed light plus ambient; a slight lens blur, sensor noise and JPEG finish the photo.

:func:`write_calibration_shoot` writes a shoot folder without a calibration — that is what ``hairbooth
calibrate`` recovers: the manifest, ``images/``, the rig configuration ``rig.toml`` and the camera layout
``layout.toml`` (each camera's centre as a technician would survey it — the true centre plus ``survey_mm`` of
Gaussian error per axis — and the lenses' nominal focal length in pixels). It keeps the rig's true model in
``truth/calibration/`` (not declared in the manifest) so tests and benchmarks can compare.
"""

from __future__ import annotations

import datetime as dt
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recon.calibrate import LAYOUT_FILE, CameraLayout, write_layout
from recon.colmap_model import Camera, Image, write_model
from recon.shoot import ShootWriter
from studio.camera import encode_jpeg
from studio.errors import StudioError
from studio.rig import VirtualRig, make_rig, nominal_focal_px

__all__ = ["CalibTarget", "TargetScene", "blob_texture", "render_target", "write_calibration_shoot"]

log = logging.getLogger(__name__)

_EPOCH = dt.datetime(2026, 1, 1, 8, 0, 0, tzinfo=dt.UTC)


@dataclass(frozen=True)
class CalibTarget:
    """The calibration scene. Lengths in mm, project world frame (+y up, origin at the head centre).

    Attributes:
        cube_size: edge of the textured cube.
        cube_centre: where the cube stands (the rig's aim point by default).
        cube_yaw_deg, cube_tilt_deg: turn about +y, then tip about the turned x axis (shows the top face to
            the ring and avoids faces seen edge-on by a whole ring).
        wall_radius, floor_y, ceiling_y: the booth enclosure (a closed cylinder around the origin).
        cube_texel, room_texel: texture resolution, mm per texel (about the pixel footprint at the surface).
        blob_scales: standard deviations of the texture's blob bands, mm.
        noise: sensor noise standard deviation, in 8-bit grey levels.
        blur_px: lens blur sigma, pixels.
        jpeg_quality: JPEG quality of the photos.
    """

    cube_size: float = 360.0
    cube_centre: tuple[float, float, float] = (0.0, -30.0, 10.0)
    cube_yaw_deg: float = 45.0
    cube_tilt_deg: float = 20.0
    wall_radius: float = 1800.0
    floor_y: float = -1200.0
    ceiling_y: float = 2000.0
    cube_texel: float = 0.75
    room_texel: float = 2.5
    blob_scales: tuple[float, ...] = (1.6, 4.0, 10.0, 24.0)
    noise: float = 1.5
    blur_px: float = 0.6
    jpeg_quality: int = 92

    def __post_init__(self) -> None:
        if not 10.0 <= self.cube_size <= 1000.0:
            raise StudioError(f"cube_size must be in [10, 1000] mm, got {self.cube_size}")
        if self.wall_radius <= self.cube_size or self.floor_y >= -self.cube_size / 2 or self.ceiling_y <= self.cube_size / 2:
            raise StudioError("the booth enclosure (wall_radius, floor_y, ceiling_y) must surround the cube")
        if self.cube_texel <= 0 or self.room_texel <= 0:
            raise StudioError(f"texel sizes must be positive, got {self.cube_texel}, {self.room_texel}")
        if not self.blob_scales or min(self.blob_scales) <= 0:
            raise StudioError(f"blob_scales must be positive, got {self.blob_scales}")
        if self.noise < 0 or self.blur_px < 0 or not 1 <= self.jpeg_quality <= 100:
            raise StudioError("noise and blur must be >= 0 and jpeg_quality in [1, 100]")


def blob_texture(shape: tuple[int, int], *, texel_mm: float, scales_mm: tuple[float, ...],
                 rng: np.random.Generator) -> np.ndarray:
    """``(H, W)`` float32 albedo in [0.08, 0.92]: periodic multi-scale blobs (band-pass filtered white noise).

    Each band is white noise blurred by a Gaussian of ``scale / texel_mm`` texels (in the Fourier domain, so
    the texture tiles seamlessly — the booth wall wraps around); bands are weighted to equal contrast and the
    sum is pushed through ``tanh`` for crisp, high-contrast blobs that SIFT finds at every scale.
    """
    h, w = int(shape[0]), int(shape[1])
    spectrum = np.fft.rfft2(rng.standard_normal((h, w)))
    ky = np.fft.fftfreq(h)[:, None]
    kx = np.fft.rfftfreq(w)[None, :]
    k2 = kx * kx + ky * ky
    gain = np.zeros_like(k2)
    for s in scales_mm:
        sigma = s / texel_mm
        gain += sigma * np.exp(-2.0 * np.pi**2 * sigma**2 * k2)  # x sigma: equal variance per band in 2-D
    tex = np.fft.irfft2(spectrum * gain, s=(h, w))
    tex /= max(float(tex.std()), 1e-12)
    return (0.5 + 0.42 * np.tanh(1.3 * tex)).astype(np.float32)


def _bilinear(tex: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Sample ``tex`` (H, W) float32 at texel coordinates (column ``s``, row ``t``; texel centres at integers).

    Bilinear, wrapping at the borders (the textures tile); ``s``/``t`` are (N,) arrays, the result (N,) float32.
    """
    import cv2

    n = int(np.size(s))
    rows = -(-n // 1024)  # remap wants a 2-D map with both sides < 32767
    mx = np.zeros(rows * 1024, np.float32)
    my = np.zeros(rows * 1024, np.float32)
    mx[:n], my[:n] = s, t
    out = cv2.remap(tex, mx.reshape(rows, 1024), my.reshape(rows, 1024), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return out.reshape(-1)[:n]


def _rotation(yaw_deg: float, tilt_deg: float) -> np.ndarray:
    """``(3, 3)`` cube-to-world rotation: yaw about +y, then tilt about the yawed x axis."""
    a, b = np.deg2rad(yaw_deg), np.deg2rad(tilt_deg)
    ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(b), -np.sin(b)], [0.0, np.sin(b), np.cos(b)]])
    return ry @ rx


class TargetScene:
    """The textured cube + booth of a :class:`CalibTarget`, textures built once (deterministic in ``seed``)."""

    #: per-surface tint (RGB) so the colour photo is not grey; SIFT works on luminance
    _TINTS = np.array([[1.0, 0.85, 0.7], [0.75, 0.9, 1.0], [0.9, 1.0, 0.75], [1.0, 0.8, 0.9], [0.8, 0.8, 1.0],
                       [1.0, 1.0, 0.8], [0.95, 0.9, 0.85], [0.8, 0.85, 0.8], [0.9, 0.9, 0.95]], dtype=np.float32)

    def __init__(self, target: CalibTarget = CalibTarget(), *, seed: int = 0) -> None:
        self.target = target
        rng = np.random.default_rng([seed, 0xCA11B])
        t = target
        self.rotation = _rotation(t.cube_yaw_deg, t.cube_tilt_deg)
        self.centre = np.asarray(t.cube_centre, dtype=np.float64)
        n_face = int(np.ceil(t.cube_size / t.cube_texel))
        self.face_tex = [blob_texture((n_face, n_face), texel_mm=t.cube_texel, scales_mm=t.blob_scales, rng=rng)
                         for _ in range(6)]
        circumference = 2 * np.pi * t.wall_radius
        n_around = int(np.ceil(circumference / t.room_texel))
        self.wall_texel = circumference / n_around  # exact wrap-around
        n_up = int(np.ceil((t.ceiling_y - t.floor_y) / t.room_texel))
        n_floor = int(np.ceil(2 * t.wall_radius / t.room_texel))
        room_scales = tuple(s * 2.0 for s in t.blob_scales)  # seen from 2-3 m: coarser blobs
        self.wall_tex = blob_texture((n_up, n_around), texel_mm=self.wall_texel, scales_mm=room_scales, rng=rng)
        self.floor_tex = blob_texture((n_floor, n_floor), texel_mm=t.room_texel, scales_mm=room_scales, rng=rng)
        self.ceiling_tex = blob_texture((n_floor, n_floor), texel_mm=t.room_texel, scales_mm=room_scales, rng=rng)
        light = np.array([0.4, 0.8, 0.45])
        self.light = light / np.linalg.norm(light)

    # ------------------------------------------------------------------ geometry
    def _cube_hit(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ray-cube intersection (slabs). Returns ``(t (N,), face (N,) int 0..5 or -1, a (N,), b (N,))``.

        Face ``2k`` / ``2k + 1`` is the cube's -k / +k side; ``a``, ``b`` are the hit's coordinates (mm) along
        the face's two other cube axes, measured from its corner.
        """
        h = self.target.cube_size / 2
        o = (origin - self.centre) @ self.rotation  # into the cube frame
        rt = self.rotation.astype(dirs.dtype)
        d = [dirs @ rt[:, k] for k in range(3)]
        near, far = [], []
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in range(3):
                inv = 1.0 / d[k]
                t1, t2 = (-h - o[k]) * inv, (h - o[k]) * inv
                near.append(np.minimum(t1, t2))
                far.append(np.maximum(t1, t2))
        t_in = np.maximum(np.maximum(near[0], near[1]), near[2])
        t_out = np.minimum(np.minimum(far[0], far[1]), far[2])
        axis = np.where(t_in == near[0], 0, np.where(t_in == near[1], 1, 2))
        hit = (t_in <= t_out) & (t_in > 0) & np.isfinite(t_in)
        p = [o[k] + t_in * d[k] for k in range(3)]
        positive = np.choose(axis, p) > 0
        face = np.where(hit, 2 * axis + positive, -1)
        a = np.where(axis == 0, p[1], p[0]) + h
        b = np.where(axis == 2, p[1], p[2]) + h
        return np.where(hit, t_in, np.inf), face, a, b

    def _cube_normal(self, face: np.ndarray) -> np.ndarray:
        """``(N, 3)`` world normals of cube faces ``face`` (N,)."""
        local = np.zeros((6, 3))
        local[np.arange(6), np.arange(6) // 2] = np.where(np.arange(6) % 2 == 1, 1.0, -1.0)
        return (local @ self.rotation.T)[face]

    def radiance(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """``(N, 3)`` float32 linear RGB seen along rays from ``origin`` (3,) in directions ``dirs`` (N, 3) (unit)."""
        t = self.target
        n = dirs.shape[0]
        out = np.empty((n, 3), dtype=np.float32)
        # the enclosure: every ray from inside hits exactly one of floor, ceiling or wall
        ox, oy, oz = (float(v) for v in origin)
        dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(dy < 0, (t.floor_y - oy) / dy, np.inf)
            t_ceil = np.where(dy > 0, (t.ceiling_y - oy) / dy, np.inf)
            a = dx * dx + dz * dz
            b = ox * dx + oz * dz
            c = ox * ox + oz * oz - t.wall_radius**2
            t_wall = (-b + np.sqrt(np.maximum(b * b - a * c, 0.0))) / np.where(a > 1e-12, a, np.nan)
        t_wall = np.where(np.isfinite(t_wall), t_wall, np.inf)
        t_room = np.minimum(np.minimum(t_floor, t_ceil), t_wall)
        t_cube, face, fa, fb = self._cube_hit(origin, dirs)
        on_cube = t_cube < t_room
        room = ~on_cube
        p = origin.astype(dirs.dtype) + np.where(room, t_room, 0.0)[:, None] * dirs
        kind = np.where(t_wall <= np.minimum(t_floor, t_ceil), 0, np.where(t_floor < t_ceil, 1, 2))
        for k, tex in enumerate((self.wall_tex, self.floor_tex, self.ceiling_tex)):
            sel = room & (kind == k)
            if not sel.any():
                continue
            q = p[sel]
            if k == 0:
                s = (np.arctan2(q[:, 0], q[:, 2]) + np.pi) * t.wall_radius / self.wall_texel
                r = (t.ceiling_y - q[:, 1]) / t.room_texel
                shade = 0.85
            else:
                s = (q[:, 0] + t.wall_radius) / t.room_texel
                r = (q[:, 2] + t.wall_radius) / t.room_texel
                shade = 0.6 if k == 1 else 0.9
            albedo = _bilinear(tex, s, r)
            out[sel] = (shade * albedo)[:, None] * self._TINTS[6 + k]
        if on_cube.any():
            f = face[on_cube]
            albedo = np.empty(f.size, dtype=np.float32)
            for j in range(6):
                sel = f == j
                if sel.any():
                    albedo[sel] = _bilinear(self.face_tex[j], fa[on_cube][sel] / t.cube_texel - 0.5,
                                            fb[on_cube][sel] / t.cube_texel - 0.5)
            lambert = np.clip(self._cube_normal(f) @ self.light, 0.0, 1.0)
            shade = (0.45 + 0.55 * lambert).astype(np.float32)
            out[on_cube] = (albedo * shade)[:, None] * self._TINTS[f]
        return out


def _undistort(camera: Camera, xy_distorted: np.ndarray, *, iterations: int = 20) -> np.ndarray:
    """Normalised coordinates ``(N, 2)`` whose distortion is ``xy_distorted``: fixed-point iteration (exact for pinholes)."""
    if not camera.has_distortion:
        return xy_distorted
    xy = xy_distorted.copy()
    for _ in range(iterations):
        xy = xy + (xy_distorted - camera.distort(xy))
    return xy


def pixel_rays(camera: Camera, image: Image) -> tuple[np.ndarray, np.ndarray]:
    """``(origin (3,) float64, dirs (H*W, 3) float32 unit)`` world rays through every pixel centre (row-major, top row first)."""
    cols, rows = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    fx, fy = camera.focal
    cx, cy = camera.principal_point
    xy_d = np.stack([(cols.ravel() - cx) / fx, (rows.ravel() - cy) / fy], axis=1)
    xy = _undistort(camera, xy_d)
    d_cam = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1).astype(np.float32)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    # float32 directions: 1e-7 relative error is well below a micrometre at booth distances
    return image.centre, d_cam @ image.rotation.astype(np.float32)  # rows of R.T @ d


def render_target(scene: TargetScene, camera: Camera, image: Image, *, rng: np.random.Generator) -> np.ndarray:
    """One photo of the scene: ``(H, W, 3)`` uint8 sRGB (lens blur, sensor noise, no JPEG yet)."""
    import cv2

    origin, dirs = pixel_rays(camera, image)
    lin = scene.radiance(origin, dirs).reshape(camera.height, camera.width, 3)
    t = scene.target
    if t.blur_px > 0:
        lin = cv2.GaussianBlur(lin, (0, 0), t.blur_px)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(np.maximum(lin, 0.0031308), 1 / 2.4) - 0.055) * 255.0
    srgb += t.noise * rng.standard_normal(srgb.shape).astype(np.float32)
    return np.clip(np.rint(srgb), 0, 255).astype(np.uint8)


def write_calibration_shoot(
    out_dir: str | Path,
    *,
    seed: int,
    rig: VirtualRig | None = None,
    n_cameras: int = 66,
    target: CalibTarget = CalibTarget(),
    missing: tuple[int, ...] = (),
    survey_mm: float = 1.0,
    exist_ok: bool = False,
) -> Path:
    """Photograph the calibration target with every camera of the rig and write an uncalibrated shoot folder.

    Args:
        out_dir: the shoot folder (created).
        seed: seeds the rig (when ``rig`` is None), the texture and the sensor noise.
        rig: the rig to use (default :func:`~studio.rig.make_rig` with ``seed`` and ``n_cameras``).
        target: the scene.
        missing: rig positions recorded as failed (no image), to exercise partial calibrations.
        survey_mm: standard deviation (mm, per axis) of the surveyed camera centres in ``layout.toml``.

    Writes ``manifest.json`` (calibration ref ``""``: not calibrated yet), ``images/``, ``rig.toml``,
    ``layout.toml`` and the rig's true model in ``truth/calibration/``. Returns the folder.
    """
    if survey_mm < 0:
        raise StudioError(f"survey_mm must be >= 0, got {survey_mm}")
    out = Path(out_dir)
    rig = rig or make_rig(seed=seed, n_cameras=n_cameras)
    scene = TargetScene(target, seed=seed)
    writer = ShootWriter(out, shoot_id=f"calibration-seed{seed}", rig_id=rig.rig_id, calibration_ref="",
                         trigger_time=_EPOCH + dt.timedelta(seconds=int(seed) % 86400), synthetic=True, exist_ok=exist_ok)
    rig.write_toml(out / "rig.toml")
    survey = np.random.default_rng([seed, 0x5E7])
    surveyed = {c.name: c.centre + survey.normal(0.0, survey_mm, 3) for c in rig.cameras}
    write_layout(out / LAYOUT_FILE, CameraLayout(rig.rig_id, surveyed, focal_px=float(np.mean(nominal_focal_px()))))
    write_model(out / "truth" / "calibration", rig.colmap_model())
    for cam in rig.cameras:
        if cam.position in missing:
            writer.add_failed(position=cam.position, serial=cam.serial, error="synthetic: camera did not fire")
            continue
        photo = render_target(scene, cam.camera, cam.image, rng=np.random.default_rng([seed, cam.position, 0xCA1]))
        writer.add_image(position=cam.position, serial=cam.serial, data=encode_jpeg(photo, quality=target.jpeg_quality))
    writer.finish()
    log.info("wrote calibration shoot %s: %d cameras (%d missing)", out, len(rig), len(missing))
    return out
