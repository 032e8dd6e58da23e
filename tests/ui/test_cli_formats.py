from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hairfit.formats import read_strands, write_strands
from hairfit.mesh import TriangleMesh, write_mesh
from hairfit.strands import StrandSet
from ui.cli import main


@pytest.fixture
def hair_file(tmp_path: Path, small_set: StrandSet) -> Path:
    path = tmp_path / "in.hair"
    write_strands(path, small_set)
    return path


@pytest.mark.parametrize("ext", [".hair", ".data", ".ply", ".usda", ".usdc"])
def test_convert_to_every_format_and_info(tmp_path: Path, hair_file: Path, ext: str, capsys) -> None:
    out = tmp_path / f"out{ext}"
    assert main(["convert", str(hair_file), str(out)]) == 0
    assert read_strands(out).equals(read_strands(hair_file).with_attributes(
        thickness=None if ext == ".data" else read_strands(hair_file).thickness,
        color=None if ext == ".data" else read_strands(hair_file).color), atol=1e-4)
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["strands"] == 5 and info["points"] == 52


def test_info_text(hair_file: Path, capsys) -> None:
    assert main(["info", str(hair_file)]) == 0
    out = capsys.readouterr().out
    assert "Cem Yuksel .hair" in out and "strands 5, points 52" in out


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


def test_malformed_input_is_one_line_naming_the_file(tmp_path: Path, hair_file: Path, capsys) -> None:
    bad = tmp_path / "bad.hair"
    bad.write_bytes(hair_file.read_bytes()[:100])
    assert main(["info", str(bad)]) == 2
    line = _one_line_error(capsys)
    assert str(bad) in line and "truncated" in line

    assert main(["convert", str(hair_file), str(tmp_path / "out.xyz")]) == 2
    assert "unknown hair file extension '.xyz'" in _one_line_error(capsys)

    assert main(["info", str(tmp_path / "missing.data")]) == 2
    line = _one_line_error(capsys)
    assert "missing.data" in line and "No such file" in line


def test_eval_json_and_table(tmp_path: Path, capsys) -> None:
    t = np.linspace(0, 100, 30)
    truth = StrandSet.from_list([np.stack([t * 0 + x, -t, t * 0], axis=1) for x in range(0, 100, 5)])
    write_strands(tmp_path / "truth.hair", truth)
    write_strands(tmp_path / "result.usda", truth.transform(translation=[0.5, 0, 0]))
    scalp = TriangleMesh(np.array([[-10, 0, -10], [200, 0, -10], [-10, 0, 10]], float), np.array([[0, 1, 2]]))
    write_mesh(tmp_path / "scalp.obj", scalp)
    args = ["eval", str(tmp_path / "result.usda"), "--truth", str(tmp_path / "truth.hair"),
            "--scalp", str(tmp_path / "scalp.obj")]
    assert main([*args, "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["f1@3mm/30deg"] == pytest.approx(1.0)
    assert m["roots_on_scalp@5mm"] == pytest.approx(1.0)
    assert set(m) >= {"f1@2mm/20deg", "f1@4mm/40deg", "accuracy_median_mm", "completeness_p90_mm", "length_emd_mm"}
    assert main(args) == 0
    assert "3mm/30deg" in capsys.readouterr().out


def test_eval_flyaway_share_and_picture(tmp_path: Path, capsys) -> None:
    t = np.linspace(0, 100, 30)
    truth = StrandSet.from_list([np.stack([t * 0 + x, -t, t * 0], axis=1) for x in range(0, 100, 5)])
    wisp = np.stack([np.zeros(41), -np.linspace(0, 200, 41), np.zeros(41)], axis=1)  # 90 of 200 mm outside
    write_strands(tmp_path / "truth.hair", truth)
    write_strands(tmp_path / "result.hair", StrandSet.from_list([wisp]))
    png = tmp_path / "fly.png"
    args = ["eval", str(tmp_path / "result.hair"), "--truth", str(tmp_path / "truth.hair"), "--flyaway-png", str(png)]
    assert main([*args, "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["flyaway_share"] == pytest.approx(0.45, abs=0.006)
    assert png.stat().st_size > 1000
    assert main([*args[:-1], str(tmp_path / "fly.jpg")]) == 2
    assert "PNG" in _one_line_error(capsys)


def test_console_script_runs() -> None:
    proc = subprocess.run([sys.executable, "-m", "ui.cli", "--help"], capture_output=True, text=True, check=False)
    assert proc.returncode == 0 and "convert" in proc.stdout and "eval" in proc.stdout
