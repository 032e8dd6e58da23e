"""Exceptions of the rig package: one base, subclasses that keep the built-in meaning."""

from __future__ import annotations

from collections.abc import Mapping

__all__ = [
    "CameraDisconnected",
    "CameraError",
    "CameraNotFound",
    "CameraTimeout",
    "CameraUnsupported",
    "ConfigError",
    "RigError",
    "RigHealthError",
    "TriggerError",
    "TriggerTimeout",
]


class RigError(Exception):
    """Base of every error rig raises on purpose."""


class ConfigError(RigError, ValueError):
    """A rig configuration is invalid; ``problems`` lists every problem found (each names its key)."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = list(problems)
        super().__init__(f"{source}: {len(self.problems)} problem(s): " + "; ".join(self.problems))


class TriggerError(RigError):
    """A trigger output failed (line request refused, box not acknowledging, USB transfer failed)."""


class TriggerTimeout(TriggerError, TimeoutError):
    """A trigger device did not answer in time."""


class CameraError(RigError):
    """A camera operation failed; ``serial`` names the camera."""

    def __init__(self, serial: str, problem: str) -> None:
        self.serial = serial
        self.problem = problem
        super().__init__(f"camera {serial}: {problem}")


class CameraNotFound(CameraError, LookupError):
    """No connected camera has this serial number."""


class CameraTimeout(CameraError, TimeoutError):
    """A camera did not deliver (a frame, an answer) before its deadline."""


class CameraDisconnected(CameraError, ConnectionError):
    """A camera that was open stopped answering (unplugged, USB I/O error, network lost)."""


class CameraUnsupported(CameraError, NotImplementedError):
    """A camera lacks a setting, a value or an operation it was asked for; ``unsupported`` names each one."""

    def __init__(self, serial: str, problem: str, *, unsupported: Mapping[str, str] | None = None) -> None:
        self.unsupported = dict(unsupported or {})
        super().__init__(serial, problem)


class RigHealthError(RigError):
    """Some devices are not healthy: ``failures`` maps each failing device to its cause."""

    def __init__(self, failures: Mapping[str, str]) -> None:
        self.failures = dict(failures)
        super().__init__("; ".join(f"{dev}: {why}" for dev, why in self.failures.items()))
