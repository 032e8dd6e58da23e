"""Exceptions of the hairfit package: one base, subclasses that keep the built-in meaning."""

from __future__ import annotations


class HairfitError(Exception):
    """Base of every error hairfit raises on purpose (bad input, bad parameters)."""


class StrandError(HairfitError, ValueError):
    """A strand set or its arguments are malformed (shapes, NaN, empty strands, bad parameters)."""


class HairFormatError(HairfitError, ValueError):
    """A hair, cloud or mesh file cannot be read or written; the message names the file and the problem."""

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ParameterError(HairfitError, ValueError):
    """A parameter is out of its documented range."""


class CoverError(HairfitError, ValueError):
    """Cover-strand growing or head/scalp fitting got bad input or parameters (empty cloud, bad config)."""
