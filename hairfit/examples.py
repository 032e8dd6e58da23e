"""Example-strand databases (Hu et al. 2014, §4): Super-Helix statics over the paper's reduced configurations.

One database fixes the hairstyle parameters (natural curvature ``κ1⁰``, stiffness ``k``, natural twist ``τ⁰``;
``κ2⁰ = 0``) and samples the remaining initial conditions: the root is the top of the boundary ``(0, R, 0)``,
``t(0)`` makes 80° with the top normal ``+y``, the material frame is rotated about ``t(0)`` by
``φ_i = 2π i / n_phi`` (``i = 0..n_phi-1``) and the length takes ``n_lengths`` evenly spaced values in
``[length_min, length_max]`` (100–400 mm). Example ``e = i_phi * n_lengths + i_length``.

Boundaries: strands up to ``long_length`` mm (default a quarter great circle, ``π R / 2``: they cannot reach
below the head's equator) collide with the sphere (scalp, Fig. 5c); longer ones with the sphere extruded
downward into a vertical cylinder (neck/shoulders/back, Fig. 5b).

:func:`grid_params` gives the paper's 18 databases (``κ1⁰ ∈ {0.01..0.06}`` × ``k ∈ {1.0, 1.5, 2.0}``).

Storage: one ``.npz`` per database (the cache format; arrays below plus ``params_json``), or, via
:func:`save_database` with a hair-file extension, the strands in that format (e.g. ``.hair``) plus a JSON
sidecar with the same name and suffix ``.json`` holding the parameters and the per-example arrays.
The cache (:func:`load_or_simulate`) keys files by a hash of the parameters and :data:`MODEL_VERSION`:
``<cache_dir>/superhelix-<key>.npz``; the default ``cache_dir`` is ``$HAIRBOOTH_CACHE/examples`` when that
variable is set, else ``~/.cache/hairbooth/examples``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hairfit.errors import HairFormatError, ParameterError
from hairfit.strands import StrandSet
from hairfit.superhelix import (
    CylinderBoundary,
    SphereBoundary,
    SuperHelixConfig,
    initial_frame,
    solve_statics,
)

__all__ = [
    "GRID_CURVATURES",
    "GRID_STIFFNESSES",
    "MODEL_VERSION",
    "DatabaseParams",
    "ExampleDatabase",
    "cache_path",
    "default_cache_dir",
    "grid_params",
    "load_database",
    "load_or_simulate",
    "save_database",
    "simulate_database",
]

log = logging.getLogger(__name__)

#: Bump when the simulation changes results, so cached databases are recomputed.
MODEL_VERSION = "superhelix-1"
#: The paper's natural curvatures κ1⁰ (1/mm) and stiffnesses k for the 18 databases.
GRID_CURVATURES: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04, 0.05, 0.06)
GRID_STIFFNESSES: tuple[float, ...] = (1.0, 1.5, 2.0)

_BOUNDARIES = ("auto", "sphere", "cylinder")


def _finite(name: str, value: object) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be a finite number, got {value!r}")
    return v


def _count(name: str, value: object, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < minimum:
        raise ParameterError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


@dataclass(frozen=True, slots=True)
class DatabaseParams:
    """Everything that determines one example database (and its cache key).

    Attributes:
        curvature: natural curvature ``κ1⁰``, 1/mm, ``[0, 0.2]`` (paper: 0.01..0.06).
        stiffness: ``k`` > 0 (paper: 1.0, 1.5, 2.0).
        twist: natural twist ``τ⁰``, 1/mm, ``|τ⁰| ≤ 0.1`` (paper: 0 or within ±0.03).
        n_phi: samples of the frame rotation ``φ ∈ [0, 2π)``. n_lengths: samples of the length.
        length_min, length_max: strand length range, mm (paper: 100–400).
        radius: boundary (head) radius, mm. theta_deg: angle between ``+y`` and ``t(0)``, degrees (80).
        boundary: ``"auto"`` (sphere up to ``long_length``, cylinder beyond), ``"sphere"`` or ``"cylinder"``.
        long_length: the auto switch, mm; ``None`` means ``π·radius/2``.
        n_elements, samples_per_element: Super-Helix discretization (see :mod:`hairfit.superhelix`).
        twist_weight, gravity_weight, collision_weight: ``A, B, D`` (paper: 0.6, 4.1e-5, 0.1).
    """

    curvature: float = 0.03
    stiffness: float = 1.0
    twist: float = 0.0
    n_phi: int = 16
    n_lengths: int = 16
    length_min: float = 100.0
    length_max: float = 400.0
    radius: float = 95.0
    theta_deg: float = 80.0
    boundary: str = "auto"
    long_length: float | None = None
    n_elements: int = 10
    samples_per_element: int = 8
    twist_weight: float = 0.6
    gravity_weight: float = 4.1e-5
    collision_weight: float = 0.1

    def __post_init__(self) -> None:
        curv = _finite("curvature", self.curvature)
        if not 0.0 <= curv <= 0.2:
            raise ParameterError(f"curvature must be in [0, 0.2] 1/mm, got {self.curvature!r}")
        if _finite("stiffness", self.stiffness) <= 0:
            raise ParameterError(f"stiffness must be > 0, got {self.stiffness!r}")
        if abs(_finite("twist", self.twist)) > 0.1:
            raise ParameterError(f"twist must be within ±0.1 1/mm, got {self.twist!r}")
        _count("n_phi", self.n_phi)
        _count("n_lengths", self.n_lengths)
        lo, hi = _finite("length_min", self.length_min), _finite("length_max", self.length_max)
        if lo <= 0:
            raise ParameterError(f"length_min must be a positive length in mm, got {self.length_min!r}")
        if hi < lo:
            raise ParameterError(f"length_max must be >= length_min ({lo:g} mm), got {self.length_max!r}")
        if hi > 5000:
            raise ParameterError(f"length_max must be at most 5000 mm, got {self.length_max!r}")
        if _finite("radius", self.radius) <= 0:
            raise ParameterError(f"radius must be a positive number of mm, got {self.radius!r}")
        if not 0.0 <= _finite("theta_deg", self.theta_deg) <= 180.0:
            raise ParameterError(f"theta_deg must be in [0, 180], got {self.theta_deg!r}")
        if self.boundary not in _BOUNDARIES:
            raise ParameterError(f"boundary must be one of {', '.join(_BOUNDARIES)}, got {self.boundary!r}")
        if self.long_length is not None and _finite("long_length", self.long_length) <= 0:
            raise ParameterError(f"long_length must be a positive number of mm, got {self.long_length!r}")
        _count("n_elements", self.n_elements)
        _count("samples_per_element", self.samples_per_element)
        for name in ("twist_weight", "gravity_weight", "collision_weight"):
            if _finite(name, getattr(self, name)) < 0:
                raise ParameterError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        # canonical types, so that equal values give equal keys (stiffness=1 and stiffness=1.0)
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type in ("float", "float | None") and v is not None:
                object.__setattr__(self, f.name, float(v))
            elif f.type == "int":
                object.__setattr__(self, f.name, int(v))

    # ------------------------------------------------------------------ derived
    @property
    def n_examples(self) -> int:
        return self.n_phi * self.n_lengths

    @property
    def switch_length(self) -> float:
        """Strands longer than this (mm) use the cylinder boundary in ``"auto"`` mode."""
        return float(self.long_length) if self.long_length is not None else math.pi * self.radius / 2.0

    def phis(self) -> np.ndarray:
        """``(n_phi,)`` float64 frame rotations, radians."""
        return 2.0 * np.pi * np.arange(self.n_phi) / self.n_phi

    def lengths(self) -> np.ndarray:
        """``(n_lengths,)`` float64 lengths, mm (``length_min`` alone when ``n_lengths == 1``)."""
        return np.linspace(self.length_min, self.length_max, self.n_lengths)

    def samples(self) -> tuple[np.ndarray, np.ndarray]:
        """``(phi (E,), length (E,))`` per example, ``e = i_phi * n_lengths + i_length``."""
        return np.repeat(self.phis(), self.n_lengths), np.tile(self.lengths(), self.n_phi)

    def config(self) -> SuperHelixConfig:
        return SuperHelixConfig(
            n_elements=self.n_elements,
            samples_per_element=self.samples_per_element,
            twist_weight=self.twist_weight,
            gravity_weight=self.gravity_weight,
            collision_weight=self.collision_weight,
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DatabaseParams:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ParameterError(f"unknown database parameter(s): {', '.join(unknown)}")
        return cls(**data)

    def key(self) -> str:
        """A stable 16-hex-digit hash of the parameters and :data:`MODEL_VERSION`."""
        canon = {k: (float(v) if isinstance(v, float) else v) for k, v in self.to_dict().items()}
        text = json.dumps({"model": MODEL_VERSION, "params": canon}, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def name(self) -> str:
        """A file-name stem such as ``k1.0_c0.03_t0``."""
        return f"k{self.stiffness:g}_c{self.curvature:g}_t{self.twist:g}".replace("-", "m")


def grid_params(*, twist: float = 0.0, **options: Any) -> list[DatabaseParams]:
    """The paper's 6 × 3 = 18 databases (curvature-major, then stiffness); ``options`` go to every one."""
    return [DatabaseParams(curvature=c, stiffness=k, twist=twist, **options) for c in GRID_CURVATURES for k in GRID_STIFFNESSES]


