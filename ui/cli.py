"""The ``hairbooth`` command line: one parser, one module per subcommand group in ``ui/commands``.

Each module in :data:`COMMANDS` exposes ``register(subparsers)``; it adds its subparsers and binds a
handler with ``parser.set_defaults(func=handler)``. A handler takes the parsed ``argparse.Namespace`` and
returns an exit status. Errors that mean "your input is wrong" (each package's base exception, and
``OSError``) are printed as one line naming what is wrong; ``sys.exit`` is called here and nowhere else.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

#: Subcommand modules under ``ui.commands``, in the order ``hairbooth --help`` lists them.
COMMANDS: tuple[str, ...] = (
    "formats", "evaluate", "simulate", "synth", "grow", "fit", "booth_demo", "demo",
    "calibrate", "recon", "run", "rig", "daemon", "shoot", "replay",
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hairbooth",
        description="hairbooth: multi-view capture to 3D strand hair (units: mm; +y up; +z toward the face).",
    )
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
    try:
        return int(args.func(args) or 0)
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
