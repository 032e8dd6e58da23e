"""Commands that read a damaged file fail in one line with exit 2: a deeply nested manifest or rig TOML
names the file and the bound, never a RecursionError (exit 70) or a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from recon.shoot import MAX_NESTING
from tests.recon.test_shoot import make_shoot
from ui.cli import main

DEEP = 100_000


@pytest.mark.parametrize("command", ["recon", "run", "replay"])
def test_a_deeply_nested_manifest_fails_in_one_line(tmp_path: Path, capsys, command: str) -> None:
    shoot = make_shoot(tmp_path / "shoot")
    (shoot / "manifest.json").write_text("[" * DEEP + "]" * DEEP)
    extra = ["--store", str(tmp_path / "store")] if command == "replay" else []
    assert main([command, str(shoot), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0] == (f"hairbooth: error: shoot {shoot}: 1 problem(s): "
                      f"manifest.json is nested deeper than {MAX_NESTING} levels")


@pytest.mark.parametrize("command", ["recon", "run"])
@pytest.mark.parametrize("damage", ['{"cameras": "x"}', "{not json", "[]"])
def test_a_damaged_manifest_fails_in_one_line(tmp_path: Path, capsys, damage: str, command: str) -> None:
    shoot = make_shoot(tmp_path / "shoot")
    (shoot / "manifest.json").write_text(damage)
    assert main([command, str(shoot)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hairbooth: error: shoot {shoot}: ") and "manifest" in err[0]


@pytest.mark.parametrize("depth", [MAX_NESTING + 1, DEEP])
def test_rig_check_of_a_deeply_nested_toml(tmp_path: Path, capsys, depth: int) -> None:
    good = tmp_path / "rig.toml"
    good.write_text('rig_id = "booth-a"\n[store]\npath = "store"\n[[camera]]\nserial = "SN000001"\nposition = 1\n'
                    '[cameras]\nbackend = "replay"\n')
    bad = tmp_path / "deep.toml"
    bad.write_text(good.read_text() + "[trigger.channel_delays_ms]\nx = " + "[" * depth + "]" * depth + "\n")
    assert main(["rig", "check", "--config", str(bad)]) == 2
    got = capsys.readouterr()
    assert got.err == ""
    assert got.out.split() == [f"{bad}:", "1", "problem(s):", "nested", "deeper", "than", f"{MAX_NESTING}", "levels"]
    assert main(["rig", "check", "--config", str(bad), "--json"]) == 2
    data = json.loads(capsys.readouterr().out)
    assert f"nested deeper than {MAX_NESTING} levels" in json.dumps(data)
