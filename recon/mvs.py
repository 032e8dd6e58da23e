"""Hair multi-view stereo: per-view depth maps from calibrated views, fused into an oriented hair cloud.

Hu et al. 2014 (§3) start from a PMVS point cloud of the hair; following Luo et al. 2012/2013 we match
**orientation fields** as well as intensities, because hair is thin, repetitive and specular and plain patch
NCC finds many false matches on it. COLMAP's PatchMatch needs CUDA, so this is our own CPU PatchMatch
(numba, :mod:`recon._mvs_kernels`):

* **Views** (:class:`StereoView`): a calibrated image (pinhole, or undistorted first), its grey levels, hair
  mask and 2D orientation map with confidence. :func:`views_from_shoot` builds them from a shoot and the
  caller's masks and orientations (a synthetic shoot's ground truth only when asked for, in benchmarks).
* **Neighbours**: each reference view matches ``neighbours`` source views whose directions from the scene
  centre (the least-squares meeting point of the optical axes) lie between ``min_angle_deg`` and
  ``max_angle_deg`` of its own, nearest first.
* **Depth range** from the scene: a coarse visual hull of the hair masks (grid points that fall in enough
  views' hair masks) gives each view's depth interval and, per pixel, the interval its ray spends in the hull.
* **Matching cost** of a plane hypothesis (depth + normal) at a pixel, per source view:
  ``(1 - w) (1 - NCC) + w (1 - S)`` — NCC of the grey patch over the reference's hair pixels and ``S`` the
  agreement ``cos 2Δθ`` between the reference orientations carried through the plane homography and the
  source's orientation field. Hair lies along its surface, so the plane maps strand directions correctly.
  The costs of the ``n_best`` best sources are averaged (robust to occlusion).
* **PatchMatch** (Gipuma's red-black scheme, both colours in parallel): random initialisation within the
  per-pixel depth interval, propagation of the neighbours' planes, random refinement with shrinking steps.
  Coarse to fine: a quarter-resolution pass from random planes (``coarse_scale``, 6 iterations, 8 propagated
  neighbours, random restarts) initialises the half-resolution pass (``scale``, 2 iterations refining the
  upsampled planes from the 4 nearest neighbours). At 1.2 m a half-resolution pixel is ~1.4 mm and the planes
  place the depth well below a pixel. The window spans 7×7 half-resolution pixels (~10 mm) sampled every
  other pixel (16 samples per source view).
* Then :func:`recon.fusion.fuse_depth_maps` (multi-view geometric consistency, merging) and
  :func:`recon.orient3d.orient_points` (3D line directions from the 2D orientation maps).

:func:`hair_cloud` runs the whole stage; :func:`cloud_preview` draws the result coloured by orientation.
Units: mm, world frame +y up; cameras COLMAP/OpenCV (x right, y down, z forward), pixel ``(0, 0)``'s centre
at ``(0.5, 0.5)``. Depth maps hold the camera-frame ``z`` (mm), 0 where there is none.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hairfit.cloud import OrientedCloud
from hairfit.progress import Progress, no_progress, steps
from recon import _mvs_kernels as kern
from recon.colmap_model import Camera, Image
from recon.errors import ReconError
from recon.fusion import FusionConfig, fuse_depth_maps
from recon.orient3d import Orient3DConfig, orient_points
from recon.shoot import Shoot

__all__ = [
    "DepthMap",
    "MVSConfig",
    "StereoError",
    "StereoView",
    "compute_depth_maps",
    "hair_cloud",
    "scene_centre",
    "select_neighbours",
    "undistort_view",
    "views_from_shoot",
]

log = logging.getLogger(__name__)


class StereoError(ReconError, ValueError):
    """Bad stereo input (view shapes, calibration, configuration) or a malformed depth-map file."""


# ---------------------------------------------------------------------------------------------- data
@dataclass(frozen=True, eq=False)
class StereoView:
    """One calibrated view and what stereo needs of it.

    Attributes:
        name: the image name (as in the calibration).
        camera: intrinsics (:class:`~recon.colmap_model.Camera`); image: the pose (world → camera, mm).
        gray: ``(H, W)`` float32 grey levels in [0, 1].
        mask: ``(H, W)`` bool hair mask.
        angle: ``(H, W)`` float32 2D strand orientation, rad in [0, π) from +u toward +v.
        confidence: ``(H, W)`` float32 orientation confidence in [0, 1] (0 = none).
    """

    name: str
    camera: Camera
    image: Image
    gray: np.ndarray
    mask: np.ndarray
    angle: np.ndarray
    confidence: np.ndarray

    def __post_init__(self) -> None:
        shape = (self.camera.height, self.camera.width)
        for attr, dtype in (("gray", np.float32), ("mask", np.bool_), ("angle", np.float32), ("confidence", np.float32)):
            a = np.asarray(getattr(self, attr))
            if a.shape != shape:
                raise StereoError(f"view {self.name}: {attr} has shape {a.shape}, the camera is {shape}")
            object.__setattr__(self, attr, np.ascontiguousarray(a, dtype=dtype))
        if self.camera.camera_id != self.image.camera_id:
            raise StereoError(f"view {self.name}: image uses camera {self.image.camera_id}, not {self.camera.camera_id}")

    @property
    def centre(self) -> np.ndarray:
        """``(3,)`` float64 camera centre, mm."""
        return self.image.centre


@dataclass(frozen=True)
class MVSConfig:
    """Stereo parameters (pixels are those of the working resolution unless a name says otherwise).

    Attributes:
        scale: working resolution of the depth maps (fraction of the image size; 0.5 = half).
        coarse_scale: resolution of the initialising pass (None: start at ``scale`` from random planes).
        neighbours: source views per reference view.
        min_angle_deg, max_angle_deg: allowed angle between a source's and the reference's directions from
            the scene centre (too small: poor depth precision; too large: too different an appearance).
        patch_radius, patch_step: the matching window (``2 radius + 1`` px square, sampled every ``step`` px).
        coarse_patch_radius: window radius of the coarse pass.
        iterations, coarse_iterations: PatchMatch iterations (each updates every pixel once).
        propagation: neighbour planes tried per pixel and iteration when starting from random planes (≤ 12:
            distance 1, then 5, then knight moves); fine_propagation: the same when refining an upsampled
            coarse result (which needs only the nearest neighbours; random restarts are off there too).
        orientation_weight: weight ``w`` of the orientation term in the cost (0: grey NCC only).
        n_best: the costs of this many best source views are averaged.
        max_cost: pixels whose final cost exceeds this get no depth.
        depth_perturbation: first depth refinement step, a fraction of the pixel's depth interval.
        normal_perturbation: first normal refinement step (length of the random tilt).
        decay: factor applied to both refinement steps after each iteration.
        hull_step: grid spacing of the coarse visual hull that bounds the depths, mm.
        hull_fraction: a hull point must fall in the hair masks of this fraction of the views that see it.
        hull_margin: margin added around the hull's depth interval, mm.
        scene_radius: half size of the box searched for the hull around the scene centre, mm.
        seed: random seed of the hypotheses.
        fusion: depth-map fusion parameters; orientation: 3D orientation parameters.
    """

    scale: float = 0.5
    coarse_scale: float | None = 0.25
    neighbours: int = 4
    min_angle_deg: float = 6.0
    max_angle_deg: float = 45.0
    patch_radius: int = 3
    patch_step: int = 2
    coarse_patch_radius: int = 2
    iterations: int = 2
    coarse_iterations: int = 6
    propagation: int = 8
    fine_propagation: int = 4
    orientation_weight: float = 0.5
    n_best: int = 2
    max_cost: float = 0.8
    depth_perturbation: float = 0.05
    normal_perturbation: float = 0.5
    decay: float = 0.5
    hull_step: float = 10.0
    hull_fraction: float = 0.5
    hull_margin: float = 20.0
    scene_radius: float = 600.0
    seed: int = 0
    fusion: FusionConfig = field(default_factory=FusionConfig)
    orientation: Orient3DConfig = field(default_factory=Orient3DConfig)

    def __post_init__(self) -> None:
        def fail(msg: str) -> None:
            raise StereoError(f"MVSConfig: {msg}")

        if not (0.05 <= self.scale <= 1.0):
            fail(f"scale must be in [0.05, 1], got {self.scale!r}")
        if self.coarse_scale is not None and not (0.05 <= self.coarse_scale < self.scale):
            fail(f"coarse_scale must be None or in [0.05, scale), got {self.coarse_scale!r}")
        for name, lo, hi in (
            ("neighbours", 1, 32),
            ("patch_radius", 1, 15),
            ("patch_step", 1, 8),
            ("coarse_patch_radius", 1, 15),
            ("iterations", 0, 50),
            ("coarse_iterations", 0, 50),
            ("propagation", 1, 12),
            ("fine_propagation", 1, 12),
            ("n_best", 1, 32),
        ):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                fail(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        if self.n_best > self.neighbours:
            fail(f"n_best ({self.n_best}) must not exceed neighbours ({self.neighbours})")
        if not 0.0 <= self.min_angle_deg < self.max_angle_deg <= 90.0:
            fail(f"need 0 <= min_angle_deg < max_angle_deg <= 90, got {self.min_angle_deg!r}, {self.max_angle_deg!r}")
        if not 0.0 <= self.orientation_weight <= 1.0:
            fail(f"orientation_weight must be in [0, 1], got {self.orientation_weight!r}")
        if not 0.0 < self.max_cost <= 2.0:
            fail(f"max_cost must be in (0, 2], got {self.max_cost!r}")
        for name in ("depth_perturbation", "normal_perturbation", "hull_step", "hull_margin", "scene_radius"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                fail(f"{name} must be a finite number > 0, got {v!r}")
        if not 0.0 < self.decay <= 1.0:
            fail(f"decay must be in (0, 1], got {self.decay!r}")
        if not 0.0 < self.hull_fraction <= 1.0:
            fail(f"hull_fraction must be in (0, 1], got {self.hull_fraction!r}")
        if not isinstance(self.fusion, FusionConfig) or not isinstance(self.orientation, Orient3DConfig):
            fail("fusion must be a FusionConfig and orientation an Orient3DConfig")


@dataclass(frozen=True, eq=False)
class DepthMap:
    """One view's depth map at the working resolution, with the pinhole camera it belongs to.

    Attributes:
        name: the view's image name.
        depth: ``(h, w)`` float32 camera-frame z, mm; 0 where there is no depth.
        cost: ``(h, w)`` float32 final matching cost in [0, 2]: 2 off the hair mask; pixels whose cost exceeds
            ``MVSConfig.max_cost`` keep it but get no depth.
        normal: ``(h, w, 3)`` float32 camera-frame unit surface normals (facing the camera; 0 without depth).
        camera: PINHOLE intrinsics at the depth map's resolution (the view's, scaled; undistorted).
        image: the view's pose (world → camera).
    """

    name: str
    depth: np.ndarray
    cost: np.ndarray
    normal: np.ndarray
    camera: Camera
    image: Image

    def __post_init__(self) -> None:
        shape = (self.camera.height, self.camera.width)
        d = np.ascontiguousarray(self.depth, dtype=np.float32)
        c = np.ascontiguousarray(self.cost, dtype=np.float32)
        n = np.ascontiguousarray(self.normal, dtype=np.float32)
        if d.shape != shape or c.shape != shape or n.shape != (*shape, 3):
            raise StereoError(f"depth map {self.name}: depth {d.shape}, cost {c.shape}, normal {n.shape} must match {shape}")
        if self.camera.has_distortion:
            raise StereoError(f"depth map {self.name}: its camera must be undistorted (pinhole)")
        object.__setattr__(self, "depth", d)
        object.__setattr__(self, "cost", c)
        object.__setattr__(self, "normal", n)

    @property
    def valid(self) -> np.ndarray:
        """``(h, w)`` bool, pixels with a depth."""
        return self.depth > 0

    def points(self) -> np.ndarray:
        """``(M, 3)`` float64 world points of the valid pixels (row-major order), mm."""
        rows, cols = np.nonzero(self.valid)
        z = self.depth[rows, cols].astype(np.float64)
        fx, fy = self.camera.focal
        cx, cy = self.camera.principal_point
        pc = np.stack([(cols + 0.5 - cx) / fx * z, (rows + 0.5 - cy) / fy * z, z], axis=1)
        return (pc - self.image.tvec) @ self.image.rotation


# ---------------------------------------------------------------------------------------------- views
def _gray(bgr: np.ndarray) -> np.ndarray:
    import cv2

    if bgr.ndim == 2:
        g = bgr
    else:
        g = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    return (g.astype(np.float32) / (255.0 if g.dtype == np.uint8 else 65535.0 if g.dtype == np.uint16 else 1.0)).astype(
        np.float32
    )


def _orientation_of(value: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(angle, confidence)`` of an OrientationMap-like object or a pair."""
    if hasattr(value, "angle") and hasattr(value, "confidence"):
        return np.asarray(value.angle, np.float32), np.asarray(value.confidence, np.float32)
    if isinstance(value, tuple | list) and len(value) == 2:
        return np.asarray(value[0], np.float32), np.asarray(value[1], np.float32)
    raise StereoError(f"orientation of {name} must have .angle and .confidence or be an (angle, confidence) pair")