# ---------------------------------------------------------------------- the database
@dataclass(frozen=True, eq=False, slots=True)
class ExampleDatabase:
    """Simulated example strands with the parameters that made them.

    Attributes:
        params: the :class:`DatabaseParams`.
        strands: ``E`` strands of ``n_elements · samples_per_element + 1`` points each (float32 mm, root first).
        phi: ``(E,)`` frame rotation, radians. length: ``(E,)`` strand length, mm.
        q: ``(E, N, 3)`` float64 equilibrium ``(κ1, κ2, τ)`` per element, 1/mm.
        energy: ``(E,)`` final potential energy. penetration: ``(E,)`` deepest sample inside the boundary, mm.
        converged: ``(E,)`` bool. cylinder: ``(E,)`` bool, True where the cylinder boundary was used.
        seconds: wall-clock simulation time (0 when loaded).
    """

    params: DatabaseParams
    strands: StrandSet
    phi: np.ndarray
    length: np.ndarray
    q: np.ndarray
    energy: np.ndarray
    penetration: np.ndarray
    converged: np.ndarray
    cylinder: np.ndarray
    seconds: float = 0.0

    def __len__(self) -> int:
        return self.strands.n_strands

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "phi": self.phi,
            "length": self.length,
            "q": self.q,
            "energy": self.energy,
            "penetration": self.penetration,
            "converged": self.converged,
            "cylinder": self.cylinder,
        }


