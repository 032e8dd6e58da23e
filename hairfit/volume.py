"""The hidden hair volume behind the captured surface: where hair bundles (a ponytail's tail, a bun)
hold hair that no camera sees.

Stereo reconstructs only the outer layer of the hair, so the cover strands outline a bundle's skin and
leave its inside empty; output strands that follow them stay on the skin (a 25 mm-radius tail holds most
of its hair more than 12 mm from any cover strand). :class:`HairVolume` is a voxel model built from the
cover strands alone (the raw cloud's scattered outliers never enter it):

* **Walls**: voxels holding a cover sample, dilated by ``wall`` voxels to close the gaps between
  neighbouring cover strands, plus the head's interior.
* **Enclosure**: from every voxel, rays in the 26 grid directions are marched ``ray`` mm; a voxel is
  enclosed when at least ``hits`` of them meet a wall. A tube is open only along its axis, so its inside
  is enclosed although a 3-D hole fill (which needs a closed surface) finds nothing there; the air beside
  a hanging sheet of hair is open to one side and is not.
* **Volume**: walls and enclosed voxels, less the head. Its distance transform ``depth`` (mm) peaks on
  the medial axis of each bundle.

:meth:`HairVolume.medial_offsets` moves points up the depth gradient, within the plane normal to their
strand's tangent (so a point slides toward the bundle's axis, never along it), and returns the offset
to the deepest point reached and that depth. Units: mm; the frame is that of the cover strands given.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy import ndimage

from hairfit.errors import ParameterError
from hairfit.strands import StrandSet

__all__ = ["N_DIRECTIONS", "HairVolume"]

#: Largest voxel grid built (voxels); a larger extent coarsens the voxel instead.
MAX_VOXELS = 24_000_000
_DIRECTIONS = np.array([d for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)], dtype=np.int64) - 1
#: Ray directions of the enclosure test (the 26 grid neighbours).
N_DIRECTIONS = len(_DIRECTIONS)


class SignedDistance(Protocol):
    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(d, grad)``: signed distance (mm, < 0 inside) and its gradient."""
        ...


def _grid_shape(extent: np.ndarray, voxel: float, pad: int) -> tuple[int, int, int]:
    """Voxels along each axis of a grid over ``extent`` (mm) padded by ``pad`` voxels on every side."""
    nx, ny, nz = (int(s) for s in np.ceil((extent + 2 * pad * voxel) / voxel).astype(np.int64) + 1)
    return nx, ny, nz


def _capped_voxel(extent: np.ndarray, voxel: float, pad: int) -> float:
    """``voxel``, or a coarser one where its padded grid over ``extent`` would exceed MAX_VOXELS."""
    while int(np.prod(_grid_shape(extent, voxel, pad), dtype=np.int64)) > MAX_VOXELS:
        # the grid's voxels at this size, spread over MAX_VOXELS (never less than 1 % coarser per step)
        voxel = max(1.01 * voxel, float(np.cbrt(np.prod(extent + (2 * pad + 2) * voxel) / MAX_VOXELS)))
    return voxel