def views_from_shoot(
    shoot: Shoot,
    *,
    masks: Mapping[str, np.ndarray] | None = None,
    orientations: Mapping[str, Any] | None = None,
    ground_truth: bool = False,
) -> list[StereoView]:
    """One :class:`StereoView` per camera of a loaded shoot (:class:`recon.shoot.Shoot`), in manifest order.

    Args:
        shoot: the shoot.
        masks: hair masks by image name (``(H, W)`` bool).
        orientations: 2D orientation maps by image name — objects with ``angle`` and ``confidence`` (as
            :class:`recon.orient2d.OrientationMap`) or ``(angle, confidence)`` pairs.
        ground_truth: take masks and orientations (confidence 1 on the pixels with a valid orientation) from a
            synthetic shoot's ``truth/`` instead — for benchmarks that measure stereo apart from segmentation and
            2D orientation; ``masks`` and ``orientations`` must then be None.

    Raises :class:`StereoError` when a view lacks a mask or an orientation, when the maps are both given and
    asked from the truth, and when ``ground_truth`` is set on a shoot without ground truth.
    """
    if ground_truth and (masks is not None or orientations is not None):
        raise StereoError("pass masks= and orientations=, or ground_truth=True, not both")
    if not ground_truth and (masks is None or orientations is None):
        raise StereoError("views_from_shoot needs masks= and orientations= (or ground_truth=True for a synthetic shoot)")
    views = []
    for cam in shoot.cameras:
        name = cam.name
        image = shoot.colmap_image(cam)
        camera = shoot.calibration.camera_of(image)
        gray = _gray(shoot.read_image(cam))
        if masks is not None and orientations is not None:
            if name not in masks:
                raise StereoError(f"no hair mask given for view {name}")
            if name not in orientations:
                raise StereoError(f"no orientation map given for view {name}")
            mask = np.asarray(masks[name], bool)
            angle, conf = _orientation_of(orientations[name], name)
        else:
            if shoot.mask_path(cam) is None or shoot.orientation_path(cam) is None:
                raise StereoError(f"shoot {shoot.root} has no ground-truth mask and orientation for view {name}")
            mask = shoot.read_mask(cam)
            angle, valid = shoot.read_orientation(cam)
            conf = valid.astype(np.float32)
        views.append(StereoView(name, camera, image, gray, mask, angle, conf))
    return views