def simulate_database(params: DatabaseParams) -> ExampleDatabase:
    """Run the statics for every example of ``params`` (no cache; see :func:`load_or_simulate`)."""
    t0 = time.perf_counter()
    phi, length = params.samples()
    frame0 = initial_frame(phi, theta_deg=params.theta_deg)
    if params.boundary == "auto":
        cyl = length > params.switch_length
    else:
        cyl = np.full(length.shape, params.boundary == "cylinder")
    natural = np.array([params.curvature, 0.0, params.twist])
    cfg = params.config()
    n_pts = params.n_elements * params.samples_per_element + 1
    e_count = length.size
    pts = np.empty((e_count, n_pts, 3))
    q = np.empty((e_count, params.n_elements, 3))
    energy = np.empty(e_count)
    pen = np.empty(e_count)
    conv = np.empty(e_count, dtype=bool)
    for use_cyl in (False, True):
        idx = np.flatnonzero(cyl == use_cyl)
        if idx.size == 0:
            continue
        bnd = CylinderBoundary(params.radius) if use_cyl else SphereBoundary(params.radius)
        res = solve_statics(
            lengths=length[idx], frame0=frame0[idx], natural=natural, stiffness=params.stiffness, boundary=bnd, config=cfg
        )
        pts[idx], q[idx], energy[idx] = res.points, res.q, res.energy
        pen[idx], conv[idx] = res.parts["penetration"], res.converged
    seconds = time.perf_counter() - t0
    if not conv.all():
        log.warning("%s: %d of %d examples hit the iteration cap", params.name(), int((~conv).sum()), e_count)
    log.info("simulated %s: %d examples in %.2f s", params.name(), e_count, seconds)
    strands = StrandSet.from_counts(pts.reshape(-1, 3), np.full(e_count, n_pts))
    return ExampleDatabase(params, strands, phi, length, q, energy, pen, conv, cyl, seconds)


