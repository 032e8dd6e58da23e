"""The console's rig map: where each camera stands around the subject, from the rig calibration.

``GET /web/rig-map`` (console, ``rig``) -> ``{"calibration": id or null, "error": null or one line, "cameras":
[{"position", "serial", "name", "centre": [x, y, z] mm, "axis": [x, y, z]}]}``: every calibrated image of the
rig's calibration, matched to the rig's cameras by serial (a rig calibration names its images
``posNN_SERIAL.jpg``), else by position. World frame: +y up, +z toward the face, the head centre at the origin.
The page colours each camera by its state from ``/web/rig`` (src/rigmap.js).
"""

import re
import threading
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import Depends, FastAPI

from capture.api import Auth, Principal

__all__ = ["camera_places", "install_rigmap_routes"]

_POSITION = re.compile(r"pos0*(\d+)", re.IGNORECASE)


def camera_places(model: Any, cameras: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The calibrated place of each of the rig's ``cameras`` (``{position, serial}``) in ``model`` (a COLMAP model)."""
    by_serial = {str(c.get("serial")): c for c in cameras if c.get("serial")}
    by_position = {int(c["position"]): c for c in cameras if isinstance(c.get("position"), int)}
    out = []
    for im in model.images.values():
        stem = Path(im.name).stem
        cam = next((c for s, c in by_serial.items() if s and s in stem), None)
        if cam is None:
            m = _POSITION.search(stem)
            cam = by_position.get(int(m.group(1))) if m else None
        centre, axis = im.centre, im.rotation[2]
        out.append({"position": None if cam is None else cam.get("position"),
                    "serial": None if cam is None else cam.get("serial"), "name": im.name,
                    "centre": np.round(centre, 1).tolist(), "axis": np.round(axis, 4).tolist()})
    return sorted(out, key=lambda c: (c["position"] is None, c["position"] or 0, c["name"]))


def install_rigmap_routes(app: FastAPI, daemon: Any, auth: Auth, config: Any) -> None:
    """Add ``GET /web/rig-map`` (module docstring) to ``app``; the calibration is read once per change of its folder."""
    AsRig = Annotated[Principal, Depends(auth.require("rig"))]
    cache: dict[str, Any] = {}
    lock = threading.Lock()

    def load() -> tuple[Any, str | None, str | None]:
        from capture.calibration import rig_calibration

        folder = getattr(config, "calibration_dir", None)
        try:
            stamp = max((p.stat().st_mtime_ns for p in Path(folder).iterdir()), default=0) if folder else 0
        except OSError:
            stamp = -1
        with lock:
            if cache.get("stamp") == (folder, stamp):
                return cache["model"], cache["ref"], cache["error"]
        try:
            cal = rig_calibration(config)
            model, ref, error = cal.model, cal.ref, None
        except Exception as exc:  # any reason the rig has no usable calibration is said, in one line
            model, ref, error = None, None, str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        with lock:
            cache.update(stamp=(folder, stamp), model=model, ref=ref, error=error)
        return model, ref, error

    @app.get("/web/rig-map")
    def rig_map(who: AsRig) -> dict[str, Any]:
        model, ref, error = load()
        cams = [{"position": e.position, "serial": e.serial} for e in daemon.devices.entries]
        return {"calibration": ref, "error": error, "cameras": [] if model is None else camera_places(model, cams)}
