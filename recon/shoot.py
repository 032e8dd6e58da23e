"""The shoot folder: the contract between the capture daemon, the hardware mocks and reconstruction.

Layout of one shoot (``<dir>`` below)::

    manifest.json                 what was shot (schema below)
    images/pos07_SN4DA1C3.jpg     one image per camera, named by rig position (2+ digits) and camera serial: a
                                  JPEG (DSLRs), PNG or TIFF (``.png``/``.tif``, machine-vision cameras); the
                                  calibration's size or a whole multiple of it (a full-size frame, read downscaled)
    raw/pos07_SN4DA1C3.dng        optional: the camera's RAW file (any suffix), kept beside the working image
    calibration/cameras.txt       a COLMAP text model whose image names are the file names in images/
    calibration/images.txt
    calibration/points3D.txt
    plates/pos07_SN4DA1C3.jpg     optional: clean plates (the empty booth), same names as images/
    truth/strands.hair            synthetic shoots only: ground-truth strands (mm, project world frame)
    truth/head.ply                                      head/body mesh
    truth/masks/pos07_SN4DA1C3.png                      hair mask per view, uint8 0 / 255
    truth/orientation/pos07_SN4DA1C3.png                2D orientation per view, uint16 (see below)

``manifest.json`` (version 1)::

    {"format": "hairbooth-shoot", "version": 1,
     "shoot_id": "...", "rig_id": "...", "synthetic": false,
     "calibration": {"dir": "calibration", "ref": "<calibration id>"},
     "trigger_time": "2026-12-13T11:00:00.000000+00:00",   # ISO 8601 with a UTC offset
     "status": "complete" | "partial" | "failed",
     "cameras": [{"position": 7, "serial": "SN4DA1C3", "file": "images/pos07_SN4DA1C3.jpg",
                  "timestamp": "<ISO 8601>", "bytes": 123456, "sha256": "<64 hex>",
                  "status": "ok" | "failed", "error": "<why, for failed>",
                  "exposure_time": "<ISO 8601>" | null,              # optional (older shoots: absent)
                  "sync": "feedback" | "exif" | "unverified",       # optional (absent reads as "unverified")
                  "raw": {"file": "raw/pos07_SN4DA1C3.cr2", "bytes": 25000000, "sha256": "<64 hex>",
                          "developed": false}}, ...],   # optional: the RAW beside the image (developed: the
                                                        # image was developed from it, a RAW-only camera)
     "plates": "plates" | null,
     "truth": {"strands": "truth/strands.hair", "head": "truth/head.ply",
               "masks": "truth/masks", "orientation": "truth/orientation"} | null,
     "capture": {...}}                                     # optional, written by the capture daemon

``capture`` (optional; absent in shoots not made by the daemon) is a JSON object the capture daemon owns:
its state history (``[{"state", "at", "note"}]``), the fire report, verification results and timings. It is
kept verbatim (:attr:`Manifest.capture`); recon only checks that it is an object.

A camera with status ``failed`` has no image (its ``bytes``/``sha256`` are null). ``complete`` means every
camera is ``ok``; ``partial`` that some are; ``failed`` that none is.

A camera's ``timestamp`` is when its frame reached the host; ``exposure_time`` is when it was exposed as far as
hardware can tell, and ``sync`` how (:data:`SYNC_LEVELS`, defined by the capture daemon, ``capture.sync``):
``feedback`` — measured by the trigger's X-contact feedback line; ``exif`` — the camera's EXIF time, its clock
corrected by the offset read back when the shot was armed (good to about a second: a coarse check only);
``unverified`` — a new file appeared in the shot window, nothing more (``exposure_time`` null). A manifest
written before these keys existed reads as ``unverified``.

Orientation maps store the image-plane angle ``θ ∈ [0, π)`` of the projected strand direction, measured
from the +u axis (right) toward +v (down) — pixel coordinates as in :mod:`recon.colmap_model`. PNG value
0 means "no hair here"; ``v ∈ [1, 65535]`` means ``θ = (v - 1) · π / 65535`` (:func:`encode_orientation`,
:func:`decode_orientation`).

:func:`load_shoot` validates everything and raises one :class:`~recon.errors.ShootError` listing every
problem; :class:`ShootWriter` writes a folder that passes it.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from recon.colmap_model import ColmapModel, Image, read_model, write_model
from recon.errors import ColmapModelError, ShootError
from recon.imagefile import WorkingSizeError, image_kind, image_size, imread, working_scale

__all__ = [
    "CAMERA_STATUSES",
    "MANIFEST_NAME",
    "MAX_NESTING",
    "SHOOT_STATUSES",
    "SYNC_LEVELS",
    "CameraRecord",
    "Manifest",
    "NestedTooDeep",
    "Shoot",
    "ShootWriter",
    "decode_orientation",
    "encode_orientation",
    "file_digest",
    "image_name",
    "load_shoot",
    "nested_deeper_than",
    "parse_bounded",
    "parse_manifest",
    "read_manifest",
]

log = logging.getLogger(__name__)

MANIFEST_NAME = "manifest.json"
FORMAT = "hairbooth-shoot"
VERSION = 1
CAMERA_STATUSES = ("ok", "failed")
#: how a camera's exposure time is known, strongest first (module docstring)
SYNC_LEVELS = ("feedback", "exif", "unverified")
SHOOT_STATUSES = ("complete", "partial", "failed")
_SERIAL = re.compile(r"^[A-Za-z0-9-]{1,64}$")
_SHA = re.compile(r"^[0-9a-f]{64}$")
_NODE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,31}$")
MAX_NESTING = 64
"""How deep lists and objects may nest in a manifest (a real one nests about 6 deep). Bounded because the
JSON decoder and everything after it (validation, ``repr`` in messages) recurse: a file nested thousands
deep would otherwise end a command with a RecursionError instead of naming the file."""


#: suffixes of a shoot's working images (JPEG first: the name a rig calibration gives every camera)
IMAGE_SUFFIXES = (".jpg", ".png", ".tif")
_RAW_SUFFIX = re.compile(r"^\.[a-z0-9]{2,4}$")


def image_name(position: int, serial: str, suffix: str = ".jpg") -> str:
    """File name of a camera's image: ``pos07_SN4DA1C3.jpg`` (position zero-padded to 2 digits; ``suffix`` one of
    :data:`IMAGE_SUFFIXES`, or a RAW file's lower-case suffix for ``raw/``)."""
    if not _SERIAL.match(serial):
        raise ShootError("-", [f"camera serial {serial!r} must be 1-64 letters, digits or '-'"])
    if int(position) < 0:
        raise ShootError("-", [f"rig position must be >= 0, got {position}"])
    if not _RAW_SUFFIX.match(suffix):
        raise ShootError("-", [f"image suffix {suffix!r} must be '.' and 2-4 lower-case letters or digits"])
    return f"pos{int(position):02d}_{serial}{suffix}"


