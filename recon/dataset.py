"""One loader for the two kinds of multi-view input recon accepts: our shoots and plain dataset folders.

* A **shoot** (``manifest.json`` present): validated by :func:`recon.shoot.load_shoot`; its views are the
  cameras with status ``ok`` (a ``partial`` shoot simply has fewer), with clean plates and ground truth when
  the shoot has them. A view's camera is its calibration camera: recon works at the calibration's resolution,
  and a full-size photo (a whole multiple of it) is read downscaled to it (:func:`read_bgr` with the view's
  :attr:`View.size`).
* A **plain folder**, as public multi-view datasets come: ``images/`` (PNG or JPEG, any size) and a COLMAP model
  (text or binary) in ``calibration/`` or ``sparse/0/`` (also ``sparse/`` itself), no manifest. Image names are
  the model's (they may hold sub-folders of ``images/``). Images the model does not know are skipped with a
  warning (COLMAP leaves unregistered images out), as are model images with no file; an image whose size is a
  uniform scale of its camera's (a downscaled copy) gets its intrinsics scaled; any other size disagreement is
  an error. The dataset id is the folder name.

Both give :class:`Dataset`: an ordered list of :class:`View` (name, camera, pose, files) and the model. Errors
are :class:`DatasetError` with one line naming the folder and what is missing or wrong (a shoot's
inconsistencies come as :class:`~recon.errors.ShootError`, every problem listed).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recon.colmap_model import Camera, ColmapModel, Image, read_model
from recon.errors import ColmapModelError, ReconError
from recon.imagefile import WorkingSizeError, image_size, imread
from recon.shoot import MANIFEST_NAME, Shoot, load_shoot

__all__ = ["CALIBRATION_DIRS", "Dataset", "DatasetError", "View", "find_calibration", "load_dataset", "read_bgr"]

log = logging.getLogger(__name__)

#: where a plain folder's COLMAP model is looked for, in this order
CALIBRATION_DIRS = ("calibration", "sparse/0", "sparse")
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_PROJECTABLE = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")


class DatasetError(ReconError, ValueError):
    """A dataset folder cannot be used: no images, no calibration, or images and calibration disagree."""


@dataclass(frozen=True, eq=False)
class View:
    """One calibrated photo.

    Attributes:
        name: the image name in the calibration (``posNN_SERIAL.jpg`` for shoots), unique in the dataset.
        camera: intrinsics matching the image file's size; image: pose (world → camera, mm).
        image_path: the photo; plate_path: its clean plate or None.
        truth_mask_path, truth_orientation_path: ground-truth maps of synthetic shoots, else None.
        position, serial: rig position and camera serial (shoots only).
    """

    name: str
    camera: Camera
    image: Image
    image_path: Path
    plate_path: Path | None = None
    truth_mask_path: Path | None = None
    truth_orientation_path: Path | None = None
    position: int | None = None
    serial: str | None = None

    @property
    def size(self) -> tuple[int, int]:
        """The working ``(width, height)`` px: the camera's (what :func:`read_bgr` downscales a full-size photo to)."""
        return int(self.camera.width), int(self.camera.height)

    @property
    def stem(self) -> str:
        """A file-name-safe key for this view's intermediate files (sub-folders flattened with ``__``)."""
        return Path(self.name).with_suffix("").as_posix().replace("/", "__")


@dataclass(eq=False)
class Dataset:
    """A loaded dataset: its views in order, the calibration and where it came from.

    Attributes:
        root: the folder; kind: ``"shoot"`` or ``"folder"``; dataset_id: shoot id or folder name.
        views: the usable views; calibration: the COLMAP model; calibration_dir: its folder.
        shoot: the validated :class:`~recon.shoot.Shoot` for ``kind == "shoot"``, else None.
        missing: cameras/images left out (failed cameras, images without calibration), one line each.
    """

    root: Path
    kind: str
    dataset_id: str
    views: list[View]
    calibration: ColmapModel
    calibration_dir: Path
    shoot: Shoot | None = None
    missing: list[str] = field(default_factory=list)

    def view(self, name: str) -> View:
        for v in self.views:
            if v.name == name:
                return v
        raise KeyError(name)


def read_bgr(path: str | Path, *, size: tuple[int, int] | None = None) -> np.ndarray:
    """``(H, W, 3)`` uint8 BGR photo as stored (:mod:`recon.imagefile`: no EXIF orientation; grey and 16-bit files
    are converted); :class:`FileNotFoundError` if unreadable. ``size``: the working ``(width, height)``: a photo a
    whole multiple of it is area-downscaled to it, any other size is a :class:`DatasetError` (one line)."""
    import cv2

    try:
        img = imread(path, cv2.IMREAD_COLOR, size=size)
    except WorkingSizeError as exc:
        raise DatasetError(str(exc)) from None
    if img is None:
        raise FileNotFoundError(2, "cannot read image", str(path))
    return img


