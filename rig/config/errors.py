"""The errors a configured rig raises at use: a lookup of a camera it lacks, a trigger argument it cannot honour.

(A configuration that is itself invalid raises :class:`rig.errors.ConfigError`.)
"""

from __future__ import annotations

from rig.errors import RigError, TriggerError

__all__ = ["TriggerArgumentError", "UnknownCameraError", "UnknownChannelError"]


class UnknownCameraError(RigError, KeyError):
    """A lookup named a camera (serial or position) the rig configuration does not have."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class TriggerArgumentError(TriggerError, ValueError):
    """A trigger call got an argument the output cannot honour (no channels, a pulse or delay out of range)."""


class UnknownChannelError(TriggerArgumentError):
    """A trigger call named a channel the configured output does not drive (no line, beyond the box chain)."""
