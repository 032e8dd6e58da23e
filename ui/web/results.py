"""What a shoot folder holds for the pages: the hairstyle and its exports, previews, the reference photo, the
booth's keep/retake decision.

The pipeline writes its outputs into the shoot: ``recon/`` (cloud, its preview, per-stage files) and
``hair/`` (the hairstyle in its export formats, the fit preview, the report). Until ``recon/pipeline.py``
fixes the names, files are found by folder and extension, preferring the names the demo uses
(``hair.hair``, ``hair.usdc`` …, ``preview.png``, ``cloud.ply``). ``truth/`` (synthetic shoots' ground
truth) is never offered as a result, and cover strands / meshes are never offered as the hairstyle.

The reference photo is the photo of the most frontal camera: the one whose optical axis (camera +z, in
the world ``Rᵀ·(0, 0, 1)``, i.e. the third row of the world-to-camera rotation) points most along world
−z — at the face, which is at +z of the head centre — chosen among the cameras that delivered.

The booth's decision is kept in ``booth.json`` beside the manifest (written atomically; the images, the
manifest and the calibration are never touched), with every decision in ``history``.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capture.store import atomic_write_json
from recon.colmap_model import ColmapModel, read_model

__all__ = [
    "DECISION_FILE",
    "EXPORT_FORMATS",
    "Outputs",
    "decision_word",
    "find_outputs",
    "frontal_camera",
    "hair_colour",
    "read_decision",
    "record_decision",
    "viewing_directions",
]

log = logging.getLogger(__name__)

DECISION_FILE = "booth.json"
#: hairstyle export formats by extension (what the console offers to download)
EXPORT_FORMATS: Mapping[str, str] = {".hair": "hair", ".usdc": "usdc", ".usda": "usda", ".usd": "usd", ".abc": "abc",
                                     ".ply": "ply", ".data": "data"}
#: file stems in hair/ that are not the hairstyle (intermediate strands, meshes, clouds)
_NOT_HAIRSTYLE = ("cover", "truth", "scalp", "head", "cloud", "mesh", "db", "examples", "wisps")
_PREVIEW_EXTS = (".png", ".jpg", ".jpeg")
_decision_lock = threading.Lock()


@dataclass(frozen=True)
class Outputs:
    """Pipeline outputs of one shoot, as paths relative to the shoot folder (``None``/empty where absent)."""

    hair: str | None
    exports: tuple[tuple[str, str], ...]  # (format, relative path)
    cloud: str | None
    cloud_preview: str | None
    fit_preview: str | None
    report: str | None

    def to_json(self) -> dict[str, Any]:
        return {"hair": self.hair, "exports": [{"format": f, "path": p} for f, p in self.exports], "cloud": self.cloud,
                "cloud_preview": self.cloud_preview, "fit_preview": self.fit_preview, "report": self.report}


def _files(folder: Path) -> list[Path]:
    """Regular files directly in ``folder`` (no hidden or temporary ones), sorted by name."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file() and not p.is_symlink() and not p.name.startswith("."))


def _is_hairstyle(p: Path) -> bool:
    stem = p.stem.lower()
    return p.suffix.lower() in EXPORT_FORMATS and not any(stem.startswith(bad) for bad in _NOT_HAIRSTYLE)


def _pick_preview(files: Sequence[Path], words: Sequence[str]) -> Path | None:
    images = [p for p in files if p.suffix.lower() in _PREVIEW_EXTS]
    for w in words:
        for p in images:
            if w in p.stem.lower():
                return p
    return images[0] if images else None


def find_outputs(shoot_dir: str | Path) -> Outputs:
    """The pipeline outputs in ``shoot_dir`` (see the module docstring for the search)."""
    root = Path(shoot_dir)
    hair_files = _files(root / "hair")
    recon_files = _files(root / "recon")

    def rel(p: Path | None) -> str | None:
        return None if p is None else p.relative_to(root).as_posix()

    strands = [p for p in hair_files if _is_hairstyle(p)]
    hair = next((p for p in strands if p.name == "hair.hair"), None)
    hair = hair or next((p for p in strands if p.suffix.lower() == ".hair"), None)
    hair = hair or next((p for p in recon_files if _is_hairstyle(p) and p.suffix.lower() == ".hair"), None)
    if hair is not None and hair.parent == root / "hair":
        same = [p for p in strands if p.stem == hair.stem]
        exports = same or strands
    else:
        exports = strands
    order = list(EXPORT_FORMATS)
    exports = sorted(exports, key=lambda p: (order.index(p.suffix.lower()), p.name))
    cloud = next((p for p in recon_files if p.suffix.lower() == ".ply" and "cloud" in p.stem.lower()), None)
    report = next((p for p in (root / "hair" / "report.json", root / "recon" / "report.json") if p.is_file()), None)
    return Outputs(
        hair=rel(hair),
        exports=tuple((EXPORT_FORMATS[p.suffix.lower()], rel(p) or "") for p in exports),
        cloud=rel(cloud),
        cloud_preview=rel(_pick_preview(recon_files, ("cloud", "preview"))),
        fit_preview=rel(_pick_preview(hair_files, ("preview", "fit", "cluster"))),
        report=rel(report),
    )


