"""``hairbooth simulate`` through ``ui.cli.main``: outputs, cache, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from hairfit.examples import load_database
from hairfit.formats import read_strands
from ui.cli import main

TINY = ["--phi", "2", "--lengths", "2", "--elements", "4"]


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_simulate_writes_hair_sidecar_and_preview(tmp_path: Path, capsys) -> None:
    cache = ["--cache-dir", str(tmp_path / "cache")]
    out, png = tmp_path / "db.hair", tmp_path / "db.png"
    argv = ["simulate", "--curvature", "0.03", "--stiffness", "1.0", "--twist", "0", *TINY, "--out", str(out),
            "--preview", str(png), *cache]  # fmt: skip
    rc, stdout, _ = run(argv, capsys)
    assert rc == 0
    assert "4 examples simulated in" in stdout and "paper" in stdout
    assert read_strands(out).n_strands == 4
    meta = json.loads((tmp_path / "db.json").read_text())
    assert meta["params"]["curvature"] == 0.03 and meta["params"]["n_phi"] == 2
    assert cv2.imread(str(png)) is not None
    db = load_database(out)
    assert len(db) == 4 and db.penetration.max() < 0.5
    rc, stdout, _ = run(argv, capsys)
    assert rc == 0 and "from cache" in stdout


def test_simulate_npz_and_no_cache(tmp_path: Path, capsys) -> None:
    out = tmp_path / "db.npz"
    rc, _, _ = run(["simulate", "--curvature", "0.05", *TINY, "--out", str(out), "--no-cache",
                    "--cache-dir", str(tmp_path / "c")], capsys)  # fmt: skip
    assert rc == 0 and load_database(out).params.curvature == 0.05
    assert not (tmp_path / "c").exists()


def test_simulate_grid(tmp_path: Path, capsys) -> None:
    argv = ["simulate", "--grid", "--phi", "1", "--lengths", "1", "--elements", "3", "--out", str(tmp_path / "dbs"),
            "--preview", str(tmp_path / "png"), "--tile", "32", "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    rc, stdout, _ = run(argv, capsys)
    assert rc == 0
    assert len(list((tmp_path / "dbs").glob("*.hair"))) == 18
    assert len(list((tmp_path / "dbs").glob("*.json"))) == 18
    assert len(list((tmp_path / "png").glob("*.png"))) == 18
    assert "grid: 18 databases" in stdout
    assert (tmp_path / "dbs" / "k1.5_c0.04_t0.hair").is_file()


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["--stiffness", "0"], "stiffness"),
        (["--stiffness", "-2"], "stiffness"),
        (["--curvature", "nan"], "curvature"),
        (["--length-min", "-10"], "length_min"),
        (["--length-max", "50"], "length_max"),
        (["--phi", "0"], "n_phi"),
        (["--twist", "inf"], "twist"),
        (["--radius", "-95"], "radius"),
        (["--out", "db.xyz"], "extension"),
        (["--preview", "db.gif"], "preview"),
        (["--grid", "--curvature", "0.02"], "grid"),
        (["--tile", "8"], "tile"),
    ],
)
def test_bad_parameters_give_one_line_errors(tmp_path: Path, capsys, args: list[str], word: str) -> None:
    rc, _, stderr = run(["simulate", *args, "--cache-dir", str(tmp_path)], capsys)
    assert rc == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hairbooth: error:")
    assert word in lines[0]
    assert "Traceback" not in stderr
