"""Exceptions of the capture package: one base, subclasses that keep the built-in meaning."""

from __future__ import annotations


class CaptureError(Exception):
    """Base of every error capture raises on purpose."""
