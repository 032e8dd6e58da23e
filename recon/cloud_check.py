"""Image-side checks of a reconstructed cloud: how many of its points project outside the hair in the views.

A point of a hair cloud should project onto the hair mask of every view that sees it. A point that lands off
the hair in some view that sees it is a floater (stereo's false matches near silhouettes, background
edges, stray hairs) or lies off the true surface — :func:`outside_mask_share` is the share of such points,
the recon's own floater figure.

A view **sees** a point when the point is in front of its camera (camera-frame ``z > 0``), projects inside
its image, and — when the view has a depth map — lies no more than ``tolerance_mm`` behind the depth the map
holds at the point's pixel (a pixel without depth hides nothing). Without depth maps every view the point
projects into judges it, so points hidden behind nearer hair or the head count against the cloud too; with the
stereo stage's hair depth maps, hair hidden behind nearer hair is left to the views that see it, while hair
hidden behind the face, whose pixels hold no hair depth, is still judged; depth maps of the whole visible
surface (hair and head, e.g. a synthetic shoot's renders) remove both.

Frames and units: points are world coordinates, mm; poses are COLMAP's world-to-camera
(:class:`recon.colmap_model.Image`), intrinsics :class:`recon.colmap_model.Camera` (distortion applied by
:meth:`Image.project`), pixels in COLMAP's convention (pixel ``(row, col)`` covers ``u`` in ``[col, col + 1)``,
``v`` in ``[row, row + 1)``). A mask is ``(H, W)`` bool at its view's camera size; a depth map has its own
camera and pose (:class:`recon.mvs.DepthMap` is at the stereo working resolution, undistorted) and holds
camera-frame ``z`` in mm, 0 where it has none.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from recon.colmap_model import Camera, Image
from recon.errors import ReconError

__all__ = ["CloudCheckError", "DepthLike", "OutsideMask", "ViewLike", "outside_mask_share"]


class CloudCheckError(ReconError, ValueError):
    """The cloud check got inconsistent inputs (a mask or depth map that does not fit its view, bad points)."""


class ViewLike(Protocol):
    """A calibrated view: its image ``name``, ``camera`` (intrinsics) and ``image`` (pose, world → camera)."""

    @property
    def name(self) -> str: ...
    @property
    def camera(self) -> Camera: ...
    @property
    def image(self) -> Image: ...


class DepthLike(ViewLike, Protocol):
    """A depth map: ``depth`` ``(camera.height, camera.width)`` camera-frame z (mm, 0 = none) of a view."""

    @property
    def depth(self) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class OutsideMask:
    """What :func:`outside_mask_share` found.

    Attributes:
        share: fraction of the cloud's points that project outside the hair mask in at least one view that
            sees them (0 for an empty cloud).
        outside: ``(N,)`` bool, those points.
        views: ``(N,)`` int32, how many views see each point (a point no view sees is not outside).
    """

    share: float
    outside: np.ndarray
    views: np.ndarray


def _pixels(image: Image, camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(in_image (N,) bool, row (N,) int64, col (N,) int64, z (N,) float64)`` of the points in one view."""
    uv, z = image.project(camera, points)
    ok = (z > 0) & np.isfinite(uv).all(axis=1)
    u = np.floor(np.where(ok, uv[:, 0], -1.0))
    v = np.floor(np.where(ok, uv[:, 1], -1.0))
    ok &= (u >= 0) & (v >= 0) & (u < camera.width) & (v < camera.height)
    col = np.where(ok, u, 0).astype(np.int64)
    row = np.where(ok, v, 0).astype(np.int64)
    return ok, row, col, z


