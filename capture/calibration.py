"""The rig calibration a shot is checked against and stored with.

A shot needs the rig's COLMAP calibration twice: verification compares every frame's size with its camera's
calibrated size (:meth:`Calibration.size`), and storing copies the model — only the images of this shoot — and
its ``calibration.json`` record into the shoot's ``calibration/`` folder (:meth:`Calibration.subset`,
:meth:`Calibration.write_record`), so the shoot names its calibration the way :func:`recon.shoot.load_shoot`
checks it. :func:`load_calibration` reads it once when the daemon starts; without one no shoot can be stored
(:class:`CalibrationMissing`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from capture.errors import CaptureError
from capture.files import PRIVATE, Privacy
from capture.store import atomic_write_bytes
from recon.calibrate import CALIBRATION_FILE
from recon.calibrate import load_calibration as recon_load_calibration
from recon.colmap_model import ColmapModel, Image, Point3D
from recon.errors import ReconError

__all__ = ["Calibration", "CalibrationMissing", "load_calibration", "rig_calibration"]


class CalibrationMissing(CaptureError, FileNotFoundError):
    """The rig has no usable calibration (``store.calibration`` in the config), so no shoot can be stored."""


@dataclass(frozen=True)
class Calibration:
    """The rig's COLMAP calibration; ``ref`` is its id as :mod:`recon.calibrate` names it (the ``calibration_id``
    of its ``calibration.json`` record, else ``<folder name>@<digest>``), ``record`` that JSON record ({} if none).
    """

    model: ColmapModel
    ref: str
    source: Path
    record: dict[str, Any] = field(default_factory=dict)

    def size(self, name: str) -> tuple[int, int] | None:
        """``(width, height)`` px of the calibration camera of image ``name`` (None if it is not calibrated).

        The calibration is of the sensor frame, so this is compared with a frame's stored size
        (:func:`recon.imagefile.image_size`), never with its size after EXIF orientation."""
        im = self._image(name)
        if im is None:
            return None
        cam = self.model.cameras.get(im.camera_id)
        return None if cam is None else (int(cam.width), int(cam.height))

    def _image(self, name: str) -> Image | None:
        """The calibration image of a shoot image ``name``: by that name, else by the rig's name for it (a
        ``posNN_SERIAL.png`` frame is ``posNN_SERIAL.jpg`` in a rig calibration)."""
        for n in dict.fromkeys((name, str(Path(name).with_suffix(".jpg")))):
            try:
                return self.model.image_by_name(n)
            except KeyError:
                continue
        return None

    def subset(self, names: Iterable[str]) -> ColmapModel:
        """The model restricted to ``names`` (cameras they use; point tracks to kept images)."""
        want = {im.name for im in (self._image(n) for n in names) if im is not None}
        images = {i: im for i, im in self.model.images.items() if im.name in want}
        cameras = {c: self.model.cameras[c] for c in {im.camera_id for im in images.values()} if c in self.model.cameras}
        keep = np.array(sorted(images), dtype=np.int64)
        points: dict[int, Point3D] = {}
        for pid, pt in self.model.points3D.items():
            m = np.isin(pt.image_ids, keep)
            if m.any():
                points[pid] = replace(pt, image_ids=pt.image_ids[m], point2D_idxs=pt.point2D_idxs[m])
        kept_pts = np.array(sorted(points), dtype=np.int64)
        images = {
            i: replace(im, point3D_ids=np.where(np.isin(im.point3D_ids, kept_pts), im.point3D_ids, -1))
            for i, im in images.items()
        }
        return ColmapModel(cameras, images, points)

    def write_record(self, calib_dir: Path, *, privacy: Privacy = PRIVATE) -> None:
        """Copy the rig calibration's ``calibration.json`` into a shoot's ``calibration/`` (when it has one), so
        the shoot names its calibration the way :func:`recon.shoot.load_shoot` checks it; the copy is private
        (:mod:`capture.files`)."""
        if self.record:
            atomic_write_bytes(calib_dir / CALIBRATION_FILE, (json.dumps(self.record, indent=2) + "\n").encode("utf-8"),
                               privacy=privacy)


def load_calibration(directory: str | Path | None) -> Calibration:
    """Read the rig calibration (COLMAP text or binary model, optional ``calibration.json``) from ``directory``."""
    if directory is None:
        raise CalibrationMissing("no calibration configured (store.calibration in the rig config): a shoot needs one")
    d = Path(directory)
    try:
        ref, model, record = recon_load_calibration(d)
    except FileNotFoundError as exc:
        raise CalibrationMissing(f"calibration {d}: no COLMAP model there ({exc.strerror or exc})") from None
    except (ReconError, OSError) as exc:
        raise CaptureError(f"calibration {d}: {exc}") from None
    problems = model.check()
    if problems:
        raise CaptureError(f"calibration {d}: " + "; ".join(problems[:5]))
    return Calibration(model, ref, d, dict(record))


def rig_calibration(config: Any) -> Calibration:
    """The calibration of the rig ``config`` (:class:`rig.config.RigConfig`) names, as the daemon starts with it
    and ``hairbooth rig check`` checks it: :func:`load_calibration` of ``store.calibration``, which must be of this
    rig when its record names one (CaptureError otherwise)."""
    calibration = load_calibration(config.calibration_dir)
    rig = calibration.record.get("rig_id")
    if isinstance(rig, str) and rig and rig != config.rig_id:
        raise CaptureError(f"calibration {config.calibration_dir} is of rig {rig!r}, this rig is {config.rig_id!r}")
    return calibration
