"""Exceptions of the synthetic studio: one base that keeps the built-in meaning."""

from __future__ import annotations

__all__ = ["StudioError"]


class StudioError(ValueError):
    """A synthetic-studio request is invalid: unknown style, out-of-range count, length or noise level."""
