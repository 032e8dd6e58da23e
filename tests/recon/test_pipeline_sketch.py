"""A sketch changes only the hairstyle stage's config (so only hairstyle and export rerun)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from recon.pipeline import STAGES, PipelineConfig, _digest_json, stage_config


def test_a_sketch_keys_only_the_hairstyle_stage(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"version": 1, "strokes": [{"points": [[0, 90, 0], [0, 0, -120]]}]}))
    plain, sketched = PipelineConfig(), replace(PipelineConfig(), sketch=str(path))
    changed = {s for s in STAGES if _digest_json(stage_config(plain, s)) != _digest_json(stage_config(sketched, s))}
    assert changed == {"hairstyle"}
    before = _digest_json(stage_config(sketched, "hairstyle"))
    path.write_text(json.dumps({"version": 1, "strokes": [{"points": [[0, 90, 0], [0, 0, -130]]}]}))
    after = _digest_json(stage_config(sketched, "hairstyle"))
    assert after != before
    # the same strokes laid out differently are the same sketch
    path.write_text(json.dumps({"strokes": [{"points": [[0, 90, 0], [0, 0, -130]]}], "version": 1, "mirror": False}, indent=2))
    assert _digest_json(stage_config(sketched, "hairstyle")) == after


def test_the_daemons_runs_keep_an_accepted_sketch(tmp_path: Path, monkeypatch) -> None:
    import recon.pipeline as pipeline

    seen: list[str | None] = []
    monkeypatch.setattr(pipeline, "run_pipeline", lambda d, **kw: seen.append(kw["config"].sketch) or {})
    pipeline.run_shoot(tmp_path)
    (tmp_path / "sketch").mkdir()
    (tmp_path / pipeline.ACCEPTED_SKETCH).write_text("{}")
    pipeline.run_shoot(tmp_path)
    assert seen == [None, str(tmp_path / pipeline.ACCEPTED_SKETCH)]
