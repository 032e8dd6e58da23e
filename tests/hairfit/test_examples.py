"""Example-strand databases: parameters, sampling grid, cache, storage, preview (hairfit.examples, hairfit.simpreview)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from hairfit import examples
from hairfit.errors import HairFormatError, ParameterError
from hairfit.examples import (
    DatabaseParams,
    cache_path,
    default_cache_dir,
    grid_params,
    load_database,
    load_or_simulate,
    save_database,
    simulate_database,
)
from hairfit.simpreview import render_contact_sheet, save_preview

SMALL = {"n_phi": 3, "n_lengths": 3, "n_elements": 5}


@pytest.fixture(scope="module")
def small_db() -> examples.ExampleDatabase:
    return simulate_database(DatabaseParams(curvature=0.05, stiffness=1.5, **SMALL))


# ----------------------------------------------------------------------------- parameters
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("curvature", float("nan")),
        ("curvature", -0.01),
        ("stiffness", 0.0),
        ("stiffness", -1.0),
        ("twist", float("inf")),
        ("twist", 0.5),
        ("n_phi", 0),
        ("n_lengths", 2.5),
        ("length_min", -100.0),
        ("length_max", 50.0),
        ("radius", 0.0),
        ("boundary", "cube"),
        ("n_elements", 0),
        ("collision_weight", -1.0),
    ],
)
def test_out_of_range_parameters_name_the_parameter(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=field):
        DatabaseParams(**{field: value})


def test_grid_is_the_papers_18_databases() -> None:
    grid = grid_params(n_phi=4)
    assert len(grid) == 18
    assert sorted({p.curvature for p in grid}) == [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]
    assert sorted({p.stiffness for p in grid}) == [1.0, 1.5, 2.0]
    assert all(p.twist == 0.0 and p.n_phi == 4 for p in grid)
    assert len({p.key() for p in grid}) == 18 and len({p.name() for p in grid}) == 18
    assert {p.twist for p in grid_params(twist=-0.02)} == {-0.02}


def test_key_is_stable_and_depends_on_every_parameter() -> None:
    p = DatabaseParams()
    assert p.key() == DatabaseParams().key() == DatabaseParams.from_dict(p.to_dict()).key()
    changed = [DatabaseParams(curvature=0.031), DatabaseParams(stiffness=1.5), DatabaseParams(twist=0.01),
               DatabaseParams(n_phi=8), DatabaseParams(radius=90.0), DatabaseParams(n_elements=12)]  # fmt: skip
    assert len({c.key() for c in changed} | {p.key()}) == len(changed) + 1
    assert DatabaseParams(stiffness=1, n_phi=np.int64(16)).key() == DatabaseParams(stiffness=1.0).key()


def test_samples_cover_phi_and_length_uniformly() -> None:
    p = DatabaseParams(n_phi=16, n_lengths=16)
    phi, length = p.samples()
    assert phi.shape == length.shape == (256,)
    np.testing.assert_allclose(np.unique(phi), np.arange(16) * 2 * np.pi / 16)
    np.testing.assert_allclose(np.unique(length), np.linspace(100, 400, 16))
    assert phi[17] == phi[16] and length[17] == length[1]  # e = i_phi * n_lengths + i_length
    assert p.switch_length == pytest.approx(math.pi * 95 / 2)


# ----------------------------------------------------------------------------- simulation
def test_small_database_physics_and_layout(small_db: examples.ExampleDatabase) -> None:
    db = small_db
    p = db.params
    assert len(db) == 9 and db.strands.counts.tolist() == [5 * 8 + 1] * 9
    np.testing.assert_allclose(db.strands.roots, np.tile([0.0, 95.0, 0.0], (9, 1)), atol=1e-5)
    np.testing.assert_allclose(db.strands.lengths(), db.length, rtol=0.01)  # polyline of an arc-length-exact model
    assert db.converged.all()
    assert db.penetration.max() < 0.5
    np.testing.assert_array_equal(db.cylinder, db.length > p.switch_length)
    # the initial tangent is 80° from +y
    t0 = db.strands.tangents()[db.strands.offsets[:-1]]
    assert np.degrees(np.arccos(t0[:, 1])).mean() == pytest.approx(80.0, abs=3.0)
    # different φ, same length: different strands
    a, b = db.strands.strand(0), db.strands.strand(3)
    assert np.abs(a - b).max() > 1.0


def test_cache_simulates_once_and_recovers_from_a_bad_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = DatabaseParams(curvature=0.02, n_phi=2, n_lengths=2, n_elements=4)
    db, cached = load_or_simulate(p, cache_dir=tmp_path)
    assert not cached and cache_path(p, tmp_path).is_file()

    def boom(params: DatabaseParams) -> None:
        raise AssertionError("simulated again")

    monkeypatch.setattr(examples, "simulate_database", boom)
    db2, cached = load_or_simulate(p, cache_dir=tmp_path)
    assert cached and db2.strands.equals(db.strands) and np.array_equal(db2.q, db.q)
    monkeypatch.undo()
    cache_path(p, tmp_path).write_bytes(b"not an npz")
    db3, cached = load_or_simulate(p, cache_dir=tmp_path)
    assert not cached and db3.strands.equals(db.strands)
    # use_cache=False writes nothing
    q = DatabaseParams(curvature=0.01, n_phi=1, n_lengths=1, n_elements=3)
    load_or_simulate(q, cache_dir=tmp_path, use_cache=False)
    assert not cache_path(q, tmp_path).exists()


def test_default_cache_dir_honours_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("HAIRBOOTH_CACHE", str(tmp_path))
    assert default_cache_dir() == tmp_path / "examples"
    monkeypatch.delenv("HAIRBOOTH_CACHE")
    assert default_cache_dir() == Path.home() / ".cache" / "hairbooth" / "examples"


@pytest.mark.parametrize("name", ["db.npz", "db.hair", "db.ply"])
def test_save_and_load_round_trip(tmp_path: Path, small_db: examples.ExampleDatabase, name: str) -> None:
    written = save_database(small_db, tmp_path / name)
    assert all(w.is_file() for w in written)
    if name != "db.npz":
        assert (tmp_path / "db.json") in written
    back = load_database(tmp_path / name)
    assert back.params == small_db.params
    assert back.strands.equals(small_db.strands, atol=1e-4)
    for k, v in small_db.arrays().items():
        np.testing.assert_allclose(getattr(back, k), v, atol=1e-12)


def test_load_errors(tmp_path: Path, small_db: examples.ExampleDatabase) -> None:
    save_database(small_db, tmp_path / "db.hair")
    (tmp_path / "db.json").unlink()
    with pytest.raises(HairFormatError, match="sidecar"):
        load_database(tmp_path / "db.hair")
    with pytest.raises(FileNotFoundError):
        load_database(tmp_path / "missing.npz")


# ----------------------------------------------------------------------------- preview
def test_contact_sheet(tmp_path: Path, small_db: examples.ExampleDatabase) -> None:
    img = render_contact_sheet(small_db, tile=64)
    assert img.dtype == np.uint8 and img.shape == (22 + 3 * 64, 3 * 64, 3)
    coloured = (np.abs(img.astype(int) - img.mean(axis=2, keepdims=True)) > 40).any(axis=2)
    assert coloured[22:].sum() > 50  # the strands are drawn in colour over the grey head outline
    path = save_preview(tmp_path / "db.png", small_db, tile=64)
    back = cv2.imread(str(path))
    assert back is not None and back.shape == img.shape
    with pytest.raises(HairFormatError, match="png"):
        save_preview(tmp_path / "db.txt", small_db)
    with pytest.raises(ParameterError, match="tile"):
        render_contact_sheet(small_db, tile=4)


# ----------------------------------------------------------------------------- the full-size database
@pytest.mark.slow
def test_full_database_meets_the_physics_checks(tmp_path: Path) -> None:
    db, _ = load_or_simulate(DatabaseParams(curvature=0.06, stiffness=1.0), cache_dir=tmp_path)
    assert len(db) == 256
    assert db.penetration.max() < 0.5
    assert db.converged.mean() > 0.95
    assert np.isfinite(db.strands.points).all()
