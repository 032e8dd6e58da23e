"""Files of the stereo stage: depth maps as ``.npz`` (with their camera and pose), COLMAP's dense ``.bin``
arrays, and the oriented cloud's preview picture."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hairfit.cloud import OrientedCloud
from recon import _mvs_kernels as kern
from recon.colmap_model import Camera, Image
from recon.mvs import DepthMap, StereoError, StereoView, _intrinsics, _scaled_camera, scene_centre

__all__ = ["cloud_preview", "read_colmap_array", "read_depth_map", "write_colmap_array", "write_depth_map"]

# ---------------------------------------------------------------------------------------------- files
_DEPTH_FORMAT = "hairbooth-depth-map-1"


def write_depth_map(path: str | Path, d: DepthMap) -> Path:
    """Write a depth map (depth, cost, normals, its camera and pose) as a compressed ``.npz``; returns the path."""
    path = Path(path)
    if path.suffix != ".npz":
        raise StereoError(f"{path}: depth maps are written as .npz (use write_colmap_array for COLMAP's .bin)")
    cam, im = d.camera, d.image
    with open(path, "wb") as fh:
        np.savez_compressed(
            fh, format=np.array(_DEPTH_FORMAT), name=np.array(d.name), depth=d.depth, cost=d.cost,
            normal=d.normal.astype(np.float16), camera=np.array([cam.camera_id, cam.width, cam.height], np.int64),
            intrinsics=_intrinsics(cam), qvec=im.qvec, tvec=im.tvec, image_id=np.array(im.image_id),
        )  # fmt: skip
    return path


def read_depth_map(path: str | Path) -> DepthMap:
    """Read a depth map written by :func:`write_depth_map`; :class:`StereoError` names a malformed file."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != _DEPTH_FORMAT:
                raise StereoError(f"{path}: not a hairbooth depth map (format {z['format']!s})")
            cid, w, h = (int(x) for x in z["camera"])
            cam = Camera(cid, "PINHOLE", w, h, z["intrinsics"])
            im = Image(int(z["image_id"]), z["qvec"], z["tvec"], cid, str(z["name"]))
            return DepthMap(str(z["name"]), z["depth"], z["cost"], z["normal"].astype(np.float32), cam, im)
    except (KeyError, ValueError, OSError) as exc:
        if isinstance(exc, FileNotFoundError | StereoError):
            raise
        raise StereoError(f"{path}: malformed depth map ({exc})") from None


def write_colmap_array(path: str | Path, array: np.ndarray) -> Path:
    """Write ``(H, W)`` or ``(H, W, C)`` float32 in COLMAP's dense ``.bin`` layout (``W&H&C&`` + channel planes)."""
    a = np.asarray(array, np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3:
        raise StereoError(f"{path}: a COLMAP array must be (H, W) or (H, W, C), got {a.shape}")
    h, w, c = a.shape
    path = Path(path)
    with open(path, "wb") as fh:
        fh.write(f"{w}&{h}&{c}&".encode("ascii"))
        fh.write(np.ascontiguousarray(np.transpose(a, (2, 0, 1))).astype("<f4").tobytes())
    return path


def read_colmap_array(path: str | Path) -> np.ndarray:
    """Read a COLMAP dense ``.bin`` array: ``(H, W)`` float32 for one channel, else ``(H, W, C)``."""
    path = Path(path)
    data = path.read_bytes()
    parts = data.split(b"&", 3)
    try:
        w, h, c = (int(p) for p in parts[:3])
        body = parts[3]
    except (ValueError, IndexError):
        raise StereoError(f"{path}: not a COLMAP array (no 'W&H&C&' header)") from None
    if w <= 0 or h <= 0 or c <= 0 or len(body) != 4 * w * h * c:
        raise StereoError(f"{path}: COLMAP array header {w}x{h}x{c} does not match its {len(body)} data bytes")
    a = np.frombuffer(body, "<f4").reshape(c, h, w).transpose(1, 2, 0).astype(np.float32)
    return a[..., 0] if c == 1 else a


# ---------------------------------------------------------------------------------------------- preview
def cloud_preview(
    cloud: OrientedCloud,
    views: Sequence[StereoView],
    *,
    panels: Sequence[str] | None = None,
    width: int = 432,
    radius: int = 1,
) -> np.ndarray:
    """``(H, W, 3)`` uint8 **BGR** picture of the cloud seen from a few views, coloured by orientation.

    As in the paper's figures, a point's colour is ``|direction|``: red = |x|, green = |y| (vertical), blue = |z|
    (channels stored B, G, R for ``cv2.imwrite``/:func:`hairfit.drawing.write_png`), darkened with depth down to
    60 % on the far side. Points are z-buffered square splats (``2 radius + 1`` px) on a dark grey background,
    panels ``width`` px wide side by side with 2 px black separators. ``panels``: view names; default the views nearest
    to the front, the subject's left, the back and the right (azimuth about +y from the scene centre).
    """
    if not views:
        raise StereoError("cloud_preview needs at least one view")
    by_name = {v.name: v for v in views}
    if panels is None:
        centre = scene_centre(views) if len(views) > 1 else np.zeros(3)
        d = np.array([v.centre - centre for v in views])
        az = np.degrees(np.arctan2(d[:, 0], d[:, 2]))
        chosen: list[str] = []
        for target in (0.0, 90.0, 180.0, -90.0):
            elevation = np.degrees(np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2])))
            diff = np.abs((az - target + 180.0) % 360.0 - 180.0) + 0.5 * np.abs(elevation)
            name = views[int(np.argmin(diff))].name
            if name not in chosen:
                chosen.append(name)
        panels = chosen
    images = []
    base = np.abs(cloud.orientations[:, ::-1]).astype(np.float64) * 255.0  # B, G, R = |z|, |y|, |x|
    pts = cloud.points.astype(np.float64)
    for name in panels:
        if name not in by_name:
            raise StereoError(f"cloud_preview: no view named {name}")
        v = by_name[name]
        cam = _scaled_camera(v.camera, width / v.camera.width)  # pinhole: lens distortion is not drawn
        img = np.full((cam.height, cam.width, 3), 24, np.uint8)
        zbuf = np.full((cam.height, cam.width), np.inf)
        # depth cue: the far side of the cloud at 60 % brightness
        z = pts @ v.image.rotation[2] + v.image.tvec[2]
        span = float(np.ptp(z)) if len(z) else 0.0
        shade = 1.0 - 0.4 * (z - z.min()) / span if span > 0 else np.ones(len(z))
        colours = np.clip(base * shade[:, None] + 0.5, 0, 255).astype(np.uint8)
        kern.splat_kernel(pts, colours, _intrinsics(cam), v.image.rotation, v.image.tvec, int(radius), zbuf, img)
        images.append(img)
    h = max(i.shape[0] for i in images)
    images = [np.pad(i, ((0, h - i.shape[0]), (0, 2), (0, 0)), constant_values=0) for i in images]
    return np.concatenate(images, axis=1)[:, :-2]
