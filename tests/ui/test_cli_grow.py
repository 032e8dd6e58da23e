"""``hairbooth grow``: cover strands from an oriented cloud PLY, through ``ui.cli.main``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hairfit.cloud import OrientedCloud, write_cloud
from hairfit.formats import read_strands
from hairfit.head import scalp_mesh
from hairfit.mesh import read_mesh, write_mesh
from ui.cli import main


def head_hair_cloud(rng: np.random.Generator, *, radius: float = 95.0, n_strands: int = 100) -> OrientedCloud:
    """Hair lying on a head of ``radius`` (centre at the origin): meridian arcs 2..10 mm above the scalp."""
    phi = rng.uniform(0, 2 * np.pi, n_strands)
    r = radius + rng.uniform(2.0, 10.0, n_strands)
    n_per = 250
    el = rng.uniform(np.radians(-15), np.radians(85), (n_strands, n_per))
    ph = phi[:, None]
    p = r[:, None, None] * np.stack([np.cos(el) * np.sin(ph), np.sin(el), np.cos(el) * np.cos(ph)], axis=-1)
    t = np.stack([-np.sin(el) * np.sin(ph), np.cos(el), -np.sin(el) * np.cos(ph)], axis=-1)
    p = p.reshape(-1, 3) + rng.normal(scale=0.15, size=(n_strands * n_per, 3))
    t = t.reshape(-1, 3) + rng.normal(scale=0.03, size=(n_strands * n_per, 3))
    junk = rng.uniform(-150, 150, size=(len(p) // 3, 3))
    return OrientedCloud(np.concatenate([p, junk]), np.concatenate([t, rng.normal(size=junk.shape)]))


@pytest.fixture(scope="module")
def cloud_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("grow") / "cloud.ply"
    write_cloud(path, head_hair_cloud(np.random.default_rng(0)))
    return path


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


def test_grow_writes_strands_and_reports(tmp_path: Path, cloud_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cover.hair"
    scalp_out = tmp_path / "scalp.ply"
    assert main(["grow", str(cloud_file), "--out", str(out), "--scalp-out", str(scalp_out)]) == 0
    text = capsys.readouterr().out
    strands = read_strands(out)
    assert strands.n_strands > 50
    assert f"{strands.n_strands} cover strands" in text and "coverage" in text and "time:" in text
    assert "head (fitted)" in text
    scalp = read_mesh(scalp_out)
    assert np.abs(np.linalg.norm(scalp.vertices, axis=1) - 95.0).max() < 6.0


def test_grow_json_and_options(tmp_path: Path, cloud_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cover.data"
    assert main(["grow", str(cloud_file), "--out", str(out), "--step", "2", "--min-length", "20", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["strands"] == read_strands(out).n_strands > 0
    assert info["coverage"] > 0.5  # the hair is 75 % of the cloud
    assert np.linalg.norm(info["head"]["center_mm"]) < 5.0
    assert (read_strands(out).lengths() >= 20.0).all()
    assert info["scales"] == [1.0, 2.0, 3.0] and sum(info["pass_strands"]) == info["strands"]
    one = tmp_path / "one.hair"
    assert main(["grow", str(cloud_file), "--out", str(one), "--step", "2", "--min-length", "20", "--scales", "1", "--json"]) == 0
    single = json.loads(capsys.readouterr().out)
    assert single["pass_strands"] == [single["strands"]] and single["strands"] <= info["strands"]


def test_grow_with_given_scalp_or_center(tmp_path: Path, cloud_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mesh = tmp_path / "scalp.obj"
    write_mesh(mesh, scalp_mesh(np.zeros(3), 95.0))
    assert main(["grow", str(cloud_file), "--out", str(tmp_path / "a.hair"), "--scalp", str(mesh)]) == 0
    assert f"from {mesh}" in capsys.readouterr().out
    assert main(["grow", str(cloud_file), "--out", str(tmp_path / "b.hair"), "--center", "0", "0", "0"]) == 0
    assert "head (--center)" in capsys.readouterr().out


def test_bad_input_is_one_line(tmp_path: Path, cloud_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n\x00\x01")
    assert main(["grow", str(bad), "--out", str(tmp_path / "o.hair")]) == 2
    assert str(bad) in _one_line_error(capsys)
    assert main(["grow", str(tmp_path / "missing.ply"), "--out", str(tmp_path / "o.hair")]) == 2
    assert "missing.ply" in _one_line_error(capsys)
    assert main(["grow", str(cloud_file), "--out", str(tmp_path / "o.hair"), "--step", "0"]) == 2
    assert "step" in _one_line_error(capsys)
    assert main(["grow", str(cloud_file), "--out", str(tmp_path / "o.hair"), "--scales", "1", "-2"]) == 2
    assert "scales" in _one_line_error(capsys)
    assert main(["grow", str(cloud_file), "--out", str(tmp_path / "o.xyz")]) == 2
    assert ".xyz" in _one_line_error(capsys)