# ---------------------------------------------------------------------- storage
def _atomic_write(path: Path, write: Any, suffix: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _sidecar_path(path: Path) -> Path:
    return path.with_suffix(".json")


def save_database(db: ExampleDatabase, path: str | Path) -> list[Path]:
    """Write ``db``: ``.npz`` alone, or a hair file (format by extension) plus its ``.json`` sidecar. Returns the paths."""
    path = Path(path)
    if path.suffix.lower() == ".npz":

        def write_npz(tmp: Path) -> None:
            with tmp.open("wb") as fh:
                arrays: dict[str, np.ndarray] = {
                    "params_json": np.array(json.dumps(db.params.to_dict())),
                    "model": np.array(MODEL_VERSION),
                    "points": db.strands.points,
                    "offsets": db.strands.offsets,
                    **db.arrays(),
                }
                np.savez_compressed(fh, allow_pickle=False, **arrays)

        _atomic_write(path, write_npz, ".npz")
        return [path]
    from hairfit.formats import write_strands

    write_strands(path, db.strands)
    side = _sidecar_path(path)
    payload = {
        "model": MODEL_VERSION,
        "key": db.params.key(),
        "hair_file": path.name,
        "params": db.params.to_dict(),
        "examples": {k: np.asarray(v).tolist() for k, v in db.arrays().items()},
        "example_order": "e = i_phi * n_lengths + i_length",
    }
    _atomic_write(side, lambda tmp: tmp.write_text(json.dumps(payload, indent=1)), ".json")
    return [path, side]


def load_database(path: str | Path) -> ExampleDatabase:
    """Read a database written by :func:`save_database` (``.npz``, or hair file + ``.json`` sidecar)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    try:
        if path.suffix.lower() == ".npz":
            with np.load(path, allow_pickle=False) as z:
                params = DatabaseParams.from_dict(json.loads(str(z["params_json"])))
                strands = StrandSet(z["points"], z["offsets"])
                arrays = {k: z[k] for k in ("phi", "length", "q", "energy", "penetration", "converged", "cylinder")}
        else:
            from hairfit.formats import read_strands

            side = _sidecar_path(path)
            if not side.is_file():
                raise HairFormatError(path, f"missing the JSON sidecar {side.name}")
            meta = json.loads(side.read_text())
            params = DatabaseParams.from_dict(meta["params"])
            raw = read_strands(path)
            strands = StrandSet(raw.points, raw.offsets)  # formats may add default attributes (e.g. .hair thickness)
            ex = meta["examples"]
            arrays = {k: np.asarray(ex[k]) for k in ("phi", "length", "q", "energy", "penetration", "converged", "cylinder")}
    except (KeyError, ValueError, json.JSONDecodeError) as exc:
        if isinstance(exc, HairFormatError | ParameterError):
            raise
        raise HairFormatError(path, f"not an example database ({type(exc).__name__}: {exc})") from None
    if strands.n_strands != params.n_examples:
        raise HairFormatError(path, f"holds {strands.n_strands} strands, its parameters say {params.n_examples}")
    return ExampleDatabase(
        params,
        strands,
        arrays["phi"].astype(np.float64),
        arrays["length"].astype(np.float64),
        arrays["q"].astype(np.float64),
        arrays["energy"].astype(np.float64),
        arrays["penetration"].astype(np.float64),
        arrays["converged"].astype(bool),
        arrays["cylinder"].astype(bool),
    )


def default_cache_dir() -> Path:
    """``$HAIRBOOTH_CACHE/examples`` if the variable is set, else ``~/.cache/hairbooth/examples``."""
    root = os.environ.get("HAIRBOOTH_CACHE")
    return Path(root) / "examples" if root else Path.home() / ".cache" / "hairbooth" / "examples"


def cache_path(params: DatabaseParams, cache_dir: str | Path | None = None) -> Path:
    """Where :func:`load_or_simulate` keeps ``params``' database."""
    return Path(cache_dir if cache_dir is not None else default_cache_dir()) / f"superhelix-{params.key()}.npz"


def load_or_simulate(
    params: DatabaseParams, *, cache_dir: str | Path | None = None, use_cache: bool = True
) -> tuple[ExampleDatabase, bool]:
    """The database for ``params``, simulated at most once per cache. Returns ``(db, from_cache)``.

    A cache file that cannot be read (truncated, older layout) is simulated again and overwritten.
    """
    path = cache_path(params, cache_dir)
    if use_cache and path.is_file():
        try:
            db = load_database(path)
            if db.params == params:
                log.info("example database %s from cache %s", params.name(), path)
                return db, True
        except (HairFormatError, ParameterError, OSError) as exc:
            log.warning("ignoring unreadable cache file %s: %s", path, exc)
    db = simulate_database(params)
    if use_cache:
        save_database(db, path)
    return db, False