def undistort_view(view: StereoView) -> StereoView:
    """The view resampled to a PINHOLE camera with the same focal lengths and principal point.

    Every map is resampled through the exact distortion model of :meth:`Camera.image_from_normalized`
    (bilinear for grey levels, nearest for the mask, and the orientation field as doubled-angle vectors whose
    directions are mapped back through the local Jacobian of the distortion). A pinhole view is returned as is.
    """
    import cv2

    cam = view.camera
    if not cam.has_distortion:
        return view
    h, w = cam.height, cam.width
    fx, fy = cam.focal
    cx, cy = cam.principal_point
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    xy = np.stack([(uu.ravel() + 0.5 - cx) / fx, (vv.ravel() + 0.5 - cy) / fy], axis=1)
    dist = cam.image_from_normalized(xy).reshape(h, w, 2)
    map_x = (dist[..., 0] - 0.5).astype(np.float32)
    map_y = (dist[..., 1] - 0.5).astype(np.float32)
    gray = cv2.remap(view.gray, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    mask = cv2.remap(view.mask.astype(np.uint8), map_x, map_y, cv2.INTER_NEAREST, borderValue=0) > 0
    ca = view.confidence * np.cos(2 * view.angle)
    sa = view.confidence * np.sin(2 * view.angle)
    ca = cv2.remap(ca.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderValue=0)
    sa = cv2.remap(sa.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderValue=0)
    conf = np.hypot(ca, sa).astype(np.float32)
    theta = 0.5 * np.arctan2(sa, ca)
    # a distorted-image direction e maps to the pinhole direction J^-1 e, J = d(distorted)/d(pinhole)
    jxu = np.gradient(dist[..., 0], axis=1)
    jxv = np.gradient(dist[..., 0], axis=0)
    jyu = np.gradient(dist[..., 1], axis=1)
    jyv = np.gradient(dist[..., 1], axis=0)
    ex, ey = np.cos(theta), np.sin(theta)
    det = jxu * jyv - jxv * jyu
    px = (jyv * ex - jxv * ey) / det
    py = (-jyu * ex + jxu * ey) / det
    angle = np.mod(np.arctan2(py, px), np.pi).astype(np.float32)
    angle = np.minimum(angle, np.nextafter(np.float32(np.pi), np.float32(0)))
    pin = Camera(cam.camera_id, "PINHOLE", w, h, np.array([fx, fy, cx, cy]))
    return StereoView(view.name, pin, view.image, gray, mask, np.where(conf > 0, angle, 0).astype(np.float32), conf)


# ---------------------------------------------------------------------------------------------- geometry
def scene_centre(views: Sequence[StereoView]) -> np.ndarray:
    """``(3,)`` float64 least-squares meeting point of the views' optical axes (mm): what the rig looks at."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for v in views:
        axis = v.image.rotation[2]
        p = np.eye(3) - np.outer(axis, axis)
        a += p
        b += p @ v.centre
    if np.linalg.cond(a) > 1e8:
        raise StereoError("the views' optical axes are parallel: cannot locate the scene")
    return np.linalg.solve(a, b)


def select_neighbours(
    views: Sequence[StereoView], *, count: int, min_angle_deg: float, max_angle_deg: float, centre: np.ndarray | None = None
) -> list[list[int]]:
    """For each view, the indices of up to ``count`` source views, nearest direction (from ``centre``) first.

    Directions are those from the scene centre to the camera centres; a source qualifies when its angle to the
    reference lies in ``[min_angle_deg, max_angle_deg]`` and its optical axis is within 90° of the reference's.
    """
    c = scene_centre(views) if centre is None else np.asarray(centre, np.float64)
    d = np.array([v.centre - c for v in views])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    axes = np.array([v.image.rotation[2] for v in views])
    ang = np.degrees(np.arccos(np.clip(d @ d.T, -1.0, 1.0)))
    out = []
    for i in range(len(views)):
        ok = (ang[i] >= min_angle_deg) & (ang[i] <= max_angle_deg) & (axes @ axes[i] > 0)
        ok[i] = False
        idx = np.nonzero(ok)[0]
        out.append(idx[np.argsort(ang[i, idx], kind="stable")][:count].tolist())
    return out


def _scaled_camera(camera: Camera, scale: float) -> Camera:
    """PINHOLE camera of a resampled image (COLMAP pixel edges on integers, so coordinates simply scale)."""
    w = max(1, round(camera.width * scale))
    h = max(1, round(camera.height * scale))
    sx, sy = w / camera.width, h / camera.height
    fx, fy = camera.focal
    cx, cy = camera.principal_point
    return Camera(camera.camera_id, "PINHOLE", w, h, np.array([fx * sx, fy * sy, cx * sx, cy * sy]))


def _intrinsics(camera: Camera) -> np.ndarray:
    fx, fy = camera.focal
    cx, cy = camera.principal_point
    return np.array([fx, fy, cx, cy], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class _Level:
    """A view's arrays at one working resolution (see :mod:`recon._mvs_kernels` for the layouts)."""

    camera: Camera
    gray: np.ndarray  # (h, w) float32
    weight: np.ndarray  # (h, w) float32, 1 on hair
    direction: np.ndarray  # (h, w, 3) float32 (cos θ, sin θ, confidence)
    field: np.ndarray  # (h, w, 2) float32 doubled-angle field


def _level(view: StereoView, scale: float) -> _Level:
    import cv2

    cam = _scaled_camera(view.camera, scale)
    size = (cam.width, cam.height)
    conf = np.clip(view.confidence, 0.0, 1.0) * view.mask
    c2 = (conf * np.cos(2.0 * view.angle)).astype(np.float32)
    s2 = (conf * np.sin(2.0 * view.angle)).astype(np.float32)
    gray: np.ndarray
    m: np.ndarray
    fa: np.ndarray
    fb: np.ndarray
    if size == (view.camera.width, view.camera.height):
        gray, m, fa, fb = view.gray, view.mask.astype(np.float32), c2, s2
    else:
        gray = cv2.resize(view.gray, size, interpolation=cv2.INTER_AREA)
        m = cv2.resize(view.mask.astype(np.float32), size, interpolation=cv2.INTER_AREA)
        fa = cv2.resize(c2, size, interpolation=cv2.INTER_AREA)
        fb = cv2.resize(s2, size, interpolation=cv2.INTER_AREA)
    weight = (m >= 0.5).astype(np.float32)
    fmag = np.hypot(fa, fb)
    theta = 0.5 * np.arctan2(fb, fa)
    direction = np.stack([np.cos(theta), np.sin(theta), np.minimum(fmag, 1.0) * weight], axis=-1).astype(np.float32)
    fld = np.stack([fa, fb], axis=-1).astype(np.float32) * weight[..., None]
    return _Level(cam, np.ascontiguousarray(gray, np.float32), weight, np.ascontiguousarray(direction), np.ascontiguousarray(fld))


def _relative_pose(ref: Image, src: Image) -> tuple[np.ndarray, np.ndarray]:
    """Reference-camera → source-camera ``(R (3, 3), t (3,))``."""
    r_r, r_s = ref.rotation, src.rotation
    r = r_s @ r_r.T
    return r, src.tvec - r @ ref.tvec


# ---------------------------------------------------------------------------------------------- depth range
def _hull_points(views: Sequence[StereoView], config: MVSConfig, centre: np.ndarray) -> np.ndarray:
    """``(M, 3)`` float64 centres of the grid cells (``hull_step`` mm) that fall in enough views' hair masks."""
    import cv2

    step = config.hull_step
    n = math.ceil(config.scene_radius / step)
    g = (np.arange(-n, n + 1) * step).astype(np.float32)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3) + centre.astype(np.float32)
    small = []
    for v in views:
        # masks at about half a cell per pixel, dilated by a pixel, so a cell is kept when it touches hair
        cam = v.camera
        dist = max(float(np.linalg.norm(v.centre - centre)), 1.0)
        small_cam = _scaled_camera(cam, float(np.clip(2.0 * dist / (cam.focal[0] * step), 0.02, 1.0)))
        sm = cv2.resize(v.mask.astype(np.uint8), (small_cam.width, small_cam.height), interpolation=cv2.INTER_AREA) > 0
        small.append((small_cam, cv2.dilate(sm.astype(np.uint8), np.ones((3, 3), np.uint8))))
    hm = max(c.height for c, _ in small)
    wm = max(c.width for c, _ in small)
    masks = np.zeros((len(views), hm, wm), np.uint8)
    sizes = np.zeros((len(views), 2), np.int64)
    for i, (c, m) in enumerate(small):
        masks[i, : c.height, : c.width] = m
        sizes[i] = (c.height, c.width)
    ks = np.array([_intrinsics(c) for c, _ in small])
    rs = np.array([v.image.rotation for v in views])
    ts = np.array([v.image.tvec for v in views])
    votes = np.zeros(len(pts), np.int32)
    seen = np.zeros(len(pts), np.int32)
    kern.hull_votes_kernel(pts, ks, rs, ts, masks, sizes, votes, seen)
    keep = (votes >= 2) & (votes >= config.hull_fraction * seen)
    return pts[keep].astype(np.float64)


