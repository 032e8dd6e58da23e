"""Every ``hairbooth`` command's --help: plain text (no reST markup) and its own description; ``--version``."""

from __future__ import annotations

import argparse
import re
import tomllib
from collections.abc import Iterator
from importlib.metadata import PackageNotFoundError
from pathlib import Path

import pytest

from ui import cli

ROOT = Path(__file__).resolve().parents[2]

#: what reST markup looks like in a help text: ``literal``, :role:`target`, `interpreted`, a literal block's ``::``
REST = re.compile(r"``|:[a-z]+:`|`|::$", re.M)


Walk = Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]


def _subcommands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Walk:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*path, name), sub
                yield from _subcommands(sub, (*path, name))


COMMANDS = [path for path, _ in _subcommands(cli.build_parser())]


def test_the_walk_finds_every_command_group_and_the_nested_ones() -> None:
    assert {("rig", "check"), ("rig", "status"), ("rig", "test-trigger"), ("synth", "shoot"), ("demo",), ("demo-cloud",),
            ("fit",), ("convert",), ("simulate",), ("daemon",), ("replay",)} <= set(COMMANDS)


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_help_is_plain_text(path: tuple[str, ...], capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main([*path, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: hairbooth {' '.join(path)}")
    assert not REST.findall(text), [ln for ln in text.splitlines() if REST.search(ln)]


def test_every_command_has_its_own_description() -> None:
    seen: dict[str, tuple[str, ...]] = {}
    for path, parser in _subcommands(cli.build_parser()):
        text = " ".join(cli.plain_text(parser.description or "").split())
        assert text, f"hairbooth {' '.join(path)} has no description"
        assert text not in seen, f"hairbooth {' '.join(path)} shares its description with hairbooth {' '.join(seen[text])}"
        seen[text] = path
        if text.startswith("hairbooth "):  # a description that opens with a command line opens with its own
            assert text.startswith(f"hairbooth {' '.join(path)}"), (path, text[:80])


def test_rig_subcommands_describe_only_themselves() -> None:
    parsers = dict(_subcommands(cli.build_parser()))
    check = parsers[("rig", "check")].description or ""
    assert "problem" in check and "test-trigger" not in check and "battery" not in check
    assert "battery" in (parsers[("rig", "status")].description or "")
    assert "spread" in (parsers[("rig", "test-trigger")].description or "")


def test_plain_text_drops_rest_markup() -> None:
    text = cli.plain_text("``hairbooth x`` uses :class:`~recon.pipeline.PipelineConfig` and :mod:`capture.api`; "
                          "see `hairbooth rig --help`, **never**.\n\nExamples::\n")
    assert text == ("hairbooth x uses PipelineConfig and capture.api; see 'hairbooth rig --help', never.\n\n"
                    "Examples:\n")


def test_version_is_the_installed_packages(capsys) -> None:
    from importlib.metadata import version

    with pytest.raises(SystemExit) as exit_:
        cli.main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out == f"hairbooth {version('hairbooth')}\n"


def test_version_falls_back_to_pyproject_when_not_installed(monkeypatch) -> None:
    def not_installed(name: str) -> str:
        raise PackageNotFoundError(name)

    monkeypatch.setattr("importlib.metadata.version", not_installed)
    with open(ROOT / "pyproject.toml", "rb") as f:
        assert cli.version() == tomllib.load(f)["project"]["version"]
