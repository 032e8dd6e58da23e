"""Exceptions of the recon package: one base, subclasses that keep the built-in meaning."""

from __future__ import annotations


class ReconError(Exception):
    """Base of every error recon raises on purpose."""


class ColmapModelError(ReconError, ValueError):
    """A COLMAP model file is malformed or inconsistent; the message names the file (and line) and the problem."""


class ShootError(ReconError, ValueError):
    """A shoot folder is inconsistent. ``problems`` lists EVERY problem found, one readable line each."""

    def __init__(self, directory: object, problems: list[str]) -> None:
        self.directory = str(directory)
        self.problems = list(problems)
        head = f"shoot {self.directory}: {len(self.problems)} problem(s)"
        super().__init__(head + ("" if not self.problems else ": " + "; ".join(self.problems)))