def image_suffix(data: bytes) -> str:
    """The working-image suffix for encoded image bytes (:data:`IMAGE_SUFFIXES`; JPEG when not PNG or TIFF)."""
    kind = image_kind(data)
    return ".png" if kind == "png" else ".tif" if kind == "tiff" else ".jpg"


def file_digest(path: str | Path) -> tuple[int, str]:
    """``(size in bytes, SHA-256 hex)`` of a file."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return size, h.hexdigest()


def encode_orientation(angle: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(H, W)`` angles (rad, any real; taken mod π) + validity → ``(H, W)`` uint16 PNG values."""
    a = np.mod(np.asarray(angle, dtype=np.float64), np.pi)
    v = (np.rint(a * (65535.0 / np.pi)).astype(np.int64) % 65535) + 1
    return np.where(np.asarray(valid, dtype=bool), v, 0).astype(np.uint16)


def decode_orientation(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uint16 orientation PNG values → ``(angle (H, W) float32 in [0, π), valid (H, W) bool)``."""
    v = np.asarray(values).astype(np.float64)
    valid = v > 0
    return np.where(valid, (v - 1.0) * (np.pi / 65535.0), 0.0).astype(np.float32), valid


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat()


def _iso(t: _dt.datetime | str | None) -> str:
    if t is None:
        return _now()
    if isinstance(t, _dt.datetime):
        if t.tzinfo is None:
            raise ShootError("-", [f"timestamp {t} must be timezone-aware"])
        return t.isoformat()
    return str(t)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------- records
@dataclass(frozen=True)
class CameraRecord:
    """One camera's entry in the manifest. ``file`` is relative to the shoot folder (``images/<name>``)."""

    position: int
    serial: str
    file: str
    timestamp: str
    status: str = "ok"
    size: int | None = None
    sha256: str | None = None
    error: str | None = None
    exposure_time: str | None = None
    sync: str = "unverified"
    raw: dict[str, Any] | None = None
    node: str | None = None

    @property
    def name(self) -> str:
        """The bare image name (as in the COLMAP calibration)."""
        return Path(self.file).name

    @property
    def rig_name(self) -> str:
        """The rig's name for this camera's image, ``posNN_SERIAL.jpg``, whatever the file's format: what a rig
        calibration calls it (a PNG or TIFF frame is found in the calibration under this name too)."""
        return image_name(self.position, self.serial)

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "position": self.position,
            "serial": self.serial,
            "file": self.file,
            "timestamp": self.timestamp,
            "bytes": self.size,
            "sha256": self.sha256,
            "status": self.status,
        }
        if self.error:
            d["error"] = self.error
        d["exposure_time"] = self.exposure_time
        d["sync"] = self.sync
        if self.raw is not None:
            d["raw"] = self.raw
        if self.node is not None:
            d["node"] = self.node
        return d