def _dilated(mask: np.ndarray, radius: float) -> np.ndarray:
    """``mask`` grown to every pixel whose centre lies within ``radius`` px of a mask pixel's centre."""
    import cv2

    if not mask.any():
        return mask
    # distance of every pixel to the nearest mask pixel (the mask's pixels are the zeros)
    dist = cv2.distanceTransform(np.where(mask, 0, 255).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.asarray(dist <= radius)


def outside_mask_share(
    points: np.ndarray,
    views: Sequence[ViewLike],
    masks: Mapping[str, np.ndarray],
    *,
    depth_maps: Mapping[str, DepthLike] | None = None,
    tolerance_mm: float = 5.0,
    margin_px: float = 0.0,
) -> OutsideMask:
    """Share of ``points`` that project outside the hair mask in some view that sees them.

    Args:
        points: ``(N, 3)`` world points, mm.
        views: the views (any objects with ``name``, ``camera``, ``image``, e.g. :class:`recon.mvs.StereoView`).
        masks: hair masks by view name, ``(H, W)`` bool at the view camera's size; views without a mask are
            left out (they judge no point).
        depth_maps: depth maps by view name (e.g. the stereo stage's :class:`recon.mvs.DepthMap`); a view with
            one sees a point only when the point is at most ``tolerance_mm`` behind the map's depth at its
            pixel (or the map has no depth there, or the point projects outside the map). None: no occlusion.
        tolerance_mm: how far (mm, camera-frame z) behind a depth map's surface a point still counts as on it.
        margin_px: a point's pixel counts as hair when it lies within this distance (pixels, Euclidean, between
            pixel centres) of a mask pixel: 0 judges by the mask itself; 1 or 2 forgive points that miss thin or
            gappy hair at the silhouette by the reconstruction's sub-pixel error, leaving the floaters.

    Returns an :class:`OutsideMask`. Raises :class:`CloudCheckError` for points that are not ``(N, 3)``
    finite, a mask or depth map whose shape is not its camera's, a mask or depth map named after no view, and
    a ``tolerance_mm`` or ``margin_px`` that is not a finite number >= 0.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise CloudCheckError(f"points must be (N, 3), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise CloudCheckError("points must be finite")
    if not (isinstance(tolerance_mm, int | float) and math.isfinite(tolerance_mm) and tolerance_mm >= 0):
        raise CloudCheckError(f"tolerance_mm must be a finite number >= 0, got {tolerance_mm!r}")
    if not (isinstance(margin_px, int | float) and math.isfinite(margin_px) and margin_px >= 0):
        raise CloudCheckError(f"margin_px must be a finite number >= 0, got {margin_px!r}")
    names = {v.name for v in views}
    for what, given in (("masks", masks), ("depth maps", depth_maps or {})):
        extra = sorted(set(given) - names)
        if extra:
            raise CloudCheckError(f"{what} {extra[:3]} belong to no view")
    outside = np.zeros(len(p), bool)
    seen = np.zeros(len(p), np.int32)
    for view in views:
        if view.name not in masks:
            continue
        mask = np.asarray(masks[view.name], dtype=bool)
        shape = (view.camera.height, view.camera.width)
        if mask.shape != shape:
            raise CloudCheckError(f"mask of view {view.name} has shape {mask.shape}, its camera is {shape}")
        if margin_px > 0:
            mask = _dilated(mask, margin_px)
        sees, row, col, _ = _pixels(view.image, view.camera, p)
        dm = depth_maps.get(view.name) if depth_maps is not None else None
        if dm is not None:
            depth = np.asarray(dm.depth)
            dshape = (dm.camera.height, dm.camera.width)
            if depth.shape != dshape:
                raise CloudCheckError(f"depth map of view {view.name} has shape {depth.shape}, its camera is {dshape}")
            inside, drow, dcol, z = _pixels(dm.image, dm.camera, p)
            surface = np.where(inside, depth[drow, dcol], 0.0)
            sees &= ~((surface > 0) & (z > surface + tolerance_mm))
        seen += sees
        outside |= sees & ~mask[row, col]
    share = float(outside.mean()) if len(p) else 0.0
    return OutsideMask(share=share, outside=outside, views=seen)
