"""Direct oriented-cloud sampler: what multi-view stereo would reconstruct of a known hairstyle.

Used to test fitting without rendering images. Visibility is a **z-buffer test from virtual cameras**:
``n_views`` pinhole cameras on a Fibonacci spiral over the sphere (elevation >= ``min_elevation_deg``) at
``camera_distance_mm`` from the head, all aimed at ``target``. Per camera, the hair (resampled every
``spacing_mm``) and the head surface (area-uniform samples) are splatted into a depth buffer of
``pixel_mm`` pixels (at the target distance); a hair sample is *seen* by that camera when its depth is
within ``depth_tolerance_mm`` of the nearest depth in its pixel. A sample seen by at least ``min_views``
cameras (stereo needs two) belongs to the visible outer layer; hair under other hair or behind the head
is never sampled.

Inliers are drawn from visible samples (uniformly, each moved to a random point of the polyline
segment to its neighbour), take that segment's direction as orientation (sign randomized: orientations
are sign-free), then get Gaussian position noise (``position_noise_mm`` per axis) and orientation noise
(the tangent is rotated by the angle |g| toward g, g an isotropic 2-D Gaussian of scale
``orientation_noise_deg`` in its normal plane, so the angular error is Rayleigh distributed with that
scale: median 1.18 sigma). Outliers make up exactly
``round(outliers * n_points)`` of the points. Two *random-orientation* kinds are the default:

* *scattered*: uniform in the bounding box of hair and head region (random orientation);
* *structured*: on the visible face, ears, neck and shoulders (non-scalp mesh surface, not hidden by
  hair), with position noise and random orientation.

Real stereo's outliers are mostly *oriented*, and random orientations are easy for cover growth to reject,
so three oriented kinds can be mixed in, each a controlled share of the outliers (``floater_fraction``,
``stray_fraction``, ``skin_field_fraction``; all 0 by default, leaving the default cloud unchanged):

* *floater*: a straight segment ``floater_length_mm`` long whose points take the segment's direction.
  Stereo leaves these at occlusion boundaries: the matching window straddling the hair silhouette gives
  background pixels the hair's depth (depth bleeding), and a background edge that runs along the
  silhouette is then reconstructed as a line of points floating just outside the hair, oriented along
  that edge. So a floater starts ``floater_offset_mm`` outside the visible hair surface (along its
  outward normal) and runs tangent to that surface, i.e. along the silhouette of the cameras that see
  the spot edge-on (every visible spot is on some camera's silhouette, the cameras surround the head).
* *stray*: a flyaway hair, a long thin gently bending curve (``stray_length_mm``) that leaves a visible
  hair spot at 30-70 degrees from the surface and droops slightly; its points take the curve's tangent.
* *skin field*: points on the visible face, neck and shoulders (as *structured*) whose orientation is a
  smooth tangent field on the skin, as the orientation filters see skin, brow and clothing texture:
  horizontal bands (brows, neck creases, collars; ``up x normal``), blended into the left-right
  direction where the surface faces up (shoulder tops), then swung in the tangent plane by up to
  ``skin_field_swing_deg`` with a slow spatial wave of ``skin_field_wavelength_mm``.

Floater, stray and skin-field points get the inliers' position and orientation noise.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numba
import numpy as np
from scipy.spatial import cKDTree

from hairfit.cloud import OrientedCloud
from hairfit.strands import StrandSet
from studio.errors import StudioError
from studio.head import Head, default_head

__all__ = [
    "OUTLIER_KINDS",
    "CloudSample",
    "CloudSamplerConfig",
    "camera_directions",
    "outlier_kind_config",
    "sample_cloud",
    "sample_skin",
    "visible_mask",
]

log = logging.getLogger(__name__)

#: ``CloudSample.kind`` codes.
INLIER, SCATTERED, STRUCTURED, FLOATER, STRAY, SKIN_FIELD = 0, 1, 2, 3, 4, 5

#: Outlier mixes by name (:func:`outlier_kind_config`): the share of the outliers that is floaters,
#: stray hairs and oriented skin field; the rest is the random kinds (scattered + structured).
OUTLIER_KINDS: dict[str, tuple[float, float, float]] = {
    "random": (0.0, 0.0, 0.0),
    "floaters": (1.0, 0.0, 0.0),
    "stray": (0.0, 1.0, 0.0),
    "skin": (0.0, 0.0, 1.0),
    "structured": (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0),
}


@dataclass(frozen=True)
class CloudSamplerConfig:
    """Virtual-camera visibility settings (mm, degrees).

    Attributes:
        n_views: number of virtual cameras.
        camera_distance_mm: distance of every camera from ``target``.
        min_elevation_deg: lowest camera elevation (a booth has no cameras under the chin).
        target: point the cameras aim at (mm).
        pixel_mm: depth-buffer pixel size at the target distance.
        depth_tolerance_mm: a sample is seen when within this depth of its pixel's nearest surface.
        min_views: cameras that must see a sample for it to be reconstructed.
        spacing_mm: hair resampling step for the visibility test and inlier sampling.
        head_spacing_mm: spacing of the head-surface samples that occlude hair.
        structured_fraction: share of the *random-orientation* outliers that lie on the skin
            (face/neck/shoulders); the rest of them are scattered in the box.
        bbox_margin_mm: margin added around the hair's bounding box for scattered outliers.
        floater_fraction: share of all outliers that are floaters (oriented segments outside the hair).
        stray_fraction: share of all outliers that are stray hairs (flyaway curves off the hair).
        skin_field_fraction: share of all outliers on the skin with a smooth tangent orientation field.
            The three oriented shares sum to at most 1; the random kinds take the rest.
        floater_length_mm: (min, max) floater length, drawn uniformly (mm).
        floater_offset_mm: (min, max) distance of a floater from the hair surface, outward (mm).
        floater_spacing_mm: mean spacing of the points along a floater (mm); sets how many floaters
            the floater points are spread over.
        stray_length_mm: (min, max) stray hair length, drawn uniformly (mm).
        stray_spacing_mm: mean spacing of the points along a stray hair (mm).
        stray_min_radius_mm: smallest bend radius of a stray hair (mm).
        skin_field_wavelength_mm: wavelength of the slow swing of the skin field's direction (mm).
        skin_field_swing_deg: amplitude of that swing in the tangent plane (degrees).
    """

    n_views: int = 40
    camera_distance_mm: float = 1200.0
    min_elevation_deg: float = -30.0
    target: tuple[float, float, float] = (0.0, -40.0, 0.0)
    pixel_mm: float = 2.0
    depth_tolerance_mm: float = 3.0
    min_views: int = 2
    spacing_mm: float = 2.5
    head_spacing_mm: float = 1.2
    structured_fraction: float = 0.5
    bbox_margin_mm: float = 20.0
    floater_fraction: float = 0.0
    stray_fraction: float = 0.0
    skin_field_fraction: float = 0.0
    floater_length_mm: tuple[float, float] = (20.0, 80.0)
    floater_offset_mm: tuple[float, float] = (5.0, 30.0)
    floater_spacing_mm: float = 1.0
    stray_length_mm: tuple[float, float] = (60.0, 160.0)
    stray_spacing_mm: float = 1.5
    stray_min_radius_mm: float = 80.0
    skin_field_wavelength_mm: float = 120.0
    skin_field_swing_deg: float = 25.0

    def validate(self) -> None:
        """Raise :class:`StudioError` naming the first bad outlier setting."""
        if not 0 <= self.structured_fraction <= 1:
            raise StudioError(f"structured_fraction must be in [0, 1], got {self.structured_fraction}")
        shares = (self.floater_fraction, self.stray_fraction, self.skin_field_fraction)
        names = ("floater_fraction", "stray_fraction", "skin_field_fraction")
        for name, v in zip(names, shares, strict=True):
            if not (np.isfinite(v) and 0 <= v <= 1):
                raise StudioError(f"{name} must be in [0, 1], got {v}")
        if sum(shares) > 1 + 1e-9:
            raise StudioError(f"floater, stray and skin-field fractions sum to {sum(shares):.3f} > 1")
        for name, (a, b) in (
            ("floater_length_mm", self.floater_length_mm),
            ("floater_offset_mm", self.floater_offset_mm),
            ("stray_length_mm", self.stray_length_mm),
        ):
            if not (np.isfinite(a) and np.isfinite(b) and 0 <= a <= b and b > 0):
                raise StudioError(f"{name} must be (min, max) with 0 <= min <= max, max > 0, got {(a, b)}")
        for name, v in (
            ("floater_spacing_mm", self.floater_spacing_mm),
            ("stray_spacing_mm", self.stray_spacing_mm),
            ("stray_min_radius_mm", self.stray_min_radius_mm),
            ("skin_field_wavelength_mm", self.skin_field_wavelength_mm),
        ):
            if not (np.isfinite(v) and v > 0):
                raise StudioError(f"{name} must be > 0, got {v}")
        if not 0 <= self.skin_field_swing_deg <= 90:
            raise StudioError(f"skin_field_swing_deg must be in [0, 90], got {self.skin_field_swing_deg}")


def outlier_kind_config(kind: str, base: CloudSamplerConfig | None = None) -> CloudSamplerConfig:
    """``base`` (default settings if None) with the oriented-outlier shares of the named mix.

    ``random``: the default random-orientation kinds only; ``floaters``, ``stray``, ``skin``: all outliers
    of that oriented kind; ``structured``: a third of each of the three oriented kinds.
    """
    if kind not in OUTLIER_KINDS:
        raise StudioError(f"unknown outlier kind {kind!r}; choose one of {', '.join(OUTLIER_KINDS)}")
    f, st, sk = OUTLIER_KINDS[kind]
    return replace(base or CloudSamplerConfig(), floater_fraction=f, stray_fraction=st, skin_field_fraction=sk)


@dataclass(frozen=True, eq=False)
class CloudSample:
    """A sampled cloud and its ground truth (all arrays have one row per cloud point).

    Attributes:
        cloud: the :class:`OrientedCloud` (points mm, unit sign-free orientations, no confidence).
        is_outlier: ``(N,)`` bool.
        kind: ``(N,)`` int8: 0 inlier, 1 scattered outlier, 2 structured (skin, random orientation)
            outlier, 3 floater, 4 stray hair, 5 skin field (oriented) outlier.
        strand: ``(N,)`` int64 strand index of each inlier, -1 for outliers.
        true_points: ``(N, 3)`` float32 noise-free positions (on the strand for inliers).
        true_orientations: ``(N, 3)`` float32 noise-free unit tangents (outliers: their random or
            structured orientation).
    """

    cloud: OrientedCloud
    is_outlier: np.ndarray
    kind: np.ndarray
    strand: np.ndarray
    true_points: np.ndarray
    true_orientations: np.ndarray

    @property
    def outlier_fraction(self) -> float:
        return float(self.is_outlier.mean()) if self.is_outlier.size else 0.0


def camera_directions(n: int, *, min_elevation_deg: float = -30.0) -> np.ndarray:
    """``(n, 3)`` unit directions from the target to the cameras: a Fibonacci spiral over the spherical cap."""
    if n < 1:
        raise StudioError(f"need at least one camera, got {n}")
    y_min = np.sin(np.radians(min_elevation_deg))
    i = np.arange(n) + 0.5
    y = 1.0 - i / n * (1.0 - y_min)
    r = np.sqrt(np.maximum(1.0 - y * y, 0.0))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.sin(phi), y, r * np.cos(phi)], axis=1)


def _view_basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = -direction  # camera looks back at the target
    up = np.array([0.0, 1.0, 0.0]) if abs(f[1]) < 0.99 else np.array([0.0, 0.0, 1.0])
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    return r, np.cross(r, f), f


def _head_samples(head: Head, spacing: float, rng: np.random.Generator, floor: float) -> np.ndarray:
    mesh = head.mesh(resolution_mm=4.0)
    keep = mesh.vertices[mesh.faces].mean(axis=1)[:, 1] > floor
    return mesh.submesh(keep).sample_surface(spacing, rng=rng)


def visible_mask(
    points: np.ndarray,
    occluders: np.ndarray,
    *,
    config: CloudSamplerConfig | None = None,
) -> np.ndarray:
    """``(N,)`` int32 count of virtual cameras that see each of ``points`` ``(N, 3)``.

    The depth buffers hold ``points`` (one pixel each) and ``occluders`` ``(M, 3)`` (e.g. head-surface
    samples, splatted 3x3 pixels so that gaps between samples do not leak) together.
    """
    cfg = config or CloudSamplerConfig()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    occ = np.asarray(occluders, dtype=np.float64).reshape(-1, 3)
    both = np.ascontiguousarray(np.concatenate([pts, occ]))
    target = np.asarray(cfg.target, dtype=np.float64)
    focal = cfg.camera_distance_mm / cfg.pixel_mm
    half = int(np.ceil(500.0 / cfg.pixel_mm))  # +-500 mm at the target distance
    seen = np.zeros(pts.shape[0], dtype=np.int32)
    zbuf = np.empty((2 * half) ** 2)
    for d in camera_directions(cfg.n_views, min_elevation_deg=cfg.min_elevation_deg):
        r, u, f = _view_basis(d)
        basis = np.ascontiguousarray(np.stack([r, u, f]))
        _zbuffer_view(
            both, pts.shape[0], target + cfg.camera_distance_mm * d, basis, focal, half, cfg.depth_tolerance_mm, zbuf, seen
        )
    return seen


@numba.njit(cache=True)
def _zbuffer_view(pts, n_test, cam, basis, focal, half, tol, zbuf, seen):  # pragma: no cover - compiled
    """Splat all ``pts`` into the depth buffer of one pinhole camera; count a view for each of the first
    ``n_test`` points that is within ``tol`` of its pixel's nearest depth. Points after ``n_test`` only
    occlude, with a 3x3-pixel footprint."""
    width = 2 * half
    zbuf[:] = np.inf
    n = pts.shape[0]
    pix = np.empty(n, dtype=np.int64)
    depth = np.empty(n)
    for i in range(n):
        x = pts[i, 0] - cam[0]
        y = pts[i, 1] - cam[1]
        z = pts[i, 2] - cam[2]
        cz = x * basis[2, 0] + y * basis[2, 1] + z * basis[2, 2]
        pix[i] = -1
        if cz <= 1.0:
            continue
        cx = (x * basis[0, 0] + y * basis[0, 1] + z * basis[0, 2]) / cz * focal
        cy = (x * basis[1, 0] + y * basis[1, 1] + z * basis[1, 2]) / cz * focal
        ix = int(np.floor(cx)) + half
        iy = int(np.floor(cy)) + half
        if ix < 0 or ix >= width or iy < 0 or iy >= width:
            continue
        k = iy * width + ix
        pix[i] = k
        depth[i] = cz
        if i < n_test:
            if cz < zbuf[k]:
                zbuf[k] = cz
        else:
            # occluder-only samples (the skin) cover a 3x3 footprint so sampling gaps never see through
            for jy in range(max(iy - 1, 0), min(iy + 2, width)):
                for jx in range(max(ix - 1, 0), min(ix + 2, width)):
                    kk = jy * width + jx
                    if cz < zbuf[kk]:
                        zbuf[kk] = cz
    for i in range(n_test):
        k = pix[i]
        if k >= 0 and depth[i] <= zbuf[k] + tol:
            seen[i] += 1


def _random_units(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def _tilt(o: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Tilt unit vectors ``(N, 3)`` by an isotropic Gaussian of scale ``sigma_rad`` in their normal plane."""
    if sigma_rad <= 0 or o.shape[0] == 0:
        return o.copy()
    a = np.where((np.abs(o[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = np.cross(o, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(o, e1)
    g = rng.normal(0.0, sigma_rad, (o.shape[0], 2))
    # rotate by the angle |g| exactly (not tan) so the angular error is Rayleigh(sigma)
    ang = np.linalg.norm(g, axis=1)
    dirn = (g[:, :1] * e1 + g[:, 1:] * e2) / np.maximum(ang, 1e-12)[:, None]
    return np.cos(ang)[:, None] * o + np.sin(ang)[:, None] * dirn


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _perpendicular(v: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Unit part of ``v`` ``(N, 3)`` perpendicular to unit ``n``; a random perpendicular where ``v`` is parallel."""
    w = v - np.einsum("ij,ij->i", v, n)[:, None] * n
    bad = np.linalg.norm(w, axis=1) < 1e-6
    if bad.any():
        r = _random_units(rng, int(bad.sum()))
        w[bad] = r - np.einsum("ij,ij->i", r, n[bad])[:, None] * n[bad]
    return _unit(w)


def _hair_outward(anchor: np.ndarray, hair: np.ndarray, tree: cKDTree) -> np.ndarray:
    """Outward unit normals of the hair volume at visible hair samples ``anchor`` ``(S, 3)``.

    A visible sample lies on the outer layer, so the mean of the hair within 20 mm of it lies inward; that
    local direction is averaged with the direction from the hair's centroid, which settles flat spots.
    """
    k = min(48, hair.shape[0])
    _, idx = tree.query(anchor, k=k, distance_upper_bound=20.0)
    idx = np.asarray(idx).reshape(anchor.shape[0], k)
    valid = idx < hair.shape[0]
    nb = hair[np.where(valid, idx, 0)]
    mean = (nb * valid[..., None]).sum(axis=1) / np.maximum(valid.sum(axis=1), 1)[:, None]
    return _unit(_unit(anchor - mean) + _unit(anchor - hair.mean(axis=0)))


def _on_polylines(nodes: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniform by length on polylines ``nodes`` ``(S, K, 3)`` of equal-length segments, and the
    unit direction of the segment each lies on."""
    seg = np.diff(nodes, axis=1)
    length = np.linalg.norm(seg, axis=2).sum(axis=1)
    s = rng.choice(nodes.shape[0], size=n, p=length / length.sum())
    u = rng.uniform(0.0, nodes.shape[1] - 1, n)
    j = np.minimum(u.astype(np.int64), nodes.shape[1] - 2)
    f = (u - j)[:, None]
    return nodes[s, j] * (1.0 - f) + nodes[s, j + 1] * f, _unit(seg[s, j])


def _n_polylines(n: int, spacing: float, length: tuple[float, float]) -> int:
    return max(1, min(n, round(n * spacing / max(0.5 * (length[0] + length[1]), 1e-9))))


def _floaters(
    hair: np.ndarray, visible: np.ndarray, tree: cKDTree, n: int, cfg: CloudSamplerConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` floater points and their (segment) orientations: straight segments centred ``floater_offset_mm``
    outside the visible hair surface, running tangent to it (of three candidates per floater, those that
    keep clear of the hair best are kept)."""
    m = _n_polylines(n, cfg.floater_spacing_mm, cfg.floater_length_mm)
    c = 3 * m  # candidates: the normal estimate fails where the hair is thin or concave
    a = hair[visible[rng.choice(visible.size, size=c, replace=c > visible.size)]]
    normal = _hair_outward(a, hair, tree)
    offset = rng.uniform(*cfg.floater_offset_mm, c)
    centre = a + offset[:, None] * normal
    d = _perpendicular(_random_units(rng, c), normal, rng)
    half = 0.5 * rng.uniform(*cfg.floater_length_mm, c)[:, None]
    nodes = np.stack([centre - half * d, centre + half * d], axis=1)
    # keep the m candidates that stay farthest outside the hair relative to their intended offset
    probe = nodes[:, :1] + np.linspace(0.0, 1.0, 7)[None, :, None] * (nodes[:, 1:] - nodes[:, :1])
    clearance = tree.query(probe.reshape(-1, 3))[0].reshape(c, 7).min(axis=1)
    keep = np.argsort(-clearance / np.maximum(offset, 1.0), kind="stable")[:m]
    return _on_polylines(nodes[keep], n, rng)


def _strays(
    hair: np.ndarray,
    tangents: np.ndarray,
    visible: np.ndarray,
    tree: cKDTree,
    n: int,
    cfg: CloudSamplerConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` stray-hair points and their tangents: curves of constant-ish bend leaving visible hair spots at
    30-70 degrees from the surface (along the local strand direction) and drooping slightly."""
    m = _n_polylines(n, cfg.stray_spacing_mm, cfg.stray_length_mm)
    k = visible[rng.choice(visible.size, size=m, replace=m > visible.size)]
    root = hair[k]
    normal = _hair_outward(root, hair, tree)
    along = _perpendicular(tangents[k] * rng.choice([-1.0, 1.0], m)[:, None], normal, rng)
    lift = np.radians(rng.uniform(30.0, 70.0, m))[:, None]
    d = _unit(np.sin(lift) * normal + np.cos(lift) * along)
    bend = _perpendicular(_random_units(rng, m), d, rng)
    kappa = rng.uniform(0.0, 1.0 / cfg.stray_min_radius_mm, m)[:, None]
    n_nodes = 24
    step = (rng.uniform(*cfg.stray_length_mm, m) / (n_nodes - 1))[:, None]
    droop = np.array([0.0, -1.0 / 400.0, 0.0])
    nodes = np.empty((m, n_nodes, 3))
    nodes[:, 0] = root
    for j in range(1, n_nodes):  # over the nodes of all curves at once
        nodes[:, j] = nodes[:, j - 1] + step * d
        bend = _perpendicular(bend, d, rng)
        d = _unit(d + step * (kappa * bend + droop))
    return _on_polylines(nodes, n, rng)


def _skin_field(points: np.ndarray, normals: np.ndarray, cfg: CloudSamplerConfig, rng: np.random.Generator) -> np.ndarray:
    """Unit tangents ``(N, 3)`` of a smooth texture-direction field on the skin at ``points`` (normals ``normals``).

    Horizontal bands (``up x n``) where the surface is not facing up, blended (as line tensors, so the sign of
    either never matters) into the left-right direction projected on the surface where it faces up, then
    swung about the normal by ``skin_field_swing_deg * sin(2 pi k.p / wavelength + phase)``.
    """
    a = np.stack([normals[:, 2], np.zeros(len(normals)), -normals[:, 0]], axis=1)  # up x n
    b = np.array([1.0, 0.0, 0.0]) - normals[:, :1] * normals  # x projected on the tangent plane
    w = normals[:, 1:2] ** 2
    tensor = a[:, :, None] * a[:, None, :] + (w * b)[:, :, None] * b[:, None, :]
    e = np.linalg.eigh(tensor)[1][:, :, -1]
    e = _perpendicular(e, normals, rng)
    wave = _random_units(rng, 1)[0]
    phase = rng.uniform(0.0, 2.0 * np.pi)
    theta = np.radians(cfg.skin_field_swing_deg) * np.sin(2.0 * np.pi * points @ wave / cfg.skin_field_wavelength_mm + phase)
    return _unit(np.cos(theta)[:, None] * e + np.sin(theta)[:, None] * np.cross(normals, e))


def sample_cloud(
    strands: StrandSet,
    head: Head | None = None,
    *,
    n_points: int = 100_000,
    position_noise_mm: float = 0.5,
    orientation_noise_deg: float = 5.0,
    outliers: float = 0.1,
    rng: np.random.Generator | int | None = None,
    config: CloudSamplerConfig | None = None,
) -> CloudSample:
    """Sample an oriented cloud of the visible outer layer of ``strands`` with noise and outliers.

    Args:
        strands: the ground-truth hairstyle (mm).
        head: the subject (occluder and source of structured outliers); default :func:`default_head`.
        n_points: total points (inliers + outliers), 1..20,000,000.
        position_noise_mm: Gaussian position noise per axis, >= 0 (mm).
        orientation_noise_deg: orientation noise scale, in [0, 90] degrees.
        outliers: fraction F = outliers / (inliers + outliers), in [0, 1).
        rng: a Generator or a seed.
        config: visibility and outlier settings (:func:`outlier_kind_config` sets a named outlier mix).

    Returns:
        A :class:`CloudSample` (points shuffled; ``is_outlier`` tells which are outliers).
    """
    cfg = config or CloudSamplerConfig()
    if not 1 <= int(n_points) <= 20_000_000:
        raise StudioError(f"n_points must be in [1, 20000000], got {n_points}")
    if not (np.isfinite(position_noise_mm) and position_noise_mm >= 0):
        raise StudioError(f"position noise must be >= 0 mm, got {position_noise_mm}")
    if not (np.isfinite(orientation_noise_deg) and 0 <= orientation_noise_deg <= 90):
        raise StudioError(f"orientation noise must be in [0, 90] degrees, got {orientation_noise_deg}")
    if not (np.isfinite(outliers) and 0 <= outliers < 1):
        raise StudioError(f"outlier fraction must be in [0, 1), got {outliers}")
    cfg.validate()
    if strands.n_strands == 0:
        raise StudioError("cannot sample a cloud from an empty strand set")
    head = head or default_head()
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    n_points = int(n_points)
    n_out = round(outliers * n_points)
    n_in = n_points - n_out
    if n_in < 1 and outliers > 0:
        n_out, n_in = n_points - 1, 1

    # ---------------------------------------------------------------- visibility
    dense = strands.resample(spacing=cfg.spacing_mm) if strands.n_points > strands.n_strands else strands
    hp = dense.points.astype(np.float64)
    tang = dense.tangents().astype(np.float64)
    strand_of = dense.strand_index
    lo_box, hi_box = hp.min(axis=0), hp.max(axis=0)
    floor = max(float(lo_box[1]) - 50.0, head.config.floor_mm)
    skin = _head_samples(head, cfg.head_spacing_mm, gen, floor)
    skin_scalp = head.is_scalp(skin)
    cand = skin[~skin_scalp]
    # oriented kinds: cumulative rounding keeps each count within one point of its share
    c1 = round(n_out * cfg.floater_fraction)
    c2 = round(n_out * (cfg.floater_fraction + cfg.stray_fraction))
    c3 = min(round(n_out * (cfg.floater_fraction + cfg.stray_fraction + cfg.skin_field_fraction)), n_out)
    n_float, n_stray, n_field = c1, c2 - c1, c3 - c2
    n_random = n_out - c3
    n_struct = round(n_random * cfg.structured_fraction)
    n_scat = n_random - n_struct
    # skin candidates are tested for visibility along with the hair
    n_cand = min(cand.shape[0], max(4 * (n_struct + n_field), 1000))
    cand = cand[gen.choice(cand.shape[0], size=n_cand, replace=False)]
    cand = head.project(cand, iterations=3)  # mesh samples lie on chords: put them on the skin itself
    seen = visible_mask(np.concatenate([hp, cand]), skin, config=cfg)
    vis_hair = np.flatnonzero(seen[: hp.shape[0]] >= cfg.min_views)
    vis_skin = np.flatnonzero(seen[hp.shape[0] :] >= cfg.min_views)
    log.debug("cloud sampler: %d of %d hair samples visible, %d skin candidates", vis_hair.size, hp.shape[0], vis_skin.size)
    if vis_hair.size == 0:
        vis_hair = np.arange(hp.shape[0])

    # ---------------------------------------------------------------- inliers
    k = vis_hair[gen.choice(vis_hair.size, size=n_in, replace=n_in > vis_hair.size)]
    # a random point on the segment from the visible sample to its neighbour (toward the tip if there is one)
    last = np.repeat(dense.offsets[1:] - 1, dense.counts)
    first = np.repeat(dense.offsets[:-1], dense.counts)
    nb = np.where(k < last[k], k + 1, np.maximum(k - 1, first[k]))
    t = gen.uniform(0.0, 1.0, n_in)[:, None]
    true_p = hp[k] * (1.0 - t) + hp[nb] * t
    seg = hp[nb] - hp[k]
    seg_len = np.linalg.norm(seg, axis=1, keepdims=True)
    true_o = np.where(seg_len > 1e-9, seg / np.maximum(seg_len, 1e-12), tang[k])
    zero = np.linalg.norm(true_o, axis=1) < 0.5
    true_o[zero] = _random_units(gen, int(zero.sum()))
    in_strand = strand_of[k]

    # ---------------------------------------------------------------- outliers
    lo = np.minimum(lo_box, skin.min(axis=0)) - cfg.bbox_margin_mm
    hi = np.maximum(hi_box, skin.max(axis=0)) + cfg.bbox_margin_mm
    scat_p = gen.uniform(lo, hi, (n_scat, 3))
    pool = vis_skin if vis_skin.size else np.arange(cand.shape[0])
    struct_p = cand[pool[gen.choice(pool.size, size=n_struct, replace=n_struct > pool.size)]] if n_struct else np.zeros((0, 3))
    out_o = _random_units(gen, n_random)
    parts_p, parts_o = [true_p, scat_p, struct_p], [true_o, out_o]
    if n_float or n_stray:
        tree = cKDTree(hp)
        for made in (
            _floaters(hp, vis_hair, tree, n_float, cfg, gen) if n_float else None,
            _strays(hp, tang, vis_hair, tree, n_stray, cfg, gen) if n_stray else None,
        ):
            if made is not None:
                parts_p.append(made[0])
                parts_o.append(made[1])
    if n_field:
        field_p = cand[pool[gen.choice(pool.size, size=n_field, replace=n_field > pool.size)]]
        parts_p.append(field_p)
        parts_o.append(_skin_field(field_p, head.normals(field_p), cfg, gen))

    pts_true = np.concatenate(parts_p)
    ori_true = np.concatenate(parts_o)
    kind = np.repeat(
        np.array([INLIER, SCATTERED, STRUCTURED, FLOATER, STRAY, SKIN_FIELD], np.int8),
        [n_in, n_scat, n_struct, n_float, n_stray, n_field],
    )
    strand_idx = np.concatenate([in_strand, np.full(n_out, -1, np.int64)])

    # ---------------------------------------------------------------- noise, sign, shuffle
    noisy = pts_true.copy()
    measured = kind != SCATTERED
    noisy[measured] += gen.normal(0.0, position_noise_mm, (int(measured.sum()), 3)) if position_noise_mm > 0 else 0.0
    ori = ori_true.copy()
    tilted = (kind == INLIER) | (kind >= FLOATER)  # measured orientations (not the random kinds)
    ori[tilted] = _tilt(ori_true[tilted], np.radians(orientation_noise_deg), gen)
    ori *= gen.choice([-1.0, 1.0], n_points)[:, None]
    perm = gen.permutation(n_points)
    cloud = OrientedCloud(noisy[perm].astype(np.float32), ori[perm].astype(np.float32), None)
    return CloudSample(
        cloud=cloud,
        is_outlier=(kind != INLIER)[perm],
        kind=kind[perm],
        strand=strand_idx[perm],
        true_points=pts_true[perm].astype(np.float32),
        true_orientations=ori_true[perm].astype(np.float32),
    )


def sample_skin(
    strands: StrandSet,
    head: Head | None = None,
    *,
    n_points: int = 20_000,
    position_noise_mm: float = 1.0,
    outliers: float = 0.1,
    rng: np.random.Generator | int | None = None,
    config: CloudSamplerConfig | None = None,
) -> np.ndarray:
    """A skin cloud ``(n_points, 3)`` float64 mm: what a stereo reconstruction of the face, ears, neck and
    shoulders would give, as a separate input beside the hair cloud (the template head fit's
    ``skin_points``).

    Points are area-uniform samples of the head mesh off the scalp, kept where at least ``min_views``
    virtual cameras see them past the hair (the same z-buffer test as :func:`sample_cloud`), projected onto
    the skin, with Gaussian noise ``position_noise_mm`` per axis; a share ``outliers`` of the points is
    scattered uniformly in the box of head and hair (stereo's own mismatches). The hair recon does not make
    this cloud today (it matches inside the hair masks only); a stereo pass over the rest of the foreground
    would.
    """
    cfg = config or CloudSamplerConfig()
    if not 1 <= int(n_points) <= 5_000_000:
        raise StudioError(f"skin n_points must be in [1, 5000000], got {n_points}")
    if not (np.isfinite(position_noise_mm) and position_noise_mm >= 0):
        raise StudioError(f"skin position noise must be >= 0 mm, got {position_noise_mm}")
    if not (np.isfinite(outliers) and 0 <= outliers < 1):
        raise StudioError(f"skin outlier fraction must be in [0, 1), got {outliers}")
    if strands.n_strands == 0:
        raise StudioError("cannot sample skin around an empty strand set")
    head = head or default_head()
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    dense = strands.resample(spacing=cfg.spacing_mm) if strands.n_points > strands.n_strands else strands
    hp = dense.points.astype(np.float64)
    floor = max(float(hp[:, 1].min()) - 50.0, head.config.floor_mm)
    surface = _head_samples(head, cfg.head_spacing_mm, gen, floor)
    cand = surface[~head.is_scalp(surface)]
    cand = cand[gen.choice(len(cand), size=min(len(cand), 4 * int(n_points) + 1000), replace=False)]
    cand = head.project(cand, iterations=3)
    seen = visible_mask(np.concatenate([hp, cand]), surface, config=cfg)[len(hp):]
    vis = cand[seen >= cfg.min_views]
    if len(vis) == 0:
        raise StudioError("no skin is visible around this hairstyle")
    n_out = round(outliers * int(n_points))
    n_in = int(n_points) - n_out
    p = vis[gen.choice(len(vis), size=n_in, replace=n_in > len(vis))]
    p = p + gen.normal(0.0, position_noise_mm, p.shape) if position_noise_mm > 0 else p
    lo = np.minimum(hp.min(axis=0), surface.min(axis=0)) - cfg.bbox_margin_mm
    hi = np.maximum(hp.max(axis=0), surface.max(axis=0)) + cfg.bbox_margin_mm
    out = gen.uniform(lo, hi, (n_out, 3))
    return gen.permutation(np.concatenate([p, out]))