@dataclass(frozen=True)
class HairVolume:
    """A voxel model of the hair volume.

    Attributes:
        origin: ``(3,)`` mm, the corner of voxel ``(0, 0, 0)``.
        voxel: edge length, mm.
        inside: ``(X, Y, Z)`` bool, the hair volume (walls and enclosed voxels, outside the head).
        enclosed: ``(X, Y, Z)`` bool, the voxels of ``inside`` that are not walls (hidden hair).
        depth: ``(X, Y, Z)`` float32, mm from each voxel of ``inside`` to the nearest voxel outside it.
    """

    origin: np.ndarray
    voxel: float
    inside: np.ndarray
    enclosed: np.ndarray
    depth: np.ndarray

    @classmethod
    def build(cls, cover: StrandSet, *, head: SignedDistance | None = None, voxel: float = 3.0, wall: int = 2,
              ray: float = 70.0, hits: int = 20) -> HairVolume:
        """The volume outlined by ``cover`` (see the module docstring); ``head`` is the body inside the hair."""
        if not (np.isfinite(voxel) and voxel > 0):
            raise ParameterError(f"hair-volume voxel must be a positive size in mm, got {voxel}")
        if not (np.isfinite(ray) and ray > 0):
            raise ParameterError(f"hair-volume ray length must be positive mm, got {ray}")
        if int(wall) < 0:
            raise ParameterError(f"hair-volume wall dilation must be >= 0 voxels, got {wall}")
        if not 1 <= int(hits) <= N_DIRECTIONS:
            raise ParameterError(f"hair-volume hits must be in 1..{N_DIRECTIONS} directions, got {hits}")
        if cover.n_points == 0:
            raise ParameterError("no cover strands to build the hair volume from")
        lo, hi = cover.bounds()
        lo, hi = lo.astype(np.float64), hi.astype(np.float64)
        extent = hi - lo
        pad_voxels = int(wall) + 2
        voxel = _capped_voxel(extent, float(voxel), pad_voxels)
        steps = max(round(ray / voxel), 1)
        origin = lo - pad_voxels * voxel
        shape = _grid_shape(extent, voxel, pad_voxels)
        pts = cover.resample(spacing=0.5 * voxel).points.astype(np.float64)
        occupied = np.zeros(shape, dtype=bool)
        ijk = np.clip(np.floor((pts - origin) / voxel).astype(np.int64), 0, np.array(shape) - 1)
        occupied[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
        if wall > 0:
            ball = ndimage.iterate_structure(ndimage.generate_binary_structure(3, 1), int(wall))
            occupied = ndimage.binary_dilation(occupied, structure=ball)
        if head is not None:
            axes = [origin[i] + (np.arange(shape[i]) + 0.5) * voxel for i in range(3)]
            centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            body = (head.signed_distance(centres)[0] < 0.0).reshape(shape)
        else:
            body = np.zeros(shape, dtype=bool)
        walls = occupied | body
        count = np.zeros(shape, dtype=np.int8)
        for d in _DIRECTIONS:  # 26 directions x `steps` shifted ORs of the whole grid
            blocked = np.zeros(shape, dtype=bool)
            for k in range(1, steps + 1):
                s = k * d
                if np.any(np.abs(s) >= shape):  # the ray has left the grid: it escapes from every voxel
                    break
                src = tuple(slice(max(0, int(v)), n + min(0, int(v))) for v, n in zip(s, shape, strict=True))
                dst = tuple(slice(max(0, -int(v)), n + min(0, -int(v))) for v, n in zip(s, shape, strict=True))
                blocked[dst] |= walls[src]
            count += blocked
        enclosed = (count >= int(hits)) & ~walls  # the walls include the head
        inside = (occupied | enclosed) & ~body
        depth = (ndimage.distance_transform_edt(inside) * voxel).astype(np.float32)
        return cls(origin, voxel, inside, enclosed, depth)

    def _sample(self, grid: np.ndarray, points: np.ndarray) -> np.ndarray:
        coords = ((points - self.origin) / self.voxel - 0.5).T
        return ndimage.map_coordinates(grid, coords, order=1, mode="constant", cval=0.0)

    def enclosed_at(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: whether each point lies in an enclosed (hidden, not wall) voxel."""
        ijk = np.floor((np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.origin) / self.voxel).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < self.enclosed.shape), axis=1)
        out = np.zeros(len(ijk), dtype=bool)
        out[ok] = self.enclosed[ijk[ok, 0], ijk[ok, 1], ijk[ok, 2]]
        return out

    def depth_at(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` mm, the (trilinear) depth at ``points (N, 3)``: 0 outside the volume."""
        return self._sample(self.depth, np.asarray(points, dtype=np.float64).reshape(-1, 3))

    def medial_offsets(self, points: np.ndarray, tangents: np.ndarray, *, step: float | None = None,
                       max_travel: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
        """``(offset (N, 3) mm, depth (N,) mm)``: from each point to the deepest point reached by climbing the
        depth in the plane normal to its unit ``tangent`` (steps of ``step``, default half a voxel, at most
        ``max_travel`` mm), and the depth there. Points outside the volume do not move (depth 0)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(tangents, dtype=np.float64).reshape(-1, 3)
        h = 0.5 * self.voxel if step is None else float(step)
        grads = [g.astype(np.float32) for g in np.gradient(self.depth)]
        m = p.copy()
        best = self.depth_at(m)
        active = np.flatnonzero(best > 0)
        for _ in range(max(int(max_travel / h), 1)):
            if active.size == 0:
                break
            q, ta = m[active], t[active]
            g = np.stack([self._sample(gi, q) for gi in grads], axis=1)
            g -= np.einsum("ij,ij->i", g, ta)[:, None] * ta
            norm = np.linalg.norm(g, axis=1)
            move = norm > 1e-6
            cand = q + np.where(move[:, None], g / np.maximum(norm, 1e-12)[:, None], 0.0) * h
            dc = self._sample(self.depth, cand)
            up = move & (dc > best[active] + 1e-3)
            m[active[up]] = cand[up]
            best[active[up]] = dc[up]
            active = active[up]
        return m - p, best
