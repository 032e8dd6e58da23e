"""Exceptions of the hwmocks package: one base, subclasses that keep the built-in meaning."""

from __future__ import annotations

__all__ = ["MockError"]


class MockError(Exception):
    """Base of every error hwmocks raises on purpose (bad parameters, unknown names)."""