def find_calibration(root: Path) -> Path | None:
    """The first of :data:`CALIBRATION_DIRS` under ``root`` that holds a COLMAP model (text or binary)."""
    for sub in CALIBRATION_DIRS:
        d = root / sub
        for a, b in (("cameras.txt", "images.txt"), ("cameras.bin", "images.bin")):
            if (d / a).is_file() and (d / b).is_file():
                return d
    return None


def _scaled_camera(camera: Camera, sx: float, sy: float, width: int, height: int) -> Camera:
    """The camera for a resized image: focal lengths and principal point scaled, distortion kept."""
    p = camera.params.copy()
    if camera.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        p[0] *= sx  # one focal: the scale is uniform (checked by the caller)
        p[1] *= sx
        p[2] *= sy
    else:
        p[0] *= sx
        p[1] *= sy
        p[2] *= sx
        p[3] *= sy
    return Camera(camera.camera_id, camera.model, width, height, p)


def _from_shoot(root: Path) -> Dataset:
    shoot = load_shoot(root)
    views = []
    for cam in shoot.cameras:
        im = shoot.colmap_image(cam)
        views.append(View(cam.name, shoot.calibration.camera_of(im), im, shoot.image_path(cam), shoot.plate_path(cam),
                          shoot.mask_path(cam), shoot.orientation_path(cam), cam.position, cam.serial))
    missing = [f"camera pos {c.position} ({c.serial}): {c.error or 'failed'}" for c in shoot.manifest.cameras if c.status != "ok"]
    calib_dir = root / shoot.manifest.calibration_dir
    return Dataset(root, "shoot", shoot.manifest.shoot_id, views, shoot.calibration, calib_dir, shoot, missing)


def _from_folder(root: Path) -> Dataset:
    img_dir = root / "images"
    files = sorted(p.relative_to(img_dir).as_posix() for p in img_dir.rglob("*")
                   if p.is_file() and p.suffix.lower() in _IMAGE_SUFFIXES) if img_dir.is_dir() else []
    if not files:
        raise DatasetError(f"{root}: no images (expected PNG or JPEG files in {img_dir})")
    calib_dir = find_calibration(root)
    if calib_dir is None:
        where = " or ".join(d + "/" for d in CALIBRATION_DIRS)
        raise DatasetError(f"{root}: no calibration (expected a COLMAP model in {where})")
    try:
        model = read_model(calib_dir)
    except (ColmapModelError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{root}: calibration {calib_dir.relative_to(root)}: {exc}") from None
    problems = model.check()
    by_name = {im.name: im for im in model.images.values()}
    on_disk = set(files)
    missing = [f"image {n} has no calibration" for n in files if n not in by_name]
    missing += [f"calibration image {n} has no file" for n in sorted(set(by_name) - on_disk)]
    views = []
    for name in files:
        im = by_name.get(name)
        if im is None or im.camera_id not in model.cameras:
            continue
        cam = model.cameras[im.camera_id]
        if cam.model not in _PROJECTABLE:
            problems.append(f"image {name}: camera {cam.camera_id} model {cam.model} is not supported (use pinhole or OpenCV)")
            continue
        wh = image_size(img_dir / name)
        if wh is None:
            problems.append(f"image {name} is not a readable PNG or JPEG")
            continue
        w, h = wh
        if (w, h) != (cam.width, cam.height):
            sx, sy = w / cam.width, h / cam.height
            if abs(sx - sy) * max(cam.width, cam.height) > 1.0:
                problems.append(f"image {name} is {w}x{h} but calibration camera {cam.camera_id} is {cam.width}x{cam.height}")
                continue
            cam = _scaled_camera(cam, sx, sy, w, h)
        views.append(View(name, cam, im, img_dir / name))
    if problems:
        raise DatasetError(f"{root}: {len(problems)} problem(s): " + "; ".join(problems))
    if not views:
        where = calib_dir.relative_to(root).as_posix()
        raise DatasetError(f"{root}: none of the {len(files)} images in images/ is in the calibration {where}/")
    if missing:
        log.warning("%s: %d image(s) left out: %s", root, len(missing), "; ".join(missing[:5]))
    return Dataset(root, "folder", root.resolve().name, views, model, calib_dir, None, missing)


def load_dataset(directory: str | Path) -> Dataset:
    """Load a shoot (``manifest.json`` present) or a plain dataset folder; see the module docstring."""
    root = Path(directory)
    if not root.is_dir():
        raise DatasetError(f"{root} is not a folder")
    ds = _from_shoot(root) if (root / MANIFEST_NAME).is_file() else _from_folder(root)
    log.info("dataset %s (%s): %d views%s", ds.dataset_id, ds.kind, len(ds.views),
             f", {len(ds.missing)} left out" if ds.missing else "")
    return ds