@dataclass(frozen=True)
class Manifest:
    """The parsed ``manifest.json``."""

    shoot_id: str
    rig_id: str
    calibration_ref: str
    trigger_time: str
    status: str
    cameras: tuple[CameraRecord, ...]
    synthetic: bool = False
    calibration_dir: str = "calibration"
    plates: str | None = None
    truth: dict[str, str] | None = None
    capture: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "shoot_id": self.shoot_id,
            "rig_id": self.rig_id,
            "synthetic": self.synthetic,
            "calibration": {"dir": self.calibration_dir, "ref": self.calibration_ref},
            "trigger_time": self.trigger_time,
            "status": self.status,
            "cameras": [c.to_json() for c in self.cameras],
            "plates": self.plates,
            "truth": self.truth,
        }
        if self.capture is not None:
            d["capture"] = self.capture
        return d

    @property
    def ok_cameras(self) -> tuple[CameraRecord, ...]:
        return tuple(c for c in self.cameras if c.status == "ok")


def _check_time(value: Any, what: str, problems: list[str]) -> None:
    if not isinstance(value, str):
        problems.append(f"manifest: {what} must be an ISO 8601 string, got {value!r}")
        return
    try:
        t = _dt.datetime.fromisoformat(value)
    except ValueError:
        problems.append(f"manifest: {what} {value!r} is not ISO 8601")
        return
    if t.tzinfo is None:
        problems.append(f"manifest: {what} {value!r} has no UTC offset")


def nested_deeper_than(value: Any, limit: int) -> bool:
    """Whether lists and dicts nest more than ``limit`` levels deep in ``value`` (walked without recursion)."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children)
    return False


class NestedTooDeep(ValueError):
    """A decoded file nests lists and objects deeper than :data:`MAX_NESTING` (or its parser recursed too deep)."""


def parse_bounded(parse: Callable[[str], Any], text: str) -> Any:
    """``parse(text)`` (``json.loads``, ``tomllib.loads``), refused with :class:`NestedTooDeep` when the result
    nests deeper than :data:`MAX_NESTING` or the parser itself gave up on the depth (RecursionError); the
    parser's own errors pass through."""
    try:
        data = parse(text)
    except RecursionError:
        raise NestedTooDeep(f"nested deeper than {MAX_NESTING} levels") from None
    if nested_deeper_than(data, MAX_NESTING):
        raise NestedTooDeep(f"nested deeper than {MAX_NESTING} levels")
    return data


