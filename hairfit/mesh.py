"""Triangle meshes (head, scalp, body) with PLY and OBJ I/O, and point-to-surface distances.

Vertices are in mm in the project world frame. Optional per-vertex scalar labels (for example
``scalp``: 1 on the scalp region, 0 elsewhere) travel as extra PLY vertex properties.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from hairfit.errors import HairFormatError, StrandError
from hairfit.ply import PlyElement, read_ply, write_ply

__all__ = ["TriangleMesh", "closest_on_triangles", "read_mesh", "surface_distance", "write_mesh"]


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """``vertices`` ``(V, 3)`` float32 mm, ``faces`` ``(F, 3)`` int64, ``vertex_labels`` name → ``(V,)`` array."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_labels: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float32)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
            raise StrandError(f"mesh vertices must be finite with shape (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise StrandError(f"mesh faces must have shape (F, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise StrandError("mesh faces index vertices out of range")
        for name, lab in self.vertex_labels.items():
            if np.asarray(lab).shape != (v.shape[0],):
                raise StrandError(f"vertex label {name!r} must have one value per vertex")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    def face_normals(self) -> np.ndarray:
        """``(F, 3)`` unit normals (right-hand rule over the face's vertex order)."""
        tri = self.vertices[self.faces].astype(np.float64)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def face_areas(self) -> np.ndarray:
        tri = self.vertices[self.faces].astype(np.float64)
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    def submesh(self, face_mask: np.ndarray) -> TriangleMesh:
        """The faces selected by a boolean mask, with unused vertices dropped."""
        faces = self.faces[face_mask]
        used, inverse = np.unique(faces, return_inverse=True)
        labels = {k: np.asarray(v)[used] for k, v in self.vertex_labels.items()}
        return TriangleMesh(self.vertices[used], inverse.reshape(-1, 3), labels)

    def sample_surface(self, spacing: float, *, rng: np.random.Generator | None = None) -> np.ndarray:
        """Points covering the surface with about one point per ``spacing``² of area (area-uniform)."""
        rng = rng or np.random.default_rng(0)
        areas = self.face_areas()
        n = max(int(np.ceil(areas.sum() / spacing**2)), 1)
        face = rng.choice(areas.size, size=n, p=areas / areas.sum())
        u, v = rng.random(n), rng.random(n)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        tri = self.vertices[self.faces[face]].astype(np.float64)
        return tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])


def surface_distance(mesh: TriangleMesh, points: np.ndarray, *, candidates: int = 8) -> np.ndarray:
    """Unsigned distance (mm) from each point to the mesh surface, exact point-to-triangle.

    Candidate triangles are the ``candidates`` nearest by centroid, widened by a bound on triangle size
    so the true nearest triangle is always among those examined.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = mesh.vertices[mesh.faces].astype(np.float64)
    centroid = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centroid[:, None], axis=2).max(axis=1)
    tree = cKDTree(centroid)
    k = min(candidates, len(centroid))
    d_c, idx = tree.query(pts, k=k)
    idx = idx.reshape(len(pts), k)
    best = _point_triangle_distance(pts[:, None, :], tri[idx]).min(axis=1)
    # any triangle whose centroid is within best + max radius could be closer: re-check those points
    rmax = radius.max()
    d_c = np.asarray(d_c).reshape(len(pts), k)
    unsure = np.flatnonzero(d_c[:, -1] < best + rmax) if k < len(centroid) else np.array([], dtype=int)
    if unsure.size:
        near = tree.query_ball_point(pts[unsure], best[unsure] + rmax)
        for row, cand in zip(unsure, near, strict=True):  # only points near large triangles; few
            cand = np.asarray(cand, dtype=np.int64)
            if cand.size:
                best[row] = min(best[row], _point_triangle_distance(pts[row][None, None], tri[cand][None]).min())
    return best


def closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Closest points on triangles ``tri (..., 3, 3)`` to points ``p (..., 3)`` (Ericson's region tests), mm."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = va + vb + vc
        q = a + ab * (vb / denom)[..., None] + ac * (vc / denom)[..., None]  # interior
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    q = np.where(((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0))[..., None], b + t_bc[..., None] * (c - b), q)
    q = np.where(((vb <= 0) & (d2 >= 0) & (d6 <= 0))[..., None], a + t_ac[..., None] * ac, q)
    q = np.where(((vc <= 0) & (d1 >= 0) & (d3 <= 0))[..., None], a + t_ab[..., None] * ab, q)
    q = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, q)
    q = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, q)
    return np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, q)


def _point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distance from points ``p (..., 3)`` to triangles ``tri (..., 3, 3)``."""
    return np.linalg.norm(p - closest_on_triangles(p, tri), axis=-1)


