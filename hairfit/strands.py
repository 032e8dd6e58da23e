"""The strand-set container: many polylines stored as one flat point array.

World frame (fixed for the whole project): millimetres, +y up (gravity is -y), origin at the head
centre, +z toward the face, +x toward the subject's left. Every array of positions in hairbooth is in
this frame unless its name or docstring says otherwise.

A :class:`StrandSet` keeps all points of all strands in one ``(P, 3)`` float32 array and the strand
boundaries in an ``(S + 1,)`` int64 ``offsets`` array (strand ``i`` is ``points[offsets[i]:offsets[i+1]]``,
``offsets[0] == 0`` and ``offsets[-1] == P``). Every operation here is vectorized over the flat arrays;
nothing loops over points in Python.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from hairfit._kernels import arclength_kernel, resample_kernel, tangents_kernel
from hairfit.errors import StrandError

__all__ = ["StrandSet"]


def _as_float32(name: str, array: object, shape_tail: tuple[int, ...], n: int) -> np.ndarray:
    arr = np.asarray(array)
    if arr.dtype.kind not in "fiu":
        raise StrandError(f"{name} must be numeric, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if not arr.flags.writeable:
        # read-only views of file buffers: own the data (and export the plain 'f' buffer format that
        # consumers such as USD's Vt arrays require, rather than '=f')
        arr = arr.copy()
    if arr.shape != (n, *shape_tail):
        want = ", ".join(str(d) for d in (n, *shape_tail))
        raise StrandError(f"{name} must have shape ({want}), got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr.reshape(n, -1)).all(axis=1))[0])
        raise StrandError(f"{name} holds NaN or infinite values (first at point {bad})")
    return arr


@dataclass(frozen=True, eq=False, slots=True)
class StrandSet:
    """A set of hair strands (polylines) in millimetres.

    Attributes:
        points: ``(P, 3)`` float32, every strand's points, root first, strand after strand.
        offsets: ``(S + 1,)`` int64, strand ``i`` owns ``points[offsets[i]:offsets[i + 1]]``.
        thickness: optional ``(P,)`` float32 per-point thickness (diameter, mm).
        transparency: optional ``(P,)`` float32 per-point transparency in [0, 1].
        color: optional ``(P, 3)`` float32 per-point linear RGB in [0, 1].

    Every strand has at least one point (a one-point strand is a bare root, as USC-HairSalon files
    contain). Construction validates shapes, dtypes and finiteness and raises :class:`StrandError`.
    """

    points: np.ndarray
    offsets: np.ndarray
    thickness: np.ndarray | None = None
    transparency: np.ndarray | None = None
    color: np.ndarray | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise StrandError(f"points must have shape (P, 3), got {pts.shape}")
        n = pts.shape[0]
        object.__setattr__(self, "points", _as_float32("points", pts, (3,), n))
        off = np.asarray(self.offsets)
        if off.ndim != 1 or off.size < 1 or off.dtype.kind not in "iu":
            raise StrandError(f"offsets must be a 1-D integer array of S + 1 entries, got {off.dtype}{off.shape}")
        off = np.ascontiguousarray(off, dtype=np.int64)
        if off[0] != 0 or off[-1] != n:
            raise StrandError(f"offsets must start at 0 and end at the point count {n}, got {off[0]}..{off[-1]}")
        counts = np.diff(off)
        if (counts <= 0).any():
            bad = int(np.flatnonzero(counts <= 0)[0])
            raise StrandError(f"strand {bad} is empty (every strand needs at least one point)")
        object.__setattr__(self, "offsets", off)
        for name, tail in (("thickness", ()), ("transparency", ()), ("color", (3,))):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _as_float32(name, value, tail, n))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_counts(cls, points: np.ndarray, counts: Sequence[int] | np.ndarray, **attrs: np.ndarray | None) -> StrandSet:
        """Build from flat points and per-strand point counts."""
        counts = np.asarray(counts, dtype=np.int64)
        offsets = np.zeros(counts.size + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        return cls(points, offsets, **attrs)

    @classmethod
    def from_list(cls, strands: Iterable[np.ndarray]) -> StrandSet:
        """Build from an iterable of ``(n_i, 3)`` arrays (convenient for tests and small sets)."""
        arrays = [np.asarray(s, dtype=np.float32).reshape(-1, 3) for s in strands]
        if not arrays:
            return cls.empty()
        return cls.from_counts(np.concatenate(arrays), [a.shape[0] for a in arrays])

    @classmethod
    def empty(cls) -> StrandSet:
        return cls(np.zeros((0, 3), np.float32), np.zeros(1, np.int64))

    # ------------------------------------------------------------------ sizes and access
    @property
    def n_strands(self) -> int:
        return int(self.offsets.size - 1)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    def __len__(self) -> int:
        return self.n_strands

    @property
    def counts(self) -> np.ndarray:
        """``(S,)`` int64 points per strand."""
        return np.diff(self.offsets)

    @property
    def strand_index(self) -> np.ndarray:
        """``(P,)`` int64: the strand each point belongs to."""
        return np.repeat(np.arange(self.n_strands, dtype=np.int64), self.counts)

    def strand(self, i: int) -> np.ndarray:
        """Points ``(n_i, 3)`` of strand ``i`` (a view)."""
        if not -self.n_strands <= i < self.n_strands:
            raise IndexError(f"strand {i} out of range for {self.n_strands} strands")
        i %= self.n_strands
        return self.points[self.offsets[i] : self.offsets[i + 1]]

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(self.n_strands):
            yield self.points[self.offsets[i] : self.offsets[i + 1]]

    @property
    def roots(self) -> np.ndarray:
        """``(S, 3)`` first point of each strand."""
        return self.points[self.offsets[:-1]]

    @property
    def tips(self) -> np.ndarray:
        """``(S, 3)`` last point of each strand."""
        return self.points[self.offsets[1:] - 1]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box ``(min, max)`` of all points, mm."""
        if self.n_points == 0:
            raise StrandError("an empty strand set has no bounds")
        return self.points.min(axis=0), self.points.max(axis=0)

    def _attrs(self) -> dict[str, np.ndarray | None]:
        return {"thickness": self.thickness, "transparency": self.transparency, "color": self.color}

    def equals(self, other: StrandSet, *, atol: float = 0.0) -> bool:
        """Same strand structure and points (within ``atol`` mm); attributes compared when present."""
        if not np.array_equal(self.offsets, other.offsets):
            return False
        if not np.allclose(self.points, other.points, atol=atol, rtol=0):
            return False
        for name, mine in self._attrs().items():
            theirs = getattr(other, name)
            if (mine is None) != (theirs is None):
                return False
            if mine is not None and not np.allclose(mine, theirs, atol=max(atol, 1e-6), rtol=0):
                return False
        return True

    # ------------------------------------------------------------------ geometry
    def segment_vectors(self) -> np.ndarray:
        """``(P - S, 3)`` float64 edge vectors of all strands, strand after strand."""
        d = np.diff(self.points.astype(np.float64), axis=0)
        return d[self._segment_mask()]

    def _segment_mask(self) -> np.ndarray:
        """Boolean mask over ``diff(points)`` keeping edges inside a strand (dropping the jumps)."""
        mask = np.ones(max(self.n_points - 1, 0), dtype=bool)
        jumps = self.offsets[1:-1] - 1
        mask[jumps] = False
        return mask

    def segment_lengths(self) -> np.ndarray:
        """``(P - S,)`` float64 edge lengths, mm."""
        return np.linalg.norm(self.segment_vectors(), axis=1)

    def lengths(self) -> np.ndarray:
        """``(S,)`` float64 arc length of each strand, mm."""
        seg = self.segment_lengths()
        out = np.zeros(self.n_strands)
        seg_strand = np.repeat(np.arange(self.n_strands), self.counts - 1)
        np.add.at(out, seg_strand, seg)
        return out

    def arclength(self) -> np.ndarray:
        """``(P,)`` float64 arc length from the strand's root to each point, mm."""
        return arclength_kernel(self.points, self.offsets)

    def window_indices(self, back: int, ahead: int) -> np.ndarray:
        """``(M,)`` int64 indices ``i`` of the points whose strand also holds points ``i − back`` and
        ``i + ahead`` (windows of samples along one strand, e.g. for chord-based curvature)."""
        i = np.arange(back, max(self.n_points - ahead, back))
        sid = self.strand_index
        return i[(sid[i - back] == sid[i]) & (sid[i + ahead] == sid[i])]

    def tangents(self) -> np.ndarray:
        """``(P, 3)`` float32 unit tangents (root → tip), central differences inside a strand.

        One-point strands get a zero tangent. Repeated points take the direction of the chord.
        """
        return tangents_kernel(self.points, self.offsets)

    def curvature(self) -> np.ndarray:
        """``(P,)`` float64 discrete curvature, 1/mm (0 at strand ends).

        At an interior vertex with incoming edge ``e0`` and outgoing ``e1`` the turning angle ``θ`` is
        spread over the mean edge length: ``κ = 2 tan(θ/2) / ((|e0| + |e1|) / 2)`` (the discrete elastic
        rods form), which converges to ``1/R`` on a circle of radius ``R``.
        """
        kappa = np.zeros(self.n_points)
        interior, e0, e1 = self._interior_edges()
        if interior.size:
            l0 = np.linalg.norm(e0, axis=1)
            l1 = np.linalg.norm(e1, axis=1)
            cross = np.linalg.norm(np.cross(e0, e1), axis=1)
            dot = np.einsum("ij,ij->i", e0, e1)
            theta = np.arctan2(cross, dot)
            with np.errstate(invalid="ignore", divide="ignore"):
                k = 2.0 * np.tan(np.minimum(theta, np.pi * 0.999) / 2.0) / ((l0 + l1) / 2.0)
            kappa[interior] = np.where(np.isfinite(k), k, 0.0)
        return kappa

    def torsion(self) -> np.ndarray:
        """``(P,)`` float64 discrete signed torsion, 1/mm (0 where undefined).

        For the edge between two interior vertices, the signed angle between the binormals at the two
        vertices (about the edge direction) divided by the edge length; each point takes the torsion of
        the edge that leaves it. Straight stretches (no binormal) get 0.
        """
        tau = np.zeros(self.n_points)
        interior, e0, e1 = self._interior_edges()
        if interior.size < 2:
            return tau
        b = np.cross(e0, e1)
        bn = np.linalg.norm(b, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            b = np.where(bn > 1e-12, b / bn, np.nan)
        # consecutive interior vertices i, i+1 in the same strand share the edge e1[i] == e0[i+1]
        same = interior[1:] == interior[:-1] + 1
        seg_end = np.repeat(self.offsets[1:] - 1, self.counts)[interior[:-1]]
        same &= interior[1:] <= seg_end
        ii = np.flatnonzero(same)
        edge = e1[ii]
        elen = np.linalg.norm(edge, axis=1)
        b0, b1 = b[ii], b[ii + 1]
        sin = np.einsum("ij,ij->i", np.cross(b0, b1), edge / elen[:, None])
        cos = np.einsum("ij,ij->i", b0, b1)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.arctan2(sin, cos) / elen
        tau[interior[ii]] = np.where(np.isfinite(t), t, 0.0)
        return tau

    def _interior_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = self.points.astype(np.float64)
        is_end = np.zeros(self.n_points, dtype=bool)
        is_end[self.offsets[:-1]] = True
        is_end[self.offsets[1:] - 1] = True
        interior = np.flatnonzero(~is_end)
        return interior, p[interior] - p[interior - 1], p[interior + 1] - p[interior]

    # ------------------------------------------------------------------ resampling
    def resample(self, n: int | None = None, *, spacing: float | None = None) -> StrandSet:
        """Resample every strand uniformly in arc length.

        Give either ``n`` (points per strand, ≥ 2) or ``spacing`` (target edge length in mm; each strand
        gets ``max(2, ceil(L / spacing) + 1)`` points so its edges are at most ``spacing`` long).
        Roots and tips are kept exactly. One-point and zero-length strands become ``n`` copies of their
        root. Per-point attributes are interpolated linearly.
        """
        if (n is None) == (spacing is None):
            raise StrandError("resample needs exactly one of n or spacing")
        lengths = self.lengths()
        if n is not None:
            if int(n) < 2:
                raise StrandError(f"resample needs n >= 2 points per strand, got {n}")
            new_counts = np.full(self.n_strands, int(n), dtype=np.int64)
        else:
            assert spacing is not None  # exactly one of n and spacing, checked above
            if not np.isfinite(spacing) or spacing <= 0:
                raise StrandError(f"resample spacing must be a positive number of mm, got {spacing}")
            new_counts = np.maximum(2, np.ceil(lengths / spacing).astype(np.int64) + 1)
        return self.resample_counts(new_counts)

    def resample_counts(self, new_counts: np.ndarray) -> StrandSet:
        """Resample strand ``i`` to ``new_counts[i]`` points (≥ 2) evenly spaced in arc length."""
        new_counts = np.asarray(new_counts, dtype=np.int64)
        if new_counts.shape != (self.n_strands,) or (new_counts < 2).any():
            raise StrandError("resample_counts needs one count >= 2 per strand")
        if self.n_strands == 0:
            return StrandSet.empty()
        new_off = np.zeros(self.n_strands + 1, dtype=np.int64)
        np.cumsum(new_counts, out=new_off[1:])
        s_local = self.arclength()
        attrs = self._attrs()
        columns = [self.points.astype(np.float64)]
        columns += [v.reshape(self.n_points, -1).astype(np.float64) for v in attrs.values() if v is not None]
        stacked = np.ascontiguousarray(np.concatenate(columns, axis=1))
        out = resample_kernel(stacked, self.offsets, s_local, new_off)
        new_attrs: dict[str, np.ndarray | None] = {}
        col = 3
        for name, v in attrs.items():
            if v is None:
                new_attrs[name] = None
                continue
            width = 1 if v.ndim == 1 else v.shape[1]
            new_attrs[name] = out[:, col] if v.ndim == 1 else out[:, col : col + width]
            col += width
        return StrandSet(out[:, :3], new_off, **new_attrs)

    # ------------------------------------------------------------------ transforms and selection
    def transform(
        self, rotation: np.ndarray | None = None, translation: np.ndarray | None = None, *, scale: float = 1.0
    ) -> StrandSet:
        """Apply ``p' = scale * R p + t`` to every point (``R`` a 3×3 rotation, ``t`` in mm)."""
        p = self.points.astype(np.float64)
        if rotation is not None:
            r = np.asarray(rotation, dtype=np.float64)
            if r.shape != (3, 3):
                raise StrandError(f"rotation must be 3x3, got {r.shape}")
            if not np.allclose(r @ r.T, np.eye(3), atol=1e-5) or np.linalg.det(r) < 0:
                raise StrandError("rotation must be a proper orthonormal matrix (det +1)")
            p = p @ r.T
        p = p * float(scale)
        if translation is not None:
            t = np.asarray(translation, dtype=np.float64).reshape(3)
            p = p + t
        return StrandSet(p, self.offsets, **self._attrs())

    def select(self, which: np.ndarray | Sequence[int] | slice) -> StrandSet:
        """Strands chosen by a boolean mask over strands, integer indices (any order) or a slice."""
        idx = np.arange(self.n_strands)[which] if isinstance(which, slice) else np.asarray(which)
        if idx.dtype == bool:
            if idx.shape != (self.n_strands,):
                raise StrandError(f"mask must have one entry per strand ({self.n_strands}), got {idx.shape}")
            idx = np.flatnonzero(idx)
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < -self.n_strands or idx.max() >= self.n_strands):
            raise StrandError(f"strand index out of range for {self.n_strands} strands")
        idx %= max(self.n_strands, 1)
        counts = self.counts[idx]
        start = self.offsets[idx]
        point_idx = np.repeat(start - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(counts.sum())
        attrs = {name: (None if v is None else v[point_idx]) for name, v in self._attrs().items()}
        return StrandSet.from_counts(self.points[point_idx], counts, **attrs)

    @staticmethod
    def concatenate(sets: Sequence[StrandSet]) -> StrandSet:
        """One set holding the strands of all ``sets`` in order. An attribute is kept only if every set has it."""
        sets = list(sets)
        if not sets:
            return StrandSet.empty()
        counts = np.concatenate([s.counts for s in sets])
        attrs: dict[str, np.ndarray | None] = {}
        for name in ("thickness", "transparency", "color"):
            vals = [getattr(s, name) for s in sets]
            attrs[name] = np.concatenate(vals) if all(v is not None for v in vals) else None
        return StrandSet.from_counts(np.concatenate([s.points for s in sets]), counts, **attrs)

    def chunks(self, max_points: int) -> Iterator[StrandSet]:
        """Split into consecutive sets of whole strands with at most ``max_points`` points each.

        A single strand longer than ``max_points`` forms a chunk of its own.
        """
        if max_points < 1:
            raise StrandError(f"max_points must be >= 1, got {max_points}")
        start = 0
        ends = self.offsets[1:]
        while start < self.n_strands:
            limit = self.offsets[start] + max_points
            stop = int(np.searchsorted(ends, limit, side="right"))
            stop = max(stop, start + 1)
            yield self.select(slice(start, stop))
            start = stop

    def with_attributes(self, **attrs: np.ndarray | None) -> StrandSet:
        """A copy with some per-point attributes replaced (pass ``None`` to drop one)."""
        merged = self._attrs()
        for name, value in attrs.items():
            if name not in merged:
                raise StrandError(f"unknown strand attribute {name!r}")
            merged[name] = value
        return StrandSet(self.points, self.offsets, **merged)

    def __repr__(self) -> str:
        extra = [n for n, v in self._attrs().items() if v is not None]
        return f"StrandSet({self.n_strands} strands, {self.n_points} points" + (f", {'+'.join(extra)}" if extra else "") + ")"
