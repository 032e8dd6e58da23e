"""The booth page and the technician console: static pages and their server (:mod:`ui.web.server`).

``create_web_app(daemon, config)`` is the daemon's API app with the pages, the console login and the
session-protected ``/web`` endpoints added; ``hairbooth daemon`` serves it with uvicorn.
"""

from __future__ import annotations

__all__ = ["create_web_app"]


def __getattr__(name: str):  # lazy: importing ui.web (e.g. for its static folder) need not load FastAPI
    if name == "create_web_app":
        from ui.web.server import create_web_app

        return create_web_app
    raise AttributeError(f"module 'ui.web' has no attribute {name!r}")
