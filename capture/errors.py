"""Exceptions of the capture package: one base, subclasses that keep the built-in meaning."""

from __future__ import annotations

__all__ = ["CaptureError", "JobCancelled"]


class CaptureError(Exception):
    """Base of every error capture raises on purpose."""


class JobCancelled(CaptureError):
    """Raised by the pipeline queue's progress callback inside a pipeline whose job was cancelled (a retake, the
    console): the reconstruction stops at its next progress report and the job ends ``cancelled``, not ``failed``.

    No built-in exception means "the work was called off" (``asyncio.CancelledError`` is a BaseException that
    would escape the queue's handler), so this one has only the capture base.
    """
