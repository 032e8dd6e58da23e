"""The oriented hair point cloud: positions, sign-free unit orientations and a confidence per point.

PLY layout (the convention other hair tools use): ``vertex`` element with ``x y z`` (mm, project world
frame), the orientation in ``nx ny nz`` (a line direction: ``v`` and ``-v`` mean the same) and an optional
``confidence`` float property. Binary little-endian by default; ASCII and big-endian files are read too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hairfit.errors import HairFormatError, StrandError
from hairfit.ply import PlyElement, read_ply, write_ply

__all__ = ["OrientedCloud", "read_cloud", "write_cloud"]


@dataclass(frozen=True, eq=False, slots=True)
class OrientedCloud:
    """Points with line orientations.

    Attributes:
        points: ``(N, 3)`` float32 positions, mm.
        orientations: ``(N, 3)`` float32 unit vectors (sign-free line directions).
        confidence: optional ``(N,)`` float32, larger is more reliable (recon uses [0, 1]).
    """

    points: np.ndarray
    orientations: np.ndarray
    confidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        p = np.ascontiguousarray(self.points, dtype=np.float32)
        o = np.ascontiguousarray(self.orientations, dtype=np.float32)
        if p.ndim != 2 or p.shape[1] != 3:
            raise StrandError(f"cloud points must have shape (N, 3), got {p.shape}")
        if o.shape != p.shape:
            raise StrandError(f"cloud orientations must have shape {p.shape}, got {o.shape}")
        if not (np.isfinite(p).all() and np.isfinite(o).all()):
            raise StrandError("cloud holds NaN or infinite values")
        norm = np.linalg.norm(o, axis=1)
        if p.shape[0] and (norm < 1e-6).any():
            raise StrandError(f"cloud has {int((norm < 1e-6).sum())} zero-length orientations")
        o = (o / norm[:, None]).astype(np.float32) if p.shape[0] else o
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "orientations", o)
        if self.confidence is not None:
            c = np.ascontiguousarray(self.confidence, dtype=np.float32)
            if c.shape != (p.shape[0],) or not np.isfinite(c).all():
                raise StrandError(f"cloud confidence must be finite with shape ({p.shape[0]},), got {c.shape}")
            object.__setattr__(self, "confidence", c)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def select(self, which: np.ndarray) -> OrientedCloud:
        """Points chosen by a boolean mask or integer indices."""
        conf = None if self.confidence is None else self.confidence[which]
        return OrientedCloud(self.points[which], self.orientations[which], conf)

    @staticmethod
    def concatenate(clouds: list[OrientedCloud]) -> OrientedCloud:
        conf = None
        if clouds and all(c.confidence is not None for c in clouds):
            conf = np.concatenate([c.confidence for c in clouds])
        return OrientedCloud(np.concatenate([c.points for c in clouds]), np.concatenate([c.orientations for c in clouds]), conf)


def write_cloud(path: str | Path, cloud: OrientedCloud, *, binary: bool = True) -> None:
    props = {
        "x": cloud.points[:, 0], "y": cloud.points[:, 1], "z": cloud.points[:, 2],
        "nx": cloud.orientations[:, 0], "ny": cloud.orientations[:, 1], "nz": cloud.orientations[:, 2],
    }  # fmt: skip
    if cloud.confidence is not None:
        props["confidence"] = cloud.confidence
    write_ply(path, [PlyElement("vertex", props)], binary=binary, comments=["hairbooth oriented cloud, mm, +y up"])


def read_cloud(path: str | Path) -> OrientedCloud:
    """Read an oriented cloud PLY; orientation from ``nx ny nz`` (required)."""
    path = Path(path)
    elements, _ = read_ply(path)
    vert = elements.get("vertex")
    if vert is None:
        raise HairFormatError(path, "PLY has no 'vertex' element")
    missing = [k for k in ("x", "y", "z", "nx", "ny", "nz") if k not in vert]
    if missing:
        raise HairFormatError(path, f"cloud PLY lacks vertex properties {', '.join(missing)} (orientation goes in nx ny nz)")
    pts = np.stack([vert["x"], vert["y"], vert["z"]], axis=1)
    ori = np.stack([vert["nx"], vert["ny"], vert["nz"]], axis=1)
    try:
        return OrientedCloud(pts, ori, vert.get("confidence"))
    except StrandError as exc:
        raise HairFormatError(path, str(exc)) from exc