# ---------------------------------------------------------------------------------------------- reference photo
def viewing_directions(qvecs: np.ndarray) -> np.ndarray:
    """``(N, 4)`` world-to-camera quaternions ``(qw, qx, qy, qz)`` → ``(N, 3)`` float64 unit optical axes in the world.

    The axis is ``Rᵀ·(0, 0, 1)``: the third row of ``R`` (COLMAP's quaternion convention, normalised first).
    """
    q = np.asarray(qvecs, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)


def frontal_camera(model: ColmapModel, names: Iterable[str] | None = None) -> str | None:
    """Name of the image whose camera looks most along world −z (at the face); among ``names`` if given.

    Ties (cameras equally frontal within 1e-9) go to the more level camera (smaller |axis y|).
    """
    allowed = None if names is None else set(names)
    images = [im for im in model.images.values() if allowed is None or im.name in allowed]
    if not images:
        return None
    axes = viewing_directions(np.stack([im.qvec for im in images]))
    order = np.lexsort((np.abs(axes[:, 1]), np.round(axes[:, 2], 9)))  # primary: the most negative z
    return images[int(order[0])].name


#: hair pixels a photo's mask must hold for its median colour to stand for the hair
MIN_HAIR_PIXELS = 400


def hair_colour(shoot_dir: str | Path, photo: str | None) -> list[int] | None:
    """The captured hair colour ``[r, g, b]`` (0..255): the median of the photo's pixels under its hair mask
    (``recon/views/<stem>.mask.png``, the segment stage's), or None without a mask or with too little hair."""
    import cv2

    if not photo:
        return None
    root = Path(shoot_dir)
    stem = Path(photo).relative_to("images").with_suffix("").as_posix().replace("/", "__") \
        if photo.startswith("images/") else Path(photo).stem
    mask_path = root / "recon" / "views" / f"{stem}.mask.png"
    if not mask_path.is_file():
        return None
    image = cv2.imread(str(root / photo), cv2.IMREAD_COLOR)
    mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
    if image is None or mask is None:
        return None
    if mask.shape != image.shape[:2]:
        mask = cv2.resize(mask, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
    hair = image[mask > 127]
    if len(hair) < MIN_HAIR_PIXELS:
        return None
    b, g, r = (int(v) for v in np.median(hair, axis=0))
    return [r, g, b]


def reference_image(shoot_dir: str | Path, manifest: Mapping[str, Any] | None) -> str | None:
    """``images/<name>`` of the most frontal camera that delivered (relative to the shoot), or None."""
    root = Path(shoot_dir)
    if not manifest:
        return None
    ok = {Path(str(c.get("file", ""))).name: str(c.get("file")) for c in manifest.get("cameras") or []
          if c.get("status") == "ok" and c.get("file")}
    if not ok:
        return None
    calib = root / str((manifest.get("calibration") or {}).get("dir") or "calibration")
    try:
        model = read_model(calib)
    except (OSError, ValueError) as exc:  # ColmapModelError is a ValueError
        log.warning("shoot %s: calibration unreadable (%s); no reference photo", root.name, exc)
        return None
    name = frontal_camera(model, ok)
    if name is None or not (root / ok[name]).is_file():
        return None
    return ok[name]


# ---------------------------------------------------------------------------------------------- decisions
def read_decision(shoot_dir: str | Path) -> dict[str, Any] | None:
    """The booth's decision record of a shoot (``booth.json``), None when there is none (or it is unreadable,
    nested too deep for the decoder included)."""
    try:
        d = json.loads((Path(shoot_dir) / DECISION_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    return d if isinstance(d, dict) else None


def decision_word(record: Mapping[str, Any] | None) -> str | None:
    """``"keep"``, ``"retake"`` or None (undecided) for a decision record of :func:`read_decision`."""
    if not record or not isinstance(record.get("keep"), bool):
        return None
    return "keep" if record["keep"] else "retake"


def record_decision(shoot_dir: str | Path, shot_id: str, keep: bool, *, by: str,
                    at: _dt.datetime | None = None) -> dict[str, Any]:
    """Record keep (True) or retake (False) for ``shot_id`` in ``booth.json`` (atomic rewrite); returns the record.

    ``by`` names who decided (the session role). Earlier decisions stay in ``history``.
    """
    root = Path(shoot_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"shoot folder {root} does not exist")
    when = (at or _dt.datetime.now(_dt.UTC)).isoformat()
    with _decision_lock:
        old = read_decision(root) or {}
        history = [h for h in old.get("history", []) if isinstance(h, dict)]
        entry = {"keep": bool(keep), "at": when, "by": by}
        record = {"format": "hairbooth-booth-decision", "version": 1, "shoot_id": shot_id, "keep": bool(keep),
                  "decided_at": when, "by": by, "history": [*history, entry]}
        atomic_write_json(root / DECISION_FILE, record)
    return record
