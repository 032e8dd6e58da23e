"""`hairbooth fit` and `hairbooth demo` end to end (small sizes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hairfit.cloud import write_cloud
from hairfit.examples import DatabaseParams, save_database, simulate_database
from hairfit.formats import read_strands
from studio.cloud_sampler import sample_cloud
from studio.head import default_head
from studio.styles import generate_style
from ui.cli import main


@pytest.mark.slow
@pytest.mark.parametrize("method", ["voting", "ransac"])
def test_fit_writes_hair_report_and_preview(tmp_path: Path, capsys, method: str) -> None:
    truth = generate_style("short_straight", n_strands=2000, seed=2)
    write_cloud(tmp_path / "cloud.ply", sample_cloud(truth, default_head(), n_points=30_000, outliers=0.2, rng=2).cloud)
    db = simulate_database(DatabaseParams(curvature=0.02, stiffness=1.0, n_phi=4, n_lengths=4))
    save_database(db, tmp_path / "db.npz")
    out = tmp_path / "hair.usdc"
    code = main(["fit", str(tmp_path / "cloud.ply"), "--out", str(out), "--db", str(tmp_path / "db.npz"), "--strands", "1500",
                 "--method", method, *(["--no-fill", "--keep-unexplained", "--json"] if method == "ransac" else [])])
    assert code == 0
    assert read_strands(out).n_strands == 1500
    report = json.loads((tmp_path / "hair.usdc.report.json").read_text())
    assert report["clusters"] > 0 and report["databases"][0]["kept"] and report["method"] == method
    assert report["bundle_fill"] is (method == "voting")
    # the support test runs unless --keep-unexplained
    assert ("support" in report) is (method == "voting")
    if method == "voting":
        assert 0 <= report["support"]["clusters_dropped"] < report["clusters"] + report["support"]["clusters_dropped"]
    assert report["cover_pieces"] >= report["cover_strands"]
    assert (tmp_path / "hair.usdc.preview.png").stat().st_size > 10_000
    cap = capsys.readouterr()
    if method == "ransac":  # --json: the one object on stdout, the summary on stderr
        data = json.loads(cap.out)
        assert data["output"] == str(out) and data["strands"] == 1500 and data["clusters"] == report["clusters"]
        assert data["report"] == str(tmp_path / "hair.usdc.report.json") and data["total_s"] > 0
        assert "timings_s" in data["hairstyle"] and "clusters" in cap.err
    else:
        assert "clusters" in cap.out and "fitting: started" in cap.err


def test_fit_bad_input_is_one_line(tmp_path: Path, capsys) -> None:
    (tmp_path / "bad.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
    assert main(["fit", str(tmp_path / "bad.ply"), "--out", str(tmp_path / "o.hair")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.ply" in err[0]
    assert main(["fit", str(tmp_path / "bad.ply"), "--out", str(tmp_path / "o.txt")]) == 2
    assert "unknown hair file extension" in capsys.readouterr().err
    truth = generate_style("short_straight", n_strands=200, seed=2)
    write_cloud(tmp_path / "cloud.ply", sample_cloud(truth, default_head(), n_points=2000, rng=2).cloud)
    assert main(["fit", str(tmp_path / "cloud.ply"), "--out", str(tmp_path / "o.hair"), "--hair-lengths", "300", "200"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "hair_lengths" in err[0]


@pytest.mark.slow
def test_demo_runs_and_says_where_outputs_are(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    code = main(["demo-cloud", "--out", str(out), "--truth-strands", "2000", "--points", "30000", "--strands", "2000",
                 "--databases", "1"])
    assert code == 0
    cap = capsys.readouterr()
    lines = cap.out.strip().splitlines()
    assert lines[-1].startswith(f"outputs in {out.resolve()}")
    assert "truth: started" in cap.err and "synthesis: started" in cap.err and "evaluation: started" in cap.err
    for name in ("hair.hair", "hair.usdc", "hair.data", "hair.ply", "cover.hair", "cloud.ply", "truth.hair",
                 "preview.png", "report.json"):
        assert (out / name).is_file(), name
    report = json.loads((out / "report.json").read_text())
    assert report["evaluation"]["hairstyle"]["precision@4mm/40deg"] > 0.3
    assert np.isfinite(report["total_s"])
