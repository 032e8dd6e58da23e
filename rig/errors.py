"""Exceptions of the rig package: one base, subclasses that keep the built-in meaning."""

from __future__ import annotations


class RigError(Exception):
    """Base of every error rig raises on purpose."""