def write_mesh(path: str | Path, mesh: TriangleMesh, *, binary: bool = True) -> None:
    """Write ``.ply`` (with vertex labels as properties) or ``.obj`` (labels dropped)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        props = {"x": mesh.vertices[:, 0], "y": mesh.vertices[:, 1], "z": mesh.vertices[:, 2]}
        props.update({k: np.asarray(v) for k, v in mesh.vertex_labels.items()})
        faces = PlyElement("face", {"vertex_indices": mesh.faces.astype(np.int32)})
        write_ply(path, [PlyElement("vertex", props), faces], binary=binary, comments=["hairbooth mesh, mm, +y up"])
    elif suffix == ".obj":
        lines = ["# hairbooth mesh, mm, +y up"]
        lines += [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in mesh.vertices]
        lines += [f"f {a} {b} {c}" for a, b, c in mesh.faces + 1]
        path.write_text("\n".join(lines) + "\n")
    else:
        raise HairFormatError(path, f"unknown mesh extension {suffix!r} (use .ply or .obj)")


def read_mesh(path: str | Path) -> TriangleMesh:
    """Read a triangle mesh from ``.ply`` or ``.obj`` (polygons are fanned into triangles)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        el, _ = read_ply(path)
        if "vertex" not in el or "face" not in el:
            raise HairFormatError(path, "mesh PLY needs 'vertex' and 'face' elements")
        vert = el["vertex"]
        if not all(k in vert for k in "xyz"):
            raise HairFormatError(path, "mesh PLY vertices lack x y z")
        key = "vertex_indices" if "vertex_indices" in el["face"] else "vertex_index"
        if key not in el["face"]:
            raise HairFormatError(path, "mesh PLY faces lack vertex_indices")
        faces = _triangulate(path, el["face"][key])
        labels = {k: v for k, v in vert.items() if k not in ("x", "y", "z") and v.ndim == 1}
        verts = np.stack([vert["x"], vert["y"], vert["z"]], axis=1)
    elif suffix == ".obj":
        verts_l, faces_l = [], []
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            w = line.split()
            if not w:
                continue
            try:
                if w[0] == "v":
                    verts_l.append([float(x) for x in w[1:4]])
                elif w[0] == "f":
                    idx = [int(x.split("/")[0]) for x in w[1:]]
                    faces_l.append([i - 1 if i > 0 else len(verts_l) + i for i in idx])
            except ValueError as exc:
                raise HairFormatError(path, f"line {n}: malformed OBJ record") from exc
        verts = np.asarray(verts_l, dtype=np.float64).reshape(-1, 3)
        arr = np.empty(len(faces_l), dtype=object)
        arr[:] = [np.asarray(f) for f in faces_l]
        faces = _triangulate(path, arr)
        labels = {}
    else:
        raise HairFormatError(path, f"unknown mesh extension {suffix!r} (use .ply or .obj)")
    try:
        return TriangleMesh(verts, faces, labels)
    except StrandError as exc:
        raise HairFormatError(path, str(exc)) from exc


def _triangulate(path: Path, faces: np.ndarray) -> np.ndarray:
    if faces.dtype != object:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] < 3:
            raise HairFormatError(path, "faces need at least 3 vertices")
        k = faces.shape[1]
        return np.concatenate([faces[:, [0, i, i + 1]] for i in range(1, k - 1)]) if k > 3 else faces.astype(np.int64)
    tris: list[list[int]] = []
    for f in faces:
        if len(f) < 3:
            raise HairFormatError(path, "a face has fewer than 3 vertices")
        tris.extend([f[0], f[i], f[i + 1]] for i in range(1, len(f) - 1))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)
