"""`hairbooth calibrate`, `hairbooth recon` and `hairbooth run`: one-line errors, end to end (the progress display
itself: test_cli_progress.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tests.recon.test_pipeline import plain_folder, synthetic_shoot
from ui.cli import build_parser, main
from ui.commands.recon import recon_config


@pytest.mark.parametrize("command", ["recon", "run"])
def test_folders_without_images_or_calibration_fail_in_one_line(tmp_path: Path, capsys, command: str) -> None:
    (tmp_path / "empty").mkdir()
    assert main([command, str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no images (expected PNG or JPEG files in" in err[0]
    root = plain_folder(tmp_path / "nocal")
    shutil.rmtree(root / "calibration")
    assert main([command, str(root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no calibration (expected a COLMAP model in calibration/ or sparse/0/" in err[0]


def test_calibrate_without_images_fails_in_one_line(tmp_path: Path, capsys) -> None:
    (tmp_path / "shoot" / "images").mkdir(parents=True)
    assert main(["calibrate", str(tmp_path / "shoot"), "--out", str(tmp_path / "calib")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no PNG or JPEG images" in err[0]
    assert main(["calibrate", str(tmp_path / "shoot"), "--out", str(tmp_path / "calib"), "--camera-model", "NOPE"]) == 2
    assert "unknown COLMAP camera model 'NOPE'" in capsys.readouterr().err


def test_recon_config_takes_the_options_and_runs_later_stages(tmp_path: Path) -> None:
    from hairfit.hairstyle import HairstyleConfig
    from recon.pipeline import PipelineConfig

    args = build_parser().parse_args(["recon", str(tmp_path), "--masks", "truth", "--stereo-scale", "0.25", "--workers", "3"])
    cfg = recon_config(args)
    default = PipelineConfig()
    assert (cfg.masks, cfg.orientations, cfg.workers, cfg.mvs.scale) == ("truth", "estimate", 3, 0.25)
    assert cfg.hairstyle == default.hairstyle and cfg.usd == default.usd
    hairstyle = HairstyleConfig(max_databases=2)
    cfg = recon_config(args, hairstyle=hairstyle, usd=".usda")
    assert cfg.hairstyle is hairstyle and cfg.usd == ".usda" and cfg.masks == "truth"


def test_unknown_stage_is_refused(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["recon", str(tmp_path), "--force", "mesh"])
    assert exc.value.code == 2 and "invalid choice: 'mesh'" in capsys.readouterr().err


@pytest.mark.slow
def test_run_then_recon_resume_from_the_command_line(tmp_path: Path, capsys) -> None:
    """A partial few-camera shoot (camera 1, in front, did not fire) all the way to the exports, then resumed."""
    shoot = synthetic_shoot(tmp_path / "shoot", max_angle_deg=40.0, failed=1)
    # the direct-fitting baseline: fastest, and the pipeline plumbing is what this test is about
    small = ["--strands", "1200", "--databases", "1", "--examples", "4", "4", "--method", "ransac"]
    assert main(["run", str(shoot), *small, "--usda"]) == 0
    out = capsys.readouterr()
    lines = out.out.strip().splitlines()
    assert lines[-1] == str(shoot / "hair" / "hair.hair")
    assert "cover strands" in lines[0] and "strands in" in lines[0]
    assert "hairstyle: started" in out.err and "export: done" in out.err  # not a terminal: plain lines
    for name in ("hair.hair", "hair.usda", "hair.abc", "hair.ply", "hair.data", "scalp.ply", "head.ply", "colour.npy",
                 "preview.png", "report.json"):
        assert (shoot / "hair" / name).is_file(), name
    report = json.loads((shoot / "hair" / "report.json").read_text())
    colour = report["stages"]["export"]["info"]["hair_colour"]
    assert colour["strands_seen"] > 0.3 and colour["views_used"] >= 3, colour
    assert all(s["status"] == "ran" for s in report["stages"].values())
    assert len(report["left_out"]) == 1 and report["left_out"][0].startswith("camera pos 1 ")
    assert report["stages"]["cloud"]["info"]["points"] > 2000
    assert not any(name.startswith("pos01_") for name in report["stages"]["segment"]["info"]["hair_pixels"])
    # the recon stages are up to date; forcing the cloud redoes just that one
    assert main(["recon", str(shoot), "--force", "cloud", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert {k: v["status"] for k, v in rep["stages"].items()} == {"segment": "skipped", "orient": "skipped",
                                                                  "stereo": "skipped", "cloud": "forced"}
    assert (shoot / "recon" / "report.json").is_file()
