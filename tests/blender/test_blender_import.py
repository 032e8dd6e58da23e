"""Blender 5 as the real client: our USD and Alembic grooms imported by Blender's own importers (``bpy`` in
``.venv-blender``, made by ``make blender``; ``make test`` makes it), checked for every strand, the scalp
mesh, the size in metres and the root UVs."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hairfit.formats import bind_groom
from hairfit.head import scalp_mesh
from hairfit.mesh import read_mesh, write_mesh
from hairfit.strands import StrandSet
from ui.cli import main

ROOT = Path(__file__).resolve().parents[2]
BLENDER_PYTHON = ROOT / ".venv-blender" / "bin" / "python"
SCRIPT = Path(__file__).with_name("blender_import.py")

pytestmark = pytest.mark.slow

if not BLENDER_PYTHON.exists():
    if os.environ.get("CI"):
        raise RuntimeError(f"{BLENDER_PYTHON} is missing: `make test` builds it with `make blender`")
    pytestmark = [pytest.mark.slow, pytest.mark.skip(reason="no Blender environment: run `make blender` (CI always has it)")]

N_STRANDS = 600
HEAD_RADIUS_MM = 90.0
HAIR_LENGTH_MM = 200.0


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, StrandSet]:
    """Strands hanging from a 90 mm scalp, written as ``h.hair``, and the scalp as ``head.ply``."""
    d = tmp_path_factory.mktemp("groom")
    scalp = scalp_mesh(np.zeros(3), HEAD_RADIUS_MM)
    rng = np.random.default_rng(3)
    u = rng.normal(size=(N_STRANDS, 3))
    u[:, 1] = np.abs(u[:, 1]) + 0.6
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    t = np.linspace(0.0, HAIR_LENGTH_MM, 25)
    pts = u[:, None, :] * (HEAD_RADIUS_MM + 0.1 * t[None, :, None]) - np.array([0.0, 1.0, 0.0]) * t[None, :, None]
    strands = StrandSet.from_counts(pts.reshape(-1, 3), [len(t)] * N_STRANDS)
    from hairfit.formats import write_strands

    write_strands(d / "h.hair", strands)
    write_mesh(d / "head.ply", scalp)
    return d / "h.hair", d / "head.ply", strands


def _blender(path: Path, *extra: str) -> dict:
    proc = subprocess.run([str(BLENDER_PYTHON), str(SCRIPT), str(path), *extra], capture_output=True, text=True, timeout=300)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("GROOM-JSON ")), None)
    assert proc.returncode == 0 and line is not None, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(line.removeprefix("GROOM-JSON "))


def _convert(src: Path, out: Path, scalp: Path, *extra: str) -> None:
    assert main(["convert", str(src), str(out), "--scalp", str(scalp), *extra]) == 0


def _objects(scene: dict, kind: str) -> dict[str, dict]:
    return {o["name"].lower(): o for o in scene["objects"] if o["type"] == kind}


def _check_size(obj: dict, expected_m: tuple[float, float, float]) -> None:
    # Blender is Z-up: the head's height (our +y) is its z; the hair hangs below the scalp
    np.testing.assert_allclose(obj["size_m"], expected_m, rtol=0.15)


def _hair_size_m(strands: StrandSet) -> tuple[float, float, float]:
    lo, hi = strands.bounds()
    size = (hi - lo) / 1000.0
    return float(size[0]), float(size[2]), float(size[1])  # Blender x, y, z = our x, z, y


@pytest.mark.parametrize("units", ["mm", "cm"])
def test_usd_groom_arrives_in_blender(tmp_path: Path, inputs: tuple[Path, Path, StrandSet], units: str) -> None:
    src, scalp, strands = inputs
    out = tmp_path / "h.usdc"
    _convert(src, out, scalp, "--units", units)
    scene = _blender(out)
    curves, meshes = _objects(scene, "CURVES"), _objects(scene, "MESH")
    assert curves["strands"]["curves"] == N_STRANDS
    assert curves["strands"]["points"] == strands.n_points
    _check_size(curves["strands"], _hair_size_m(strands))
    assert 1 <= curves["guides"]["curves"] < N_STRANDS
    attrs = {a[0]: (a[1], a[2]) for a in curves["strands"]["attributes"]}
    assert attrs["st"] == ("CURVE", "FLOAT2")  # the per-strand root UV
    assert attrs["rootPosition"] == ("CURVE", "FLOAT_VECTOR") and attrs["strandId"] == ("CURVE", "INT")
    expected_uv = bind_groom(strands, read_mesh(scalp)).root_uv[0]
    np.testing.assert_allclose(curves["strands"]["st_first"], expected_uv, atol=1e-5)  # the first strand's root UV
    scalp_obj = meshes["scalp"]
    assert scalp_obj["faces"] > 100 and "st" in scalp_obj["uv_maps"]
    assert scalp_obj["size_m"][0] == pytest.approx(2 * HEAD_RADIUS_MM / 1000.0, rel=0.02)


def test_alembic_groom_arrives_in_blender(tmp_path: Path, inputs: tuple[Path, Path, StrandSet]) -> None:
    src, scalp, strands = inputs
    out = tmp_path / "h.abc"
    _convert(src, out, scalp)  # metres, Y-up by default: Blender's importer at its default Scale 1
    scene = _blender(out)
    curves, meshes = _objects(scene, "CURVES"), _objects(scene, "MESH")
    assert curves["strands"]["curves"] == N_STRANDS
    assert curves["strands"]["points"] == strands.n_points
    _check_size(curves["strands"], _hair_size_m(strands))
    assert 1 <= curves["guides"]["curves"] < N_STRANDS
    assert meshes["scalp"]["faces"] > 100 and meshes["scalp"]["uv_maps"]
    assert meshes["scalp"]["size_m"][0] == pytest.approx(2 * HEAD_RADIUS_MM / 1000.0, rel=0.02)


def test_alembic_for_unreal_in_centimetres(tmp_path: Path, inputs: tuple[Path, Path, StrandSet]) -> None:
    src, scalp, strands = inputs
    out = tmp_path / "cm.abc"
    _convert(src, out, scalp, "--units", "cm")
    curves = _objects(_blender(out, "0.01"), "CURVES")  # Blender's Scale 0.01 brings centimetres to metres
    assert curves["strands"]["curves"] == N_STRANDS
    _check_size(curves["strands"], _hair_size_m(strands))