def read_manifest(path: str | Path, problems: list[str]) -> tuple[dict[str, Any], Manifest] | None:
    """Read and validate the manifest file ``path``: ``(its decoded JSON, the parsed manifest)``, or None when
    it is unusable. Every problem is appended to ``problems`` as one line: missing or unreadable, not JSON,
    nested deeper than :data:`MAX_NESTING`, or schema problems (:func:`parse_manifest`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        problems.append(f"{MANIFEST_NAME} is missing")
        return None
    except UnicodeDecodeError as exc:
        problems.append(f"{MANIFEST_NAME} is not valid JSON: {exc}")
        return None
    except OSError as exc:
        problems.append(f"{MANIFEST_NAME} cannot be read: {exc.strerror or exc}")
        return None
    try:
        data = parse_bounded(json.loads, text)
    except NestedTooDeep as exc:
        problems.append(f"{MANIFEST_NAME} is {exc}")
        return None
    except json.JSONDecodeError as exc:
        problems.append(f"{MANIFEST_NAME} is not valid JSON: {exc}")
        return None
    manifest = parse_manifest(data, problems)
    return None if manifest is None else (data, manifest)


def parse_manifest(data: Any, problems: list[str]) -> Manifest | None:
    """Validate a decoded manifest; append every schema problem to ``problems``. None if unusable."""
    if not isinstance(data, dict):
        problems.append("manifest: top level must be a JSON object")
        return None
    if data.get("format") != FORMAT:
        problems.append(f"manifest: format must be {FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != VERSION:
        problems.append(f"manifest: version must be {VERSION}, got {data.get('version')!r}")
    for key in ("shoot_id", "rig_id"):
        if not isinstance(data.get(key), str) or not data.get(key):
            problems.append(f"manifest: {key} must be a non-empty string, got {data.get(key)!r}")
    calib = data.get("calibration")
    if not isinstance(calib, dict) or not isinstance(calib.get("dir"), str) or not isinstance(calib.get("ref"), str):
        problems.append(f"manifest: calibration must be {{'dir': str, 'ref': str}}, got {calib!r}")
        calib = {"dir": "calibration", "ref": ""}
    _check_time(data.get("trigger_time"), "trigger_time", problems)
    status = data.get("status")
    if status not in SHOOT_STATUSES:
        problems.append(f"manifest: status must be one of {SHOOT_STATUSES}, got {status!r}")
    if not isinstance(data.get("synthetic", False), bool):
        problems.append(f"manifest: synthetic must be true or false, got {data.get('synthetic')!r}")
    plates = data.get("plates")
    if plates is not None and not isinstance(plates, str):
        problems.append(f"manifest: plates must be a folder name or null, got {plates!r}")
        plates = None
    truth = data.get("truth")
    if truth is not None:
        want = ("strands", "head", "masks", "orientation")
        if not isinstance(truth, dict) or any(not isinstance(truth.get(k), str) for k in want):
            problems.append(f"manifest: truth must be null or an object with string entries {want}, got {truth!r}")
            truth = None
    capture = data.get("capture")
    if capture is not None and not isinstance(capture, dict):
        problems.append(f"manifest: capture must be an object when present, got {type(capture).__name__}")
        capture = None
    cams = data.get("cameras")
    if not isinstance(cams, list) or not cams:
        problems.append("manifest: cameras must be a non-empty list")
        cams = []
    records = []
    seen: dict[str, dict[Any, int]] = {"position": {}, "serial": {}}
    for i, c in enumerate(cams):
        where = f"manifest: cameras[{i}]"
        if not isinstance(c, dict):
            problems.append(f"{where} must be an object")
            continue
        pos, serial, status_c = c.get("position"), c.get("serial"), c.get("status")
        bad = False
        if not isinstance(pos, int) or isinstance(pos, bool) or pos < 0:
            problems.append(f"{where}: position must be an integer >= 0, got {pos!r}")
            bad = True
        if not isinstance(serial, str) or not _SERIAL.match(serial):
            problems.append(f"{where}: serial must be 1-64 letters, digits or '-', got {serial!r}")
            bad = True
        where = f"manifest: camera pos {pos} serial {serial}"
        if status_c not in CAMERA_STATUSES:
            problems.append(f"{where}: status must be one of {CAMERA_STATUSES}, got {status_c!r}")
            bad = True
        _check_time(c.get("timestamp"), f"camera pos {pos} timestamp", problems)
        exposure = c.get("exposure_time")
        if exposure is not None:
            _check_time(exposure, f"camera pos {pos} exposure_time", problems)
        sync = c.get("sync", "unverified")
        if sync not in SYNC_LEVELS:
            problems.append(f"{where}: sync must be one of {SYNC_LEVELS}, got {sync!r}")
            sync = "unverified"
        if sync != "unverified" and exposure is None:
            problems.append(f"{where}: sync {sync!r} needs an exposure_time")
        file = c.get("file")
        if not bad:
            assert isinstance(pos, int) and isinstance(serial, str)  # validated above
            allowed = [f"images/{image_name(pos, serial, sfx)}" for sfx in IMAGE_SUFFIXES]
            if file not in allowed:
                problems.append(f"{where}: file must be {allowed[0]!r} (or .png, .tif), got {file!r}")
                file = allowed[0]
            for key, val in (("position", pos), ("serial", serial)):
                if val in seen[key]:
                    problems.append(f"{where}: {key} {val} is also used by cameras[{seen[key][val]}]")
                seen[key][val] = i
        size, sha = c.get("bytes"), c.get("sha256")
        if status_c == "ok":
            if not isinstance(size, int) or isinstance(size, bool) or size < 0:
                problems.append(f"{where}: bytes must be an integer >= 0, got {size!r}")
                bad = True
            if not isinstance(sha, str) or not _SHA.match(sha):
                problems.append(f"{where}: sha256 must be 64 lowercase hex digits, got {sha!r}")
                bad = True
        raw = c.get("raw")
        if raw is not None and not bad:
            assert isinstance(pos, int) and isinstance(serial, str)
            stem = Path(image_name(pos, serial)).stem
            rf = raw.get("file") if isinstance(raw, dict) else None
            ok_raw = (isinstance(raw, dict) and isinstance(rf, str) and rf.startswith(f"raw/{stem}.")
                      and bool(_RAW_SUFFIX.match(Path(rf).suffix)) and isinstance(raw.get("bytes"), int)
                      and isinstance(raw.get("sha256"), str) and bool(_SHA.match(raw["sha256"]))
                      and isinstance(raw.get("developed", False), bool))
            if not ok_raw:
                problems.append(f"{where}: raw must be {{'file': 'raw/{stem}.<suffix>', 'bytes': int, 'sha256': hex, "
                                f"'developed': bool}}, got {raw!r}")
                raw = None
        node = c.get("node")
        if node is not None and not (isinstance(node, str) and _NODE.match(node)):
            problems.append(f"{where}: node must be a capture node's name (1-32 letters, digits, '_' or '-'), got {node!r}")
            node = None
        if not bad:
            assert isinstance(pos, int) and isinstance(serial, str) and isinstance(status_c, str)  # validated above
            records.append(
                CameraRecord(
                    pos, serial, str(file), str(c.get("timestamp")), status_c, size, sha,
                    c.get("error"), None if exposure is None else str(exposure), str(sync), raw, node,
                )
            )
    if status in SHOOT_STATUSES and records:
        n_ok = sum(r.status == "ok" for r in records)
        implied = "complete" if n_ok == len(cams) else ("failed" if n_ok == 0 else "partial")
        if status != implied:
            problems.append(f"manifest: status is {status!r} but {n_ok} of {len(cams)} cameras are ok (that is {implied!r})")
    return Manifest(
        shoot_id=str(data.get("shoot_id")),
        rig_id=str(data.get("rig_id")),
        calibration_ref=str(calib.get("ref")),
        trigger_time=str(data.get("trigger_time")),
        status=str(status),
        cameras=tuple(records),
        synthetic=bool(data.get("synthetic", False)),
        calibration_dir=str(calib.get("dir")),
        plates=plates,
        truth=truth,
        capture=capture,
    )


# ---------------------------------------------------------------------------------------------- the shoot
@dataclass
class Shoot:
    """A validated shoot folder (see the module docstring for the layout)."""

    root: Path
    manifest: Manifest
    calibration: ColmapModel

    @property
    def cameras(self) -> tuple[CameraRecord, ...]:
        """The cameras that delivered an image, in manifest order."""
        return self.manifest.ok_cameras

    def image_path(self, cam: CameraRecord) -> Path:
        return self.root / cam.file

    def plate_path(self, cam: CameraRecord) -> Path | None:
        return None if self.manifest.plates is None else self.root / self.manifest.plates / cam.name

    def mask_path(self, cam: CameraRecord) -> Path | None:
        t = self.manifest.truth
        return None if t is None else self.root / t["masks"] / (Path(cam.name).stem + ".png")

    def orientation_path(self, cam: CameraRecord) -> Path | None:
        t = self.manifest.truth
        return None if t is None else self.root / t["orientation"] / (Path(cam.name).stem + ".png")

    def truth_path(self, what: str) -> Path | None:
        """``truth_path("strands")`` or ``("head")``; None for a shoot without ground truth."""
        t = self.manifest.truth
        return None if t is None else self.root / t[what]

    def colmap_image(self, cam: CameraRecord) -> Image:
        """The calibration's pose of this camera's image (by its file name, else by the rig's name for it)."""
        im = calibration_image(self.calibration, cam)
        if im is None:
            raise KeyError(cam.name)
        return im

    def working_size(self, cam: CameraRecord) -> tuple[int, int]:
        """``(width, height)`` px recon works at for this camera: its calibration camera's."""
        c = self.calibration.camera_of(self.colmap_image(cam))
        return int(c.width), int(c.height)

    def read_image(self, cam: CameraRecord) -> np.ndarray:
        """``(H, W, 3)`` uint8 BGR (OpenCV order), as stored (:mod:`recon.imagefile`: no EXIF orientation), at the
        working size (a full-size frame area-downscaled to its calibration's size)."""
        return _imread(self.image_path(cam), colour=True, size=self.working_size(cam))

    def read_plate(self, cam: CameraRecord) -> np.ndarray:
        path = self.plate_path(cam)
        if path is None:
            raise ShootError(self.root, ["this shoot has no clean plates"])
        return _imread(path, colour=True, size=self.working_size(cam))

    def read_mask(self, cam: CameraRecord) -> np.ndarray:
        """``(H, W)`` bool ground-truth hair mask."""
        path = self.mask_path(cam)
        if path is None:
            raise ShootError(self.root, ["this shoot has no ground truth"])
        return _imread(path, colour=False) > 127

    def read_orientation(self, cam: CameraRecord) -> tuple[np.ndarray, np.ndarray]:
        """``(angle (H, W) float32 rad in [0, π), valid (H, W) bool)`` ground-truth orientation map."""
        path = self.orientation_path(cam)
        if path is None:
            raise ShootError(self.root, ["this shoot has no ground truth"])
        return decode_orientation(_imread(path, colour=False, anydepth=True))


def calibration_image(model: ColmapModel, cam: CameraRecord) -> Image | None:
    """The calibration image of a shoot camera: the one named as its file, else as the rig names it
    (:attr:`CameraRecord.rig_name`); None if neither is there."""
    for name in dict.fromkeys((cam.name, cam.rig_name)):
        try:
            return model.image_by_name(name)
        except KeyError:
            continue
    return None


def _imread(path: Path, *, colour: bool, anydepth: bool = False, size: tuple[int, int] | None = None) -> np.ndarray:
    import cv2

    flags = cv2.IMREAD_COLOR if colour else (cv2.IMREAD_UNCHANGED if anydepth else cv2.IMREAD_GRAYSCALE)
    try:
        img = imread(path, flags, size=size)
    except WorkingSizeError as exc:
        raise ShootError(path.parent.parent, [str(exc)]) from None
    if img is None:
        raise FileNotFoundError(2, "cannot read image", str(path))
    return img


#: camera models recon can project and undistort (:mod:`recon.colmap_model`)
_RECON_CAMERA_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")
#: the record a rig calibration keeps next to its model (written by :mod:`recon.calibrate`)
_CALIBRATION_RECORD = "calibration.json"


def _calibration_record_problems(calib_dir: Path, manifest: Manifest) -> list[str]:
    """A rig calibration's ``calibration.json`` (when present) must name the manifest's calibration ref and rig."""
    path = calib_dir / _CALIBRATION_RECORD
    if not path.is_file():
        return []
    try:
        record = parse_bounded(json.loads, path.read_text(encoding="utf-8"))
    except NestedTooDeep as exc:
        return [f"calibration: {_CALIBRATION_RECORD} is {exc}"]
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        return [f"calibration: {_CALIBRATION_RECORD} is not valid JSON: {exc}"]
    if not isinstance(record, dict):
        return [f"calibration: {_CALIBRATION_RECORD} must be a JSON object"]
    out = []
    ref = record.get("calibration_id")
    if ref != manifest.calibration_ref:
        out.append(f"calibration is {ref!r} but the manifest's calibration ref is {manifest.calibration_ref!r}")
    rig = record.get("rig_id")
    if isinstance(rig, str) and rig and rig != manifest.rig_id:
        out.append(f"calibration is of rig {rig!r} but the shoot is of rig {manifest.rig_id!r}")
    return out


def load_shoot(directory: str | Path, *, verify_checksums: bool = True) -> Shoot:
    """Read and validate a shoot folder; raise :class:`ShootError` listing every inconsistency at once.

    Checked: the manifest schema and status; every ``ok`` camera's file exists with the recorded byte size
    and SHA-256 (``verify_checksums``); no unlisted files in ``images/``; the calibration model reads, is
    self-consistent (text or binary), uses camera models recon can project, has an image for every ``ok``
    camera and none for cameras the manifest does not list, and its cameras' width/height equal the JPEGs';
    a ``calibration.json`` record (a rig calibration, :mod:`recon.calibrate`) names the manifest's
    ``calibration.ref`` and rig; clean plates and ground truth (when the manifest declares them) exist for
    every image with the same size.
    """
    root = Path(directory)
    problems: list[str] = []
    if not root.is_dir():
        raise ShootError(root, [f"{root} is not a folder"])
    read = read_manifest(root / MANIFEST_NAME, problems)
    manifest = None if read is None else read[1]

    calib_dir = root / (manifest.calibration_dir if manifest else "calibration")
    model: ColmapModel | None = None
    try:
        model = read_model(calib_dir)  # text or binary, whichever is there
        problems.extend(f"calibration: {p}" for p in model.check())
    except FileNotFoundError as exc:
        if exc.filename and Path(exc.filename) != calib_dir:
            problems.append(f"calibration: {Path(exc.filename).name} is missing")
        else:
            problems.append(f"calibration: {calib_dir.name}/ is missing or holds no COLMAP model (cameras, images: .txt or .bin)")
    except (ColmapModelError, OSError, UnicodeDecodeError) as exc:
        problems.append(f"calibration: {exc}")
    if model is not None:
        for cm in model.cameras.values():
            if cm.model not in _RECON_CAMERA_MODELS:
                known = ", ".join(_RECON_CAMERA_MODELS)
                problems.append(f"calibration camera {cm.camera_id} is {cm.model}; recon needs one of {known}")

    sizes: dict[str, tuple[int, int]] = {}
    if manifest is not None:
        listed = {c.name for c in manifest.cameras}
        for cam in manifest.ok_cameras:
            path = root / cam.file
            if not path.is_file():
                problems.append(f"image {cam.file} (pos {cam.position}, {cam.serial}) is missing")
                continue
            size = path.stat().st_size
            if size != cam.size:
                problems.append(f"image {cam.file}: size is {size} bytes, manifest says {cam.size}")
            elif verify_checksums and file_digest(path)[1] != cam.sha256:
                problems.append(f"image {cam.file}: SHA-256 does not match the manifest")
            wh = image_size(path)
            if wh is None:
                problems.append(f"image {cam.file} is not a readable JPEG, PNG or TIFF")
            else:
                sizes[cam.name] = wh
            if cam.raw is not None:
                rp = root / cam.raw["file"]
                if not rp.is_file():
                    problems.append(f"raw file {cam.raw['file']} (pos {cam.position}, {cam.serial}) is missing")
                elif rp.stat().st_size != cam.raw["bytes"]:
                    problems.append(f"raw file {cam.raw['file']}: size is {rp.stat().st_size} bytes, manifest says "
                                    f"{cam.raw['bytes']}")
                elif verify_checksums and file_digest(rp)[1] != cam.raw["sha256"]:
                    problems.append(f"raw file {cam.raw['file']}: SHA-256 does not match the manifest")
        img_dir = root / "images"
        if img_dir.is_dir():
            for extra in sorted(p.name for p in img_dir.iterdir() if p.is_file() and not p.name.startswith(".")):
                if extra not in listed:
                    problems.append(f"images/{extra} is not listed in the manifest")
        elif manifest.ok_cameras:
            problems.append("images/ folder is missing")

        if model is not None:
            calib_names = {im.name: im for im in model.images.values()}
            for cam in manifest.ok_cameras:
                im = calibration_image(model, cam)
                if im is None:
                    problems.append(f"calibration has no image named {cam.name}")
                    continue
                im_cam = model.cameras.get(im.camera_id)
                if im_cam is not None and cam.name in sizes:
                    try:
                        working_scale(sizes[cam.name], (im_cam.width, im_cam.height), what=f"image {cam.file}")
                    except WorkingSizeError as exc:
                        problems.append(f"{exc} (calibration camera {im_cam.camera_id})")
            listed |= {c.rig_name for c in manifest.cameras}
            for name in sorted(set(calib_names) - listed):
                problems.append(f"calibration image {name} is not a camera of the manifest")
            problems.extend(_calibration_record_problems(calib_dir, manifest))

        if manifest.plates is not None:
            pdir = root / manifest.plates
            if not pdir.is_dir():
                problems.append(f"plates folder {manifest.plates}/ is missing")
            else:
                for cam in manifest.ok_cameras:
                    p = pdir / cam.name
                    if not p.is_file():
                        problems.append(f"clean plate {manifest.plates}/{cam.name} is missing")
                    elif cam.name in sizes and image_size(p) != sizes[cam.name]:
                        problems.append(f"clean plate {manifest.plates}/{cam.name} size differs from its image")

        if manifest.truth is not None:
            t = manifest.truth
            for key in ("strands", "head"):
                if not (root / t[key]).is_file():
                    problems.append(f"truth {key} file {t[key]} is missing")
            for key in ("masks", "orientation"):
                for cam in manifest.ok_cameras:
                    p = root / t[key] / (Path(cam.name).stem + ".png")
                    if not p.is_file():
                        problems.append(f"truth {key} {t[key]}/{p.name} is missing")
                    elif cam.name in sizes and image_size(p) != sizes[cam.name]:
                        problems.append(f"truth {key} {t[key]}/{p.name} size differs from its image")

    if problems or manifest is None or model is None:
        raise ShootError(root, problems)
    log.info("loaded shoot %s: %d of %d cameras ok", manifest.shoot_id, len(manifest.ok_cameras), len(manifest.cameras))
    return Shoot(root, manifest, model)


# ---------------------------------------------------------------------------------------------- writer
class ShootWriter:
    """Writes a shoot folder piece by piece; :meth:`finish` writes ``manifest.json`` last.

    Capture (and the mocks) call :meth:`add_image` as each camera's file arrives (written atomically,
    size and SHA-256 recorded), :meth:`add_failed` for a camera that delivered nothing,
    :meth:`write_calibration` once, optionally :meth:`add_plate` / the ``truth`` helpers, then :meth:`finish`.
    """

    def __init__(
        self,
        directory: str | Path,
        *,
        shoot_id: str,
        rig_id: str,
        calibration_ref: str,
        trigger_time: _dt.datetime | str | None = None,
        synthetic: bool = False,
        exist_ok: bool = False,
    ) -> None:
        self.root = Path(directory)
        if (self.root / MANIFEST_NAME).exists() and not exist_ok:
            raise ShootError(self.root, [f"{MANIFEST_NAME} already exists (refusing to overwrite a shoot)"])
        (self.root / "images").mkdir(parents=True, exist_ok=True)
        self.shoot_id, self.rig_id, self.calibration_ref = shoot_id, rig_id, calibration_ref
        self.trigger_time = _iso(trigger_time)
        self.synthetic = synthetic
        self._cameras: dict[int, CameraRecord] = {}
        self._plates = False
        self._truth: dict[str, str] | None = None

    def add_image(self, *, position: int, serial: str, data: bytes, timestamp: _dt.datetime | str | None = None) -> CameraRecord:
        """Store one camera's image bytes as ``images/pos<NN>_<serial>.jpg`` (``.png``/``.tif`` for PNG/TIFF bytes)."""
        name = image_name(position, serial, image_suffix(data))
        _atomic_write(self.root / "images" / name, data)
        rec = CameraRecord(position, serial, f"images/{name}", _iso(timestamp), "ok", len(data), hashlib.sha256(data).hexdigest())
        self._cameras[position] = rec
        return rec

    def add_raw(self, *, position: int, data: bytes, suffix: str, developed: bool = False) -> CameraRecord:
        """Store the RAW file beside the image of ``position`` (added first) as ``raw/pos<NN>_<serial><suffix>``;
        ``developed``: the image was developed from it."""
        rec = self._cameras[position]
        (self.root / "raw").mkdir(exist_ok=True)
        name = image_name(position, rec.serial, suffix.lower())
        _atomic_write(self.root / "raw" / name, data)
        rec = replace(rec, raw={"file": f"raw/{name}", "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(),
                                "developed": bool(developed)})
        self._cameras[position] = rec
        return rec

    def set_sync(self, *, position: int, sync: str, exposure_time: _dt.datetime | str | None) -> CameraRecord:
        """Record how the image of ``position`` was exposed (:data:`SYNC_LEVELS`), once the frame was verified."""
        if sync not in SYNC_LEVELS:
            raise ShootError(self.root, [f"sync must be one of {SYNC_LEVELS}, got {sync!r}"])
        if sync != "unverified" and exposure_time is None:
            raise ShootError(self.root, [f"sync {sync!r} needs an exposure time"])
        rec = self._cameras[position]
        rec = replace(rec, sync=sync, exposure_time=None if exposure_time is None else _iso(exposure_time))
        self._cameras[position] = rec
        return rec

    def set_node(self, *, position: int, node: str) -> CameraRecord:
        """Name the capture node (``hairbooth node``) the camera of ``position`` (added first) hangs off."""
        rec = replace(self._cameras[position], node=node)
        self._cameras[position] = rec
        return rec

    def add_failed(self, *, position: int, serial: str, error: str, timestamp: _dt.datetime | str | None = None) -> CameraRecord:
        """Record a camera that delivered no image."""
        name = image_name(position, serial)
        rec = CameraRecord(position, serial, f"images/{name}", _iso(timestamp), "failed", None, None, error)
        self._cameras[position] = rec
        return rec

    def write_calibration(self, model: ColmapModel) -> None:
        write_model(self.root / "calibration", model, ext=".txt")

    def add_plate(self, *, position: int, serial: str, data: bytes) -> None:
        pdir = self.root / "plates"
        pdir.mkdir(exist_ok=True)
        _atomic_write(pdir / image_name(position, serial), data)
        self._plates = True

    def truth_dir(self) -> Path:
        """Create and return ``truth/`` (with ``masks/`` and ``orientation/``); declares ground truth."""
        t = self.root / "truth"
        (t / "masks").mkdir(parents=True, exist_ok=True)
        (t / "orientation").mkdir(exist_ok=True)
        self._truth = {
            "strands": "truth/strands.hair",
            "head": "truth/head.ply",
            "masks": "truth/masks",
            "orientation": "truth/orientation",
        }
        return t

    def write_truth_maps(self, *, position: int, serial: str, mask: np.ndarray, angle: np.ndarray, valid: np.ndarray) -> None:
        """Write one view's hair mask (bool ``(H, W)``) and orientation (angle rad, valid bool ``(H, W)``) PNGs."""
        import cv2

        t = self.truth_dir()
        stem = Path(image_name(position, serial)).stem
        ok1, m = cv2.imencode(".png", np.where(np.asarray(mask, bool), 255, 0).astype(np.uint8))
        ok2, o = cv2.imencode(".png", encode_orientation(angle, valid))
        if not (ok1 and ok2):
            raise ShootError(self.root, [f"cannot encode truth maps for {stem}"])
        _atomic_write(t / "masks" / f"{stem}.png", m.tobytes())
        _atomic_write(t / "orientation" / f"{stem}.png", o.tobytes())

    def finish(self, *, status: str | None = None, capture: dict[str, Any] | None = None) -> Manifest:
        """Write ``manifest.json`` (status from the cameras unless given; optional ``capture`` section) and return it."""
        cams = tuple(self._cameras[p] for p in sorted(self._cameras))
        n_ok = sum(c.status == "ok" for c in cams)
        if status is None:
            status = "complete" if n_ok == len(cams) else ("failed" if n_ok == 0 else "partial")
        manifest = Manifest(
            shoot_id=self.shoot_id,
            rig_id=self.rig_id,
            calibration_ref=self.calibration_ref,
            trigger_time=self.trigger_time,
            status=status,
            cameras=cams,
            synthetic=self.synthetic,
            plates="plates" if self._plates else None,
            truth=self._truth,
            capture=capture,
        )
        _atomic_write(self.root / MANIFEST_NAME, (json.dumps(manifest.to_json(), indent=2) + "\n").encode("utf-8"))
        return manifest
