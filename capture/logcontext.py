"""The shoot a log record belongs to: every record logged during a shot or a pipeline job carries its shoot id.

The id lives in a :class:`contextvars.ContextVar`, set by :func:`shoot_context` around a shot (the daemon) and
around a pipeline job (the queue's worker). :func:`install_record_factory` makes every log record created
while it is set carry it as ``record.shoot_id`` (``None`` outside a shoot) and ``record.shoot_tag``
(``" [shoot ID]"``, or ``""``: ready for a format string, as the CLI's ``%(name)s%(shoot_tag)s``). A thread
does not inherit context variables: code that hands a shoot's work to other threads runs it in
:func:`contextvars.copy_context` (the pipeline's thread pools do, :mod:`recon.parallel`), so the records of
those threads carry the id too.
"""

from __future__ import annotations

import contextvars
import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["LOG_FORMAT", "current_shoot", "install_record_factory", "shoot_context"]

#: A log format naming the shoot of each record (needs :func:`install_record_factory`).
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s%(shoot_tag)s: %(message)s"

_SHOOT: contextvars.ContextVar[str | None] = contextvars.ContextVar("hairbooth_shoot_id", default=None)
_install_lock = threading.Lock()


def current_shoot() -> str | None:
    """The shoot id of the running shot or pipeline job in this context (None outside one)."""
    return _SHOOT.get()


@contextmanager
def shoot_context(shoot_id: str) -> Iterator[None]:
    """Within the block, log records of this context carry ``shoot_id`` (nested blocks: the innermost)."""
    token = _SHOOT.set(str(shoot_id))
    try:
        yield
    finally:
        _SHOOT.reset(token)


class _ShootRecordFactory:
    """Wraps the previous log record factory; adds ``shoot_id`` and ``shoot_tag`` to each record it makes."""

    def __init__(self, previous: Any) -> None:
        self.previous = previous

    def __call__(self, *args: Any, **kwargs: Any) -> logging.LogRecord:
        record: logging.LogRecord = self.previous(*args, **kwargs)
        shoot_id = _SHOOT.get()
        record.shoot_id = shoot_id
        record.shoot_tag = "" if shoot_id is None else f" [shoot {shoot_id}]"
        return record


def install_record_factory() -> None:
    """Make every log record carry ``shoot_id`` / ``shoot_tag`` (once per process; calling again does nothing).

    The daemon, the pipeline queue and the CLI call it, so their records have the fields whatever logging
    configuration the host program chose.
    """
    with _install_lock:
        if not isinstance(logging.getLogRecordFactory(), _ShootRecordFactory):
            logging.setLogRecordFactory(_ShootRecordFactory(logging.getLogRecordFactory()))
