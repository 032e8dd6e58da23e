"""``--json``: one JSON object on stdout and nothing else (progress and summaries go to stderr); a failure still
exits 2 with one line on stderr."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hairfit.formats import read_strands, write_strands
from hairfit.strands import StrandSet
from tests.capture.fakes import write_recorded_shoot
from ui.cli import EXIT_USER_ERROR, main
from ui.wiring import mock_config_toml


def _json_run(argv: list[str], capsys) -> tuple[int, dict, str]:
    code = main([*argv, "--json"])
    cap = capsys.readouterr()
    return code, json.loads(cap.out) if cap.out else {}, cap.err


@pytest.fixture
def hair_file(tmp_path: Path) -> Path:
    t = np.linspace(0.0, 1.0, 8)[:, None]
    strands = StrandSet.from_list([np.hstack([t * 50 + k, t * 0 + 100, t * 3]) for k in range(3)])
    path = tmp_path / "in.hair"
    write_strands(path, strands)
    return path


@pytest.fixture
def rig_toml(tmp_path: Path) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(mock_config_toml(write_recorded_shoot(tmp_path / "recorded", 3), tmp_path / "store"))
    return p


def test_convert_json_is_the_one_object_on_stdout(hair_file: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out.ply"
    code, data, err = _json_run(["convert", str(hair_file), str(out)], capsys)
    assert code == 0 and read_strands(out).n_strands == 3
    assert data["output"] == str(out) and data["strands"] == 3 and data["points"] == 24 and data["format"] == "PLY polylines"
    assert set(data["seconds"]) == {"read", "write"}
    assert "3 strands, 24 points" in err  # the summary line moved off stdout


def test_failures_under_json_exit_2_with_one_line_on_stderr_and_nothing_on_stdout(hair_file: Path, tmp_path: Path,
                                                                                  capsys) -> None:
    (tmp_path / "bad.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
    for argv in (["convert", str(hair_file), str(tmp_path / "out.xyz")],
                 ["fit", str(tmp_path / "bad.ply"), "--out", str(tmp_path / "o.hair")],
                 ["simulate", "--stiffness", "0", "--cache-dir", str(tmp_path)]):
        assert main([*argv, "--json"]) == EXIT_USER_ERROR, argv
        cap = capsys.readouterr()
        assert cap.out == "", argv
        err = cap.err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hairbooth: error: "), (argv, err)


def test_simulate_json_lists_each_database_and_the_files(tmp_path: Path, capsys) -> None:
    out = tmp_path / "db.hair"
    argv = ["simulate", "--curvature", "0.03", "--phi", "2", "--lengths", "2", "--elements", "4", "--out", str(out),
            "--cache-dir", str(tmp_path / "cache")]
    code, data, err = _json_run(argv, capsys)
    assert code == 0
    (db,) = data["databases"]
    assert db["examples"] == 4 and db["from_cache"] is False and db["simulation_s"] > 0
    assert db["written"] == [str(out), str(tmp_path / "db.json")] and data["total_s"] >= db["simulation_s"]
    assert "simulate: started" in err and "4 examples simulated" in err
    code, data, _ = _json_run(argv, capsys)
    assert code == 0 and data["databases"][0]["from_cache"] is True and data["databases"][0]["simulation_s"] is None


def test_rig_check_json_ok_and_with_problems(rig_toml: Path, tmp_path: Path, capsys) -> None:
    code, data, _ = _json_run(["rig", "check", "--config", str(rig_toml)], capsys)
    assert code == 0 and data["ok"] is True and data["problems"] == [] and data["cameras"] == 3
    bad = tmp_path / "bad.toml"
    bad.write_text(rig_toml.read_text().replace("pulse_ms = 50.0", "pulse_ms = 0"))
    code, data, err = _json_run(["rig", "check", "--config", str(bad)], capsys)
    assert code == EXIT_USER_ERROR and data["ok"] is False
    assert data["problems"] == ["trigger.pulse_ms: must be in (0, 1000], got 0"]
    assert err.strip().splitlines() == [f"hairbooth: error: {bad}: 1 problem(s) (listed in the JSON)"]


def test_rig_status_json_keeps_the_records_of_a_failing_rig(rig_toml: Path, capsys) -> None:
    code, data, err = _json_run(["rig", "status", "--config", str(rig_toml), "--fault", "missing:2"], capsys)
    assert code == EXIT_USER_ERROR and data["ok"] is False and len(data["devices"]) == 4
    assert [d["ok"] for d in data["devices"]] == [True, True, False, True]
    (line,) = err.strip().splitlines()
    assert line.startswith("hairbooth: error: ") and "camera 2 (SNR0002)" in line


def test_replay_json_holds_the_shot_and_its_folder(tmp_path: Path, capsys) -> None:
    recorded = write_recorded_shoot(tmp_path / "recorded", 3)
    code, data, err = _json_run(["replay", str(recorded), "--store", str(tmp_path / "s"), "--fault", "drop:2"], capsys)
    assert code == 0
    assert Path(data["shoot_dir"]).parent == tmp_path / "s" / "shoots" and data["shot"]["state"] == "incomplete"
    assert data["shot"]["missing"] and f"{data['shoot_dir']}" in err.splitlines()[-1]


@pytest.mark.slow  # renders a small synthetic shoot
def test_demo_json(tmp_path: Path, monkeypatch, capsys) -> None:
    import ui.wiring

    out = tmp_path / "demo"

    def pipeline(shoot_dir, progress, *, force=()):
        for stage in ("segment", "orient", "stereo", "cloud", "hairstyle", "export"):
            progress(stage, 1.0, "")
        (Path(shoot_dir) / "hair").mkdir()
        write_strands(Path(shoot_dir) / "hair" / "hair.hair", read_strands(out / "subject" / "truth" / "strands.hair"))
        return {"stages": {"segment": {"seconds": 1.0}}}

    monkeypatch.setattr(ui.wiring, "build_pipeline", lambda config=None: pipeline)
    code, data, err = _json_run(["demo", "--out", str(out), "--cameras", "4", "--subject-strands", "1500",
                                 "--style", "short_straight"], capsys)
    assert code == 0
    assert Path(data["hair_dir"]).parent.parent == out / "store" / "shoots" and data["shot"] in data["hair_dir"]
    assert data["evaluation"]["f1@3mm/30deg"] > 0.99 and data["pipeline"]["stages"]["segment"]["seconds"] == 1.0
    assert "[4/4] pipeline" in err and err.strip().splitlines()[-1] == data["hair_dir"]
