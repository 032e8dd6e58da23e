"""``hairbooth synth styles|hair|cloud|head`` through ``ui.cli.main``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hairfit.cloud import read_cloud
from hairfit.formats import read_strands
from hairfit.mesh import read_mesh
from studio.styles import style_names
from ui.cli import EXIT_USER_ERROR, main


def test_styles_lists_every_style(capsys) -> None:
    assert main(["synth", "styles"]) == 0
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert len(lines) == len(style_names())
    for name in style_names():
        assert any(line.startswith(name + " ") for line in lines)


@pytest.mark.parametrize("ext", [".hair", ".ply", ".data"])
def test_hair_writes_ground_truth(tmp_path: Path, ext: str, capsys) -> None:
    out = tmp_path / f"gt{ext}"
    assert main(["synth", "hair", "--style", "ponytail", "--seed", "3", "--strands", "300", "--out", str(out)]) == 0
    s = read_strands(out)
    assert s.n_strands == 300
    assert 100 - 0.1 <= s.lengths().min() and s.lengths().max() <= 600 + 0.1
    assert str(out) in capsys.readouterr().out


def test_hair_is_reproducible_and_previews(tmp_path: Path) -> None:
    a, b = tmp_path / "a.hair", tmp_path / "b.hair"
    png = tmp_path / "p.png"
    assert (
        main(["synth", "hair", "--style", "curly", "--seed", "1", "--strands", "200", "--out", str(a), "--preview", str(png)])
        == 0
    )
    assert main(["synth", "hair", "--style", "curly", "--seed", "1", "--strands", "200", "--out", str(b)]) == 0
    assert read_strands(a).equals(read_strands(b))
    assert png.stat().st_size > 1000


def test_cloud_with_truth_head_and_mask(tmp_path: Path, capsys) -> None:
    cloud, truth, head, mask = tmp_path / "c.ply", tmp_path / "gt.hair", tmp_path / "head.ply", tmp_path / "m.npy"
    argv = [
        "synth",
        "cloud",
        "--style",
        "short_straight",
        "--seed",
        "2",
        "--strands",
        "400",
        "--outliers",
        "0.2",
        "--points",
        "5000",
        "--noise",
        "0.3",
        "--orientation-noise",
        "4",
        "--out",
        str(cloud),
        "--truth",
        str(truth),
        "--head",
        str(head),
        "--outlier-mask",
        str(mask),
    ]
    assert main(argv) == 0
    c = read_cloud(cloud)
    assert len(c) == 5000
    flags = np.load(mask)
    assert flags.shape == (5000,) and int(flags.sum()) == 1000
    assert read_strands(truth).n_strands == 400
    assert "scalp" in read_mesh(head).vertex_labels
    assert "F=0.200" in capsys.readouterr().out


def test_cloud_with_structured_outliers(tmp_path: Path, capsys) -> None:
    cloud, mask = tmp_path / "c.ply", tmp_path / "m.npy"
    argv = ["synth", "cloud", "--style", "short_straight", "--seed", "2", "--strands", "300", "--outliers", "0.3"]
    argv += ["--points", "3000", "--outlier-kind", "structured", "--out", str(cloud), "--outlier-mask", str(mask)]
    assert main(argv) == 0
    assert len(read_cloud(cloud)) == 3000
    assert int(np.load(mask).sum()) == 900
    assert "300 floater, 300 stray, 300 skin field" in capsys.readouterr().out


def test_head_mesh_with_scalp_label(tmp_path: Path) -> None:
    out = tmp_path / "head.ply"
    assert main(["synth", "head", "--out", str(out), "--resolution", "8"]) == 0
    m = read_mesh(out)
    scalp = np.asarray(m.vertex_labels["scalp"])
    assert 0 < scalp.sum() < scalp.size
    assert main(["synth", "head", "--out", str(tmp_path / "head.obj"), "--resolution", "8"]) == 0


@pytest.mark.parametrize(
    "argv",
    [
        ["synth", "hair", "--style", "mohawk", "--out", "x.hair"],
        ["synth", "hair", "--style", "curly", "--strands", "0", "--out", "x.hair"],
        ["synth", "hair", "--style", "curly", "--strands", "10", "--out", "x.xyz"],
        ["synth", "cloud", "--style", "curly", "--strands", "10", "--outliers", "1.5", "--out", "c.ply"],
        ["synth", "cloud", "--style", "curly", "--strands", "10", "--noise", "-1", "--out", "c.ply"],
        ["synth", "cloud", "--style", "curly", "--strands", "10", "--out", "c.txt"],
        ["synth", "head", "--out", "h.ply", "--resolution", "0.01"],
        ["synth", "head", "--out", "h.stl"],
    ],
)
def test_user_errors_are_one_line(argv: list[str], tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == EXIT_USER_ERROR
    err = capsys.readouterr().err.strip()
    assert err.startswith("hairbooth: error:") and "\n" not in err


@pytest.mark.parametrize("texture", ["plain", "textured"])
def test_shoot_renders_the_booth_texture_asked_for(texture: str, tmp_path: Path, monkeypatch, capsys) -> None:
    """``synth shoot --texture`` reaches the renderer's look, seeded by the shoot's seed (the shoot itself is
    replaced by a recorder: rendering one is the studio tests' business)."""
    import studio.shoot

    seen = {}

    def record(out, strands, mesh, **kw):
        seen.update(kw)
        return Path(out)

    monkeypatch.setattr(studio.shoot, "write_synthetic_shoot", record)
    argv = ["synth", "shoot", "--style", "wavy", "--strands", "50", "--seed", "7", "--out", str(tmp_path / "s")]
    assert main([*argv, "--texture", texture]) == 0
    look = seen["studio"]
    assert look.texture.kind == texture and look.texture.seed == 7
    assert f"{texture} booth" in capsys.readouterr().out
