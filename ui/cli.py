"""The ``hairbooth`` command line: one parser, one module per subcommand group in ``ui/commands``.

Each module in :data:`COMMANDS` exposes ``register(subparsers)``; it adds its subparsers and binds a
handler with ``parser.set_defaults(func=handler)``. A handler takes the parsed ``argparse.Namespace`` and
returns an exit status, or an :class:`ui.commands.Outcome` whose data ``--json`` prints as the one JSON
object on stdout (while the handler runs under ``--json``, whatever it prints goes to stderr). Errors that
mean "your input is wrong" (each package's base exception, and ``OSError``) are printed as one line naming
what is wrong; ``sys.exit`` is called here and nowhere else.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import logging
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ui.commands import Outcome

#: Subcommand modules under ``ui.commands``, in the order ``hairbooth --help`` lists them.
COMMANDS: tuple[str, ...] = (
    "formats", "evaluate", "simulate", "synth", "grow", "fit", "booth_demo", "demo",
    "calibrate", "recon", "run", "batch", "rig", "daemon", "node", "worker", "shoot", "replay",
)

#: Exit status for a user error (bad input, bad parameter, missing file).
EXIT_USER_ERROR = 2
#: Exit status for a bug (an exception we did not expect).
EXIT_INTERNAL_ERROR = 70


def _user_errors() -> tuple[type[BaseException], ...]:
    from capture.errors import CaptureError
    from hairfit.errors import HairfitError
    from hwmocks.errors import MockError
    from recon.errors import ReconError
    from rig.errors import RigError
    from studio.errors import StudioError

    return (HairfitError, ReconError, RigError, CaptureError, MockError, StudioError, OSError)


def version() -> str:
    """The installed package's version; pyproject.toml's when the package is not installed (a bare checkout)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("hairbooth")
    except PackageNotFoundError:
        import tomllib

        try:
            with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as f:
                return str(tomllib.load(f)["project"]["version"])
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return "unknown"


# ------------------------------------------------------------------------------------------------ help text
_LITERAL = re.compile(r"``(.+?)``")
_ROLE = re.compile(r":[a-z]+:`~?([^`]+?)`")
_INTERPRETED = re.compile(r"`([^`]+?)`")
_STRONG = re.compile(r"\*\*(.+?)\*\*")


def plain_text(text: str) -> str:
    """``text`` without reST markup, for a terminal: ``x`` and :role:`x` become x (a role's ~path its last
    part), `x` becomes 'x', **x** x, and a paragraph's closing ``::`` one colon."""
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1] if m.group(0).count("~") else m.group(1), text)
    text = _LITERAL.sub(r"\1", text)
    text = _INTERPRETED.sub(r"'\1'", text)
    text = _STRONG.sub(r"\1", text)
    return re.sub(r"::$", ":", text, flags=re.M)


class _PlainText(argparse.HelpFormatter):
    """Descriptions, epilogs and option help written as docstrings (reST) shown as plain text."""

    def _format_text(self, text: str) -> str:
        return super()._format_text(plain_text(text))

    def _expand_help(self, action: argparse.Action) -> str:
        return plain_text(super()._expand_help(action))


class PlainHelpFormatter(_PlainText, argparse.HelpFormatter):
    """argparse's formatter (text rewrapped), without reST markup."""


class PlainRawDescriptionHelpFormatter(_PlainText, argparse.RawDescriptionHelpFormatter):
    """argparse's raw-description formatter (a docstring's line breaks kept), without reST markup."""


_PLAIN: dict[type[argparse.HelpFormatter], type[argparse.HelpFormatter]] = {
    argparse.HelpFormatter: PlainHelpFormatter,
    argparse.RawDescriptionHelpFormatter: PlainRawDescriptionHelpFormatter,
}


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose help has no reST markup; its subparsers are Parsers too."""

    def __init__(self, *, formatter_class: type[argparse.HelpFormatter] = argparse.HelpFormatter, **kwargs: Any) -> None:
        super().__init__(formatter_class=_PLAIN.get(formatter_class, formatter_class), **kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="hairbooth",
        description="hairbooth: multi-view capture to 3D strand hair (units: mm; +y up; +z toward the face).",
    )
    parser.add_argument("--version", action="version", version=f"hairbooth {version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"ui.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    from capture.logcontext import LOG_FORMAT, install_record_factory

    install_record_factory()  # records of a shot or a pipeline job name its shoot (LOG_FORMAT shows it)
    logging.basicConfig(level=level, format=LOG_FORMAT)
    as_json = bool(getattr(args, "json", False))
    stdout = sys.stdout
    func: Callable[[argparse.Namespace], int | Outcome | None] = args.func
    try:
        if as_json:  # stdout carries the one JSON object and nothing else
            with contextlib.redirect_stdout(sys.stderr):
                result = func(args)
        else:
            result = func(args)
    except KeyboardInterrupt:
        print("hairbooth: interrupted", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        if args.debug:
            raise
        print(f"hairbooth: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as exc:
        if args.debug:
            raise
        print(f"hairbooth: internal error: {type(exc).__name__}: {_one_line(exc)} (rerun with --debug for a traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL_ERROR
    if not isinstance(result, Outcome):
        return int(result or 0)
    if as_json:
        stdout.write(json.dumps(result.data, indent=2, default=_jsonable) + "\n")
        stdout.flush()
        if result.error:
            print(f"hairbooth: error: {' '.join(result.error.split())}", file=sys.stderr)
    return result.status


def _jsonable(value: object) -> object:
    """JSON for what ``json`` does not know: numpy scalars and arrays as numbers and lists, the rest as text."""
    for attr in ("tolist", "item"):  # numpy arrays, then scalars
        fn = getattr(value, attr, None)
        if callable(fn):
            return fn()
    return str(value)


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def entry_point() -> None:
    """Console-script entry (``hairbooth``)."""
    sys.exit(main())


if __name__ == "__main__":
    entry_point()
