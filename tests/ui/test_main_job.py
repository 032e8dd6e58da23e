"""The README's main job (``hairbooth demo``): a mock booth shot of a synthetic subject through the daemon's
pipeline worker, evaluated against the subject's truth. The real pipeline is exercised by the pipeline's own
end-to-end tests; here it is replaced by one that writes a known hairstyle, so the orchestration is checked
in seconds: subject rendered once and reused, the shot stored, the job awaited, the hair folder last."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hairfit.formats import read_strands, write_strands
from ui import cli

pytestmark = pytest.mark.slow  # renders a small synthetic shoot


def _copy_truth_pipeline(subject: Path, calls: list[Path]):
    def pipeline(shoot_dir, progress, *, force=()):
        calls.append(Path(shoot_dir))
        for stage in ("segment", "orient", "stereo", "cloud", "hairstyle", "export"):
            progress(stage, 1.0, "")
        hair = Path(shoot_dir) / "hair"
        hair.mkdir()
        write_strands(hair / "hair.hair", read_strands(subject / "truth" / "strands.hair"))
        return {"stages": {"segment": {"seconds": 1.0}}}

    return pipeline


def test_demo_runs_one_shot_through_the_daemon_and_prints_the_hair_folder(tmp_path, monkeypatch, capsys) -> None:
    import ui.wiring

    out = tmp_path / "demo"
    calls: list[Path] = []
    monkeypatch.setattr(ui.wiring, "build_pipeline", lambda: _copy_truth_pipeline(out / "subject", calls))
    argv = ["demo", "--out", str(out), "--cameras", "4", "--subject-strands", "1500", "--style", "short_straight"]
    assert cli.main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    hair = Path(lines[-1])
    assert hair.parent.parent == out / "store" / "shoots" and hair.name == "hair" and calls == [hair.parent]
    assert (out / "subject" / "manifest.json").is_file()
    metrics = json.loads((hair / "evaluation.json").read_text())
    assert metrics["f1@3mm/30deg"] > 0.99  # the fake pipeline returned the truth itself
    assert any("pipeline stages: segment 1 s" in ln for ln in lines)

    # a second run reuses the rendered subject and takes a new shot
    stamp = (out / "subject" / "manifest.json").stat().st_mtime_ns
    assert cli.main(argv) == 0
    assert "reusing" in capsys.readouterr().out and (out / "subject" / "manifest.json").stat().st_mtime_ns == stamp
    assert len(calls) == 2 and calls[0] != calls[1]


def test_demo_reports_a_failed_pipeline_in_one_line(tmp_path, monkeypatch, capsys) -> None:
    import ui.wiring

    def broken(shoot_dir, progress, *, force=()):
        raise ValueError("stereo: no view pair overlaps")

    monkeypatch.setattr(ui.wiring, "build_pipeline", lambda: broken)
    argv = ["demo", "--out", str(tmp_path / "d"), "--cameras", "4", "--subject-strands", "1500", "--style", "short_straight"]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert "pipeline failed" in err and "no view pair overlaps" in err and "Traceback" not in err


def test_demo_refuses_too_few_cameras(tmp_path, capsys) -> None:
    assert cli.main(["demo", "--out", str(tmp_path), "--cameras", "2"]) == cli.EXIT_USER_ERROR
    assert "--cameras must be at least 4" in capsys.readouterr().err
