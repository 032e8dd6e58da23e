"""``hairbooth fit --sketch``: user-sketched strands become examples the fit uses; a bad stroke file is one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hairfit.cloud import write_cloud
from hairfit.examples import DatabaseParams, save_database, simulate_database
from hairfit.formats import read_strands
from studio.cloud_sampler import sample_cloud
from studio.head import default_head
from studio.styles import generate_style
from ui.cli import main


def _strokes(truth, n: int) -> dict:
    long = truth.lengths().argsort()[::-1][:n]
    return {"version": 1, "strokes": [{"points": truth.strand(int(i))[::4].tolist()} for i in long]}


@pytest.mark.slow
def test_fit_with_a_sketch_uses_the_user_examples(tmp_path: Path, capsys) -> None:
    truth = generate_style("ponytail", n_strands=2000, seed=3)
    write_cloud(tmp_path / "cloud.ply", sample_cloud(truth, default_head(), n_points=20_000, outliers=0.3, rng=3).cloud)
    save_database(simulate_database(DatabaseParams(curvature=0.02, stiffness=1.0, n_phi=4, n_lengths=4)), tmp_path / "db.npz")
    (tmp_path / "s.json").write_text(json.dumps(_strokes(truth, 4)))
    out = tmp_path / "hair.hair"
    assert main(["fit", str(tmp_path / "cloud.ply"), "--out", str(out), "--db", str(tmp_path / "db.npz"), "--strands", "1000",
                 "--sketch", str(tmp_path / "s.json")]) == 0
    report = json.loads((tmp_path / "hair.hair.report.json").read_text())
    assert report["sketch"]["user_examples"] == 4 and report["examples"] == 16 + 4
    assert report["sketch"]["clusters_of_user_examples"] > 0 and len(report["sketch"]["digest"]) == 16
    assert read_strands(out).n_strands == 1000


def test_fit_with_a_bad_sketch_is_one_line(tmp_path: Path, capsys) -> None:
    truth = generate_style("ponytail", n_strands=200, seed=2)
    write_cloud(tmp_path / "cloud.ply", sample_cloud(truth, default_head(), n_points=2000, rng=2).cloud)
    for text, words in (("{", "not valid JSON"), ('{"version": 1, "strokes": [{"points": [[0, 0, 0]]}]}', "too few points"),
                        ('{"version": 1, "strokes": [{"view": "cam1", "points": [[0, 0], [5, 5]]}]}', "no calibration")):
        (tmp_path / "s.json").write_text(text)
        assert main(["fit", str(tmp_path / "cloud.ply"), "--out", str(tmp_path / "o.hair"), "--sketch",
                     str(tmp_path / "s.json")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0] and "s.json" in err[0], err


def test_run_with_a_bad_sketch_is_named_before_any_stage(tmp_path: Path, capsys) -> None:
    (tmp_path / "s.json").write_text('{"version": 1, "strokes": []}')
    assert main(["run", str(tmp_path / "shoot"), "--sketch", str(tmp_path / "s.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'strokes' must be a non-empty list" in err[0], err