def _depth_bounds(
    level: _Level, image: Image, hull: np.ndarray, margin: float, step: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-pixel ``(lo, hi)`` ``(h, w)`` float32 depth interval that the hull cells splatted on the view cover.

    None when no hull cell projects into the view (a camera that does not see the subject).
    """
    import cv2

    cam = level.camera
    h, w = cam.height, cam.width
    pc = hull @ image.rotation.T + image.tvec
    z = pc[:, 2]
    ok = z > 1.0
    pc, z = pc[ok], z[ok]
    k = _intrinsics(cam)
    u = np.floor(k[0] * pc[:, 0] / z + k[2]).astype(np.int64)
    v = np.floor(k[1] * pc[:, 1] / z + k[3]).astype(np.int64)
    inside = (u >= 0) & (v >= 0) & (u < w) & (v < h)
    u, v, z = u[inside], v[inside], z[inside]
    lo: np.ndarray = np.full(h * w, np.inf, np.float32)
    hi: np.ndarray = np.full(h * w, -np.inf, np.float32)
    np.minimum.at(lo, v * w + u, z.astype(np.float32))
    np.maximum.at(hi, v * w + u, z.astype(np.float32))
    lo, hi = lo.reshape(h, w), hi.reshape(h, w)
    if z.size == 0:
        return None
    # a cell covers about step * f / z pixels: grow the splats over that footprint
    r = math.ceil(0.75 * step * k[0] / float(np.median(z)))
    ker = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    lo = cv2.erode(np.where(np.isfinite(lo), lo, 1e9).astype(np.float32), ker)
    hi = cv2.dilate(np.where(np.isfinite(hi), hi, -1e9).astype(np.float32), ker)
    good = hi > lo
    # pixels the hull misses (thin strands, mask noise) get the view's whole interval
    zlo, zhi = float(z.min()), float(z.max())
    lo = (np.where(good, lo, zlo) - margin).astype(np.float32)
    hi = (np.where(good, hi, zhi) + margin).astype(np.float32)
    np.maximum(lo, 1.0, out=lo)
    return lo, hi


# ---------------------------------------------------------------------------------------------- PatchMatch
def _upsample_planes(
    coarse: DepthMap, cam: Camera, lo: np.ndarray, hi: np.ndarray, weight: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The coarse planes continued to the fine pixels: ``(depth (h, w), normal (h, w, 3))`` float32.

    Each fine pixel takes the plane of the coarse pixel it lies in and intersects it with its own ray, so a
    slanted surface stays slanted (plain depth upsampling would make it a staircase).
    """
    h, w = cam.height, cam.width
    ch, cw = coarse.depth.shape
    rows = np.minimum(((np.arange(h) + 0.5) * ch / h).astype(np.int64), ch - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * cw / w).astype(np.int64), cw - 1)
    dc = coarse.depth[rows[:, None], cols[None, :]].astype(np.float64)
    nc = coarse.normal[rows[:, None], cols[None, :]].astype(np.float64)
    kc = _intrinsics(coarse.camera)
    kf = _intrinsics(cam)
    # the coarse pixel centre's 3D point (camera frame), then the fine ray's intersection with its plane
    p0 = np.stack(
        [(cols[None, :] + 0.5 - kc[2]) / kc[0] * dc, (rows[:, None] + 0.5 - kc[3]) / kc[1] * dc, dc], axis=-1
    )
    ray = np.stack(
        np.broadcast_arrays((np.arange(w)[None, :] + 0.5 - kf[2]) / kf[0], (np.arange(h)[:, None] + 0.5 - kf[3]) / kf[1], 1.0),
        axis=-1,
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.einsum("hwi,hwi->hw", nc, p0) / np.einsum("hwi,hwi->hw", nc, ray)
    ok = (dc > 0) & np.isfinite(d) & (d > lo) & (d < hi) & (weight > 0)
    depth = np.where(ok, d, 0.0).astype(np.float32)
    normal = np.where(ok[..., None], nc, 0.0).astype(np.float32)
    return depth, normal


def _stack_sources(levels: Sequence[_Level], ref: Image, images: Sequence[Image]) -> tuple[np.ndarray, ...]:
    """The kernel's source arrays (zero-padded to a common size) and the reference → source transforms."""
    k = len(levels)
    hmax = max(lv.camera.height for lv in levels)
    wmax = max(lv.camera.width for lv in levels)
    gray = np.zeros((k, hmax, wmax), np.float32)
    fld = np.zeros((k, hmax, wmax, 2), np.float32)
    hw = np.zeros((k, 2), np.int64)
    rs = np.zeros((k, 3, 3))
    ts = np.zeros((k, 3))
    ks = np.zeros((k, 4))
    for i, (lv, im) in enumerate(zip(levels, images, strict=True)):
        h, w = lv.camera.height, lv.camera.width
        gray[i, :h, :w] = lv.gray
        fld[i, :h, :w] = lv.field
        hw[i] = (h, w)
        rs[i], ts[i] = _relative_pose(ref, im)
        ks[i] = _intrinsics(lv.camera)
    return gray, fld, hw, rs, ts, ks


def _run_patchmatch(
    ref: _Level,
    sources: Sequence[_Level],
    ref_image: Image,
    src_images: Sequence[Image],
    lo: np.ndarray,
    hi: np.ndarray,
    init: tuple[np.ndarray, np.ndarray] | None,
    *,
    iterations: int,
    radius: int,
    config: MVSConfig,
    seed: int,
    restarts: bool,
    propagation: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    h, w = ref.camera.height, ref.camera.width
    gray, fld, hw, rs, ts, ks = _stack_sources(sources, ref_image, src_images)
    if init is None:
        depth = np.zeros((h, w), np.float32)
        normal = np.zeros((h, w, 3), np.float32)
    else:
        depth, normal = (np.ascontiguousarray(a, np.float32).copy() for a in init)
    cost = np.full((h, w), 2.0, np.float32)
    n_best = min(config.n_best, len(sources))
    params = np.array(
        [iterations, radius, config.patch_step, config.orientation_weight, n_best, config.depth_perturbation,
         config.normal_perturbation, 1.0 if restarts else 0.0, config.decay],
        dtype=np.float64,
    )  # fmt: skip
    kern.patchmatch_kernel(
        ref.gray, ref.direction, ref.weight, _intrinsics(ref.camera), gray, fld, hw, rs, ts, ks, depth, normal, cost,
        lo, hi, kern.propagation_offsets(propagation), params, np.uint64(seed & 0xFFFFFFFFFFFF), init is None,
    )  # fmt: skip
    return depth, normal, cost


def compute_depth_maps(
    views: Sequence[StereoView],
    *,
    config: MVSConfig = MVSConfig(),
    progress: Progress = no_progress,
    only: Sequence[str] | None = None,
) -> dict[str, DepthMap]:
    """A depth map per view (name → :class:`DepthMap`) at ``config.scale`` of the image size, hair pixels only.

    ``only``: the names of the views to compute (the others still give the scene centre, the neighbours and the
    hull, so each map is the one a run over all views makes: one view's map per cluster task).

    Distorted views are undistorted first (:func:`undistort_view`); the depth maps' cameras are pinhole.
    ``progress("stereo", fraction, view name)`` is called after each view. A view without hair pixels, without a
    neighbour view in the angle range or that does not see the hair hull gets an empty depth map (logged).
    Raises :class:`StereoError` for fewer than two views, duplicate names, or masks that leave no hull.
    """
    views = [undistort_view(v) for v in views]
    if len(views) < 2:
        raise StereoError(f"stereo needs at least 2 views, got {len(views)}")
    names = [v.name for v in views]
    if len(set(names)) != len(names):
        raise StereoError("view names must be unique")
    t0 = time.perf_counter()
    centre = scene_centre(views)
    nbrs = select_neighbours(
        views, count=config.neighbours, min_angle_deg=config.min_angle_deg, max_angle_deg=config.max_angle_deg, centre=centre
    )
    hull = _hull_points(views, config, centre)
    if hull.shape[0] == 0:
        raise StereoError("no point of the scene falls in enough hair masks: check the masks and the calibration")
    log.info("stereo: %d views, scene centre %s mm, hull of %d cells", len(views), np.round(centre, 1).tolist(), len(hull))
    scales = [config.scale] if config.coarse_scale is None else [config.coarse_scale, config.scale]
    wanted = set(names) if only is None else set(only)
    if wanted - set(names):
        raise StereoError(f"no view named {sorted(wanted - set(names))[0]!r}")
    todo = [i for i, v in enumerate(views) if v.name in wanted]
    needed = sorted({j for i in todo for j in (i, *nbrs[i])})
    levels: dict[float, list[_Level | None]] = {s: [_level(v, s) if k in needed else None for k, v in enumerate(views)]
                                                for s in scales}
    out: dict[str, DepthMap] = {}
    for n, i in enumerate(todo):
        view = views[i]
        t1 = time.perf_counter()
        src = nbrs[i]
        if not src:
            log.warning("view %s has no neighbour view within %.0f-%.0f deg: no depth", view.name, config.min_angle_deg,
                        config.max_angle_deg)
        prev: DepthMap | None = None  # the previous (coarser) level's result
        for li, s in enumerate(scales):
            ref = _have(levels[s][i])
            cam = ref.camera
            bounds = _depth_bounds(ref, view.image, hull, config.hull_margin, config.hull_step) if src else None
            if bounds is None or not ref.weight.any():
                if bounds is None and src:
                    log.warning("view %s does not see the hair hull: no depth", view.name)
                prev = DepthMap(view.name, np.zeros((cam.height, cam.width)), np.full((cam.height, cam.width), 2.0),
                                np.zeros((cam.height, cam.width, 3)), cam, view.image)  # fmt: skip
                break
            lo, hi = bounds
            coarse = li == 0 and len(scales) > 1
            init = None if prev is None else _upsample_planes(prev, cam, lo, hi, ref.weight)
            depth, normal, cost = _run_patchmatch(
                ref, [_have(levels[s][j]) for j in src], view.image, [views[j].image for j in src], lo, hi, init,
                iterations=config.coarse_iterations if coarse else config.iterations,
                radius=config.coarse_patch_radius if coarse else config.patch_radius,
                config=config, seed=config.seed * 1_000_003 + i * 7 + li, restarts=init is None,
                propagation=config.propagation if init is None else config.fine_propagation,
            )  # fmt: skip
            bad = cost > config.max_cost
            depth[bad] = 0.0
            normal[bad] = 0.0
            prev = DepthMap(view.name, depth, cost, normal, cam, view.image)
        assert prev is not None  # the loop runs at least once (scales is never empty)
        final = _have(levels[scales[-1]][i])
        if prev.camera.width != final.camera.width:  # stopped early: an empty map at the final size
            fin = final.camera
            prev = DepthMap(view.name, np.zeros((fin.height, fin.width)), np.full((fin.height, fin.width), 2.0),
                            np.zeros((fin.height, fin.width, 3)), fin, view.image)  # fmt: skip
        out[view.name] = prev
        log.debug("stereo %s: %d of %d hair pixels with depth in %.2f s", view.name, int(prev.valid.sum()),
                  int(final.weight.sum()), time.perf_counter() - t1)
        steps(progress, "stereo", n + 1, len(todo), view.name)
    log.info("stereo: %d depth maps in %.1f s", len(out), time.perf_counter() - t0)
    return out


def _have(level: _Level | None) -> _Level:
    assert level is not None  # built for every view computed and each of its sources
    return level


# ---------------------------------------------------------------------------------------------- the stage
def hair_cloud(
    views: Sequence[StereoView],
    *,
    config: MVSConfig = MVSConfig(),
    progress: Progress = no_progress,
    depths: dict[str, DepthMap] | None = None,
) -> OrientedCloud:
    """The oriented hair cloud of calibrated views: stereo, fusion, 3D orientation (``progress(stage, fraction)``).

    ``depths`` reuses depth maps computed earlier (e.g. resumed from files) instead of running the stereo.
    Points whose orientation confidence is below ``config.orientation.min_confidence`` are dropped. The cloud's
    points are float32 mm (world frame), orientations unit line directions, confidence in [0, 1].
    """
    views = [undistort_view(v) for v in views]
    if depths is None:
        depths = compute_depth_maps(views, config=config, progress=progress)
    t0 = time.perf_counter()
    points, support = fuse_depth_maps(views, depths, config=config.fusion)
    progress("fusion", 1.0)
    t1 = time.perf_counter()
    directions, confidence = orient_points(points, views, config=config.orientation, depths=depths, progress=progress)
    keep = confidence >= config.orientation.min_confidence
    log.info("hair cloud: %d fused points (median support %d views, %.1f s), %d kept with an orientation (%.1f s)",
             len(points), int(np.median(support)) if len(support) else 0, t1 - t0, int(keep.sum()), time.perf_counter() - t1)
    return OrientedCloud(points[keep], directions[keep], confidence[keep])
