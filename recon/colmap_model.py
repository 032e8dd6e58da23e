"""COLMAP sparse models: the value types recon projects through, read and written with pycolmap.

pycolmap parses and writes the files (``cameras``/``images``/``points3D``, ``.txt`` or ``.bin``); this module
converts its reconstruction to the small value types below and keeps the projection arithmetic recon runs on
numpy arrays (:meth:`Image.project`, :meth:`Camera.distort`).

Conventions (the same as COLMAP's):

* An :class:`Image` holds the **world-to-camera** rotation as a unit quaternion ``qvec = (qw, qx, qy, qz)``
  and translation ``tvec``: ``x_cam = R(qvec) @ x_world + tvec``. The camera centre is ``-R.T @ tvec``.
* Camera frame: x right, y down, z forward (OpenCV/COLMAP). Points with ``z <= 0`` are behind the camera.
* Pixel coordinates ``(u, v)``: u to the right, v down, in pixels, with the **top-left pixel's centre at
  (0.5, 0.5)** — COLMAP's convention (its pixel edges lie on integers and the image spans ``[0, W] x [0, H]``).
  The array element ``img[r, c]`` therefore has its centre at ``(u, v) = (c + 0.5, r + 0.5)``; OpenCV's
  convention (top-left centre at (0, 0)) is ``(u - 0.5, v - 0.5)`` — see :func:`pixel_to_array_index`.
* Units: whatever the model was written in. In hairbooth the world unit is the millimetre (project frame:
  +y up, origin at the head centre, +z toward the face).

On disk a model is the three classic files. COLMAP 4 adds ``rigs`` and ``frames``; hairbooth's cameras are
each their own rig and every image its own frame, so :func:`write_model` leaves those two files out (COLMAP 4
and pycolmap then build exactly these trivial rigs and frames, COLMAP 3 never read them) and :func:`read_model`
takes every pose from ``images`` (COLMAP 4 writes the composed camera pose there too).

Camera models with projection support: ``SIMPLE_PINHOLE``, ``PINHOLE``, ``SIMPLE_RADIAL``, ``RADIAL``,
``OPENCV``, ``FULL_OPENCV``. Every other COLMAP model is read and written (parameters kept verbatim) but
:meth:`Camera.project` raises for it.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap

from recon.errors import ColmapModelError

__all__ = [
    "CAMERA_MODELS",
    "Camera",
    "ColmapModel",
    "Image",
    "Point3D",
    "pixel_to_array_index",
    "qvec_to_rotmat",
    "read_model",
    "rotmat_to_qvec",
    "write_model",
]

log = logging.getLogger(__name__)

#: COLMAP model name -> (model id, number of parameters), as pycolmap knows them.
CAMERA_MODELS: dict[str, tuple[int, int]] = {
    name: (int(mid), pycolmap.Camera.create_from_model_name(1, name, 1.0, 1, 1).params.size)
    for name, mid in pycolmap.CameraModelId.__members__.items()
    if name != "INVALID"
}
# indices of the focal length(s) and the principal point in each model's parameters
_FOCAL_IDXS = {n: list(pycolmap.Camera.create_from_model_name(1, n, 1.0, 1, 1).focal_length_idxs()) for n in CAMERA_MODELS}
_PP_IDXS = {n: list(pycolmap.Camera.create_from_model_name(1, n, 1.0, 1, 1).principal_point_idxs()) for n in CAMERA_MODELS}
_PROJECTABLE = {"SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV"}


# ---------------------------------------------------------------------------------------------- rotations
def qvec_to_rotmat(qvec: np.ndarray) -> np.ndarray:
    """``(3, 3)`` float64 rotation of the quaternion ``(qw, qx, qy, qz)`` (normalised first)."""
    q = np.asarray(qvec, dtype=np.float64).reshape(4)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ColmapModelError(f"quaternion {q.tolist()} is not a rotation")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotmat_to_qvec(rotation: np.ndarray) -> np.ndarray:
    """``(4,)`` float64 unit quaternion ``(qw, qx, qy, qz)`` with ``qw >= 0`` of a 3×3 rotation matrix."""
    r = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    # Bar-Itzhack: the eigenvector of the largest eigenvalue of the symmetric K matrix.
    rxx, ryx, rzx, rxy, ryy, rzy, rxz, ryz, rzz = r.flat
    k = (
        np.array(
            [
                [rxx - ryy - rzz, 0, 0, 0],
                [ryx + rxy, ryy - rxx - rzz, 0, 0],
                [rzx + rxz, rzy + ryz, rzz - rxx - ryy, 0],
                [ryz - rzy, rzx - rxz, rxy - ryx, rxx + ryy + rzz],
            ]
        )
        / 3.0
    )
    vals, vecs = np.linalg.eigh(k)
    q = vecs[[3, 0, 1, 2], np.argmax(vals)]
    return -q if q[0] < 0 else q


def pixel_to_array_index(pixels: np.ndarray) -> np.ndarray:
    """COLMAP pixel coordinates ``(..., 2)`` ``(u, v)`` → fractional array indices ``(..., 2)`` ``(row, col)``."""
    p = np.asarray(pixels, dtype=np.float64)
    return np.stack([p[..., 1] - 0.5, p[..., 0] - 0.5], axis=-1)


# ---------------------------------------------------------------------------------------------- records
@dataclass(eq=False)
class Camera:
    """Intrinsics of one COLMAP camera.

    Attributes:
        camera_id: COLMAP's camera id (≥ 1 by convention).
        model: model name, a key of :data:`CAMERA_MODELS`.
        width, height: image size in pixels.
        params: ``(n,)`` float64 parameters in COLMAP's order (e.g. PINHOLE: fx fy cx cy; OPENCV: fx fy cx cy
            k1 k2 p1 p2; SIMPLE_RADIAL: f cx cy k).
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: np.ndarray

    def __post_init__(self) -> None:
        if self.model not in CAMERA_MODELS:
            raise ColmapModelError(f"camera {self.camera_id}: unknown camera model {self.model!r}")
        self.params = np.asarray(self.params, dtype=np.float64).reshape(-1)
        want = CAMERA_MODELS[self.model][1]
        if self.params.size != want:
            raise ColmapModelError(f"camera {self.camera_id}: {self.model} needs {want} parameters, got {self.params.size}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ColmapModelError(f"camera {self.camera_id}: image size must be positive, got {self.width}x{self.height}")
        self.width, self.height = int(self.width), int(self.height)

    @property
    def focal(self) -> tuple[float, float]:
        """``(fx, fy)`` in pixels."""
        f = self.params[_FOCAL_IDXS[self.model]]
        return float(f[0]), float(f[-1])

    @property
    def principal_point(self) -> tuple[float, float]:
        """``(cx, cy)`` in COLMAP pixel coordinates (image centre is ``(W/2, H/2)``)."""
        c = self.params[_PP_IDXS[self.model]]
        return float(c[0]), float(c[1])

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` float64 pinhole matrix (COLMAP pixel convention)."""
        fx, fy = self.focal
        cx, cy = self.principal_point
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "PINHOLE"):
            return False
        tail = {"SIMPLE_RADIAL": p[3:], "RADIAL": p[3:], "OPENCV": p[4:], "FULL_OPENCV": p[4:]}.get(self.model)
        return True if tail is None else bool(np.any(tail != 0))

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Apply the lens distortion to normalised image coordinates ``(N, 2)`` (``x = X/Z``, ``y = Y/Z``)."""
        xy = np.asarray(xy, dtype=np.float64)
        if self.model not in _PROJECTABLE:
            raise ColmapModelError(f"camera {self.camera_id}: projection through a {self.model} camera is not supported")
        x, y = xy[:, 0], xy[:, 1]
        p = self.params
        r2 = x * x + y * y
        if self.model in ("SIMPLE_PINHOLE", "PINHOLE"):
            return xy.copy()
        if self.model == "SIMPLE_RADIAL":
            radial = 1 + p[3] * r2
            return xy * radial[:, None]
        if self.model == "RADIAL":
            radial = 1 + p[3] * r2 + p[4] * r2 * r2
            return xy * radial[:, None]
        k1, k2, p1, p2 = p[4:8]
        if self.model == "OPENCV":
            radial = 1 + k1 * r2 + k2 * r2 * r2
        else:  # FULL_OPENCV
            k3, k4, k5, k6 = p[8:12]
            radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def image_from_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Normalised camera coordinates ``(N, 2)`` → pixels ``(N, 2)`` (distortion applied)."""
        d = self.distort(xy)
        fx, fy = self.focal
        cx, cy = self.principal_point
        return np.stack([fx * d[:, 0] + cx, fy * d[:, 1] + cy], axis=1)


@dataclass(eq=False)
class Image:
    """One registered image: pose (world → camera), its camera and optional 2D observations.

    Attributes:
        image_id: COLMAP image id.
        qvec: ``(4,)`` float64 ``(qw, qx, qy, qz)``, world-to-camera rotation.
        tvec: ``(3,)`` float64 world-to-camera translation (world units, mm in hairbooth).
        camera_id: id of its :class:`Camera`.
        name: image file name relative to the image folder (no spaces).
        xys: ``(N, 2)`` float64 2D keypoints (COLMAP pixel convention).
        point3D_ids: ``(N,)`` int64, the 3D point each keypoint observes, -1 for none.
    """

    image_id: int
    qvec: np.ndarray
    tvec: np.ndarray
    camera_id: int
    name: str
    xys: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    point3D_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        self.qvec = np.asarray(self.qvec, dtype=np.float64).reshape(4)
        self.tvec = np.asarray(self.tvec, dtype=np.float64).reshape(3)
        self.xys = np.asarray(self.xys, dtype=np.float64).reshape(-1, 2)
        self.point3D_ids = np.asarray(self.point3D_ids, dtype=np.int64).reshape(-1)
        if self.xys.shape[0] != self.point3D_ids.shape[0]:
            raise ColmapModelError(f"image {self.image_id}: {self.xys.shape[0]} keypoints but {self.point3D_ids.size} point ids")
        if not self.name or any(c.isspace() for c in self.name):
            raise ColmapModelError(f"image {self.image_id}: name {self.name!r} must be non-empty without white space")

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` world-to-camera rotation."""
        return qvec_to_rotmat(self.qvec)

    @property
    def centre(self) -> np.ndarray:
        """``(3,)`` camera centre in world coordinates."""
        return -self.rotation.T @ self.tvec

    @property
    def world_to_camera(self) -> np.ndarray:
        """``(4, 4)`` float64 homogeneous world-to-camera transform."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.tvec
        return m

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """``(N, 3)`` world points → ``(N, 3)`` float64 camera-frame points."""
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return p @ self.rotation.T + self.tvec

    def project(self, camera: Camera, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points through this pose and ``camera``.

        Returns ``(pixels (N, 2) float64, depth (N,) float64)``: COLMAP pixel coordinates (top-left pixel
        centre at (0.5, 0.5)) and camera-frame z (world units). Points with ``depth <= 0`` are behind the
        camera; their pixels are NaN.
        """
        if camera.camera_id != self.camera_id:
            raise ColmapModelError(f"image {self.name} uses camera {self.camera_id}, not {camera.camera_id}")
        pc = self.to_camera(points_world)
        z = pc[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            xy = pc[:, :2] / np.where(z > 0, z, np.nan)[:, None]
        return camera.image_from_normalized(xy), z


@dataclass(eq=False)
class Point3D:
    """A triangulated point: ``xyz`` (3,) float64, ``rgb`` (3,) uint8, reprojection ``error`` (px), track."""

    point3D_id: int
    xyz: np.ndarray
    rgb: np.ndarray
    error: float = 0.0
    image_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    point2D_idxs: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        self.xyz = np.asarray(self.xyz, dtype=np.float64).reshape(3)
        self.rgb = np.asarray(self.rgb, dtype=np.uint8).reshape(3)
        self.image_ids = np.asarray(self.image_ids, dtype=np.int64).reshape(-1)
        self.point2D_idxs = np.asarray(self.point2D_idxs, dtype=np.int64).reshape(-1)
        if self.image_ids.shape != self.point2D_idxs.shape:
            raise ColmapModelError(f"point {self.point3D_id}: track image ids and keypoint indices differ in length")


@dataclass(eq=False)
class ColmapModel:
    """A COLMAP reconstruction: cameras, images and points, each keyed by its id."""

    cameras: dict[int, Camera] = field(default_factory=dict)
    images: dict[int, Image] = field(default_factory=dict)
    points3D: dict[int, Point3D] = field(default_factory=dict)

    def image_by_name(self, name: str) -> Image:
        for im in self.images.values():
            if im.name == name:
                return im
        raise KeyError(name)

    def camera_of(self, image: Image) -> Camera:
        try:
            return self.cameras[image.camera_id]
        except KeyError:
            raise ColmapModelError(f"image {image.name} refers to missing camera {image.camera_id}") from None

    def project(self, image: Image | str, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points into one image (by :class:`Image` or name); see :meth:`Image.project`."""
        im = self.image_by_name(image) if isinstance(image, str) else image
        return im.project(self.camera_of(im), points_world)

    def names(self) -> list[str]:
        return [im.name for im in self.images.values()]

    def check(self) -> list[str]:
        """Internal consistency problems (images on missing cameras, duplicate names, track references)."""
        problems = []
        seen: dict[str, int] = {}
        for im in self.images.values():
            if im.camera_id not in self.cameras:
                problems.append(f"image {im.image_id} ({im.name}) refers to missing camera {im.camera_id}")
            if im.name in seen:
                problems.append(f"image name {im.name} is used by images {seen[im.name]} and {im.image_id}")
            seen[im.name] = im.image_id
        for pt in self.points3D.values():
            missing = sorted(set(pt.image_ids.tolist()) - set(self.images))
            if missing:
                problems.append(f"point {pt.point3D_id} track refers to missing images {missing[:5]}")
        return problems


# ---------------------------------------------------------------------------------------------- file I/O
_FILES = ("cameras", "images", "points3D")
_EXTS = (".txt", ".bin")
# what pycolmap raises for a malformed file (its CHECKs are ValueError, missing ids IndexError)
_PYCOLMAP_ERRORS = (ValueError, IndexError, RuntimeError)


# pycolmap's failed checks of the text readers (the C++ expression) -> the problem in words
_PLAIN = (
    ("camera.VerifyParams()", "a camera's parameters do not fit its model (count or values)"),
    ("line_stream >> camera.", "a camera line is not CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"),
    ("line_stream1 >>", "an image line is not IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"),
    ("line_stream2 >>", "a POINTS2D line is not triples X Y POINT3D_ID"),
    ("line_stream >> point3D_id", "a point line is not POINT3D_ID X Y Z R G B ERROR TRACK[] pairs"),
)


def _problem(exc: BaseException) -> str:
    """pycolmap's message in one line and in words (it says ``[file.cc:123] Check failed: <C++ expression>``)."""
    msg = " ".join(str(exc).split())
    msg = re.sub(r"^\[[\w./]+:\d+\]\s*", "", msg)
    check = msg.removeprefix("Check failed: ")
    for start, words in _PLAIN:
        if check.startswith(start):
            return words
    rig = re.fullmatch(r"Rig with ID (\d+) does not exist", msg)
    if rig:  # every camera is its own rig, so a missing rig is a missing camera
        return f"an image refers to camera {rig.group(1)}, which the cameras file does not define"
    return msg or type(exc).__name__


def _pycolmap_read(directory: Path, ext: str, files: tuple[str, ...]) -> pycolmap.Reconstruction:
    """Read ``files`` (of :data:`_FILES`) of ``directory`` with pycolmap; the others as empty, rigs/frames never."""
    with tempfile.TemporaryDirectory(prefix="hairbooth-colmap-") as tmp:
        empty = pycolmap.Reconstruction()
        (empty.write_text if ext == ".txt" else empty.write_binary)(tmp)
        for name in ("rigs", "frames"):
            os.remove(os.path.join(tmp, name + ext))
        for name in files:
            src = directory / f"{name}{ext}"
            if src.exists():
                dst = os.path.join(tmp, name + ext)
                os.remove(dst)
                os.symlink(src.resolve(), dst)
        rec = pycolmap.Reconstruction()
        (rec.read_text if ext == ".txt" else rec.read_binary)(tmp)
    return rec


def _camera(c: pycolmap.Camera) -> Camera:
    return Camera(int(c.camera_id), c.model.name, int(c.width), int(c.height), np.array(c.params, dtype=np.float64))


def _image(im: pycolmap.Image) -> Image:
    pose = im.cam_from_world()
    x, y, z, w = pose.rotation.quat
    pts = im.points2D
    xys = np.array([p.xy for p in pts], dtype=np.float64).reshape(-1, 2)
    # pycolmap.INVALID_POINT3D_ID is 2**64 - 1, which wraps to -1
    ids = np.array([p.point3D_id for p in pts], dtype=np.uint64).astype(np.int64)
    return Image(int(im.image_id), np.array([w, x, y, z]), np.array(pose.translation), int(im.camera_id), im.name, xys, ids)


def _points(rec: pycolmap.Reconstruction, images: dict[int, Image]) -> dict[int, Point3D]:
    """The points, their tracks gathered from the images' observations in (image id, keypoint) order.

    pycolmap marks every track element on its image, so the observations hold each track; reading them from
    the numpy arrays is much faster than pycolmap's per-element objects, which are used only for a point
    whose track an image does not confirm.
    """
    iids = np.array(sorted(images), dtype=np.int64)
    ids = [images[int(i)].point3D_ids for i in iids]
    owner = np.concatenate(ids) if ids else np.zeros(0, np.int64)
    img = np.repeat(iids, [a.size for a in ids])
    idx = np.concatenate([np.arange(a.size) for a in ids]) if ids else np.zeros(0, np.int64)
    seen = owner >= 0
    owner, img, idx = owner[seen], img[seen], idx[seen]
    order = np.argsort(owner, kind="stable")  # stable: image id, then keypoint index within a point
    owner, img, idx = owner[order], img[order], idx[order]
    items = sorted(rec.points3D.items())
    pids = np.array([pid for pid, _ in items], dtype=np.int64)
    starts, ends = np.searchsorted(owner, pids), np.searchsorted(owner, pids, side="right")
    points = {}
    for (pid, p), start, end in zip(items, starts.tolist(), ends.tolist(), strict=True):
        # every track element is marked on its image, so equal counts mean equal sets
        if end - start == p.track.length():
            ti, tk = img[start:end], idx[start:end]
        else:
            track = np.array([(e.image_id, e.point2D_idx) for e in p.track.elements], dtype=np.int64).reshape(-1, 2)
            ti, tk = track[:, 0], track[:, 1]
        points[int(pid)] = Point3D(int(pid), np.array(p.xyz), np.array(p.color), float(p.error), ti, tk)
    return points


def read_model(directory: str | Path, *, ext: str | None = None) -> ColmapModel:
    """Read ``cameras``/``images``/``points3D`` from ``directory`` (``ext`` ``".txt"`` or ``".bin"``; found if None).

    ``points3D`` may be missing (an empty point set is read). Raises :class:`ColmapModelError` naming the file
    and the problem on any malformed file, and :class:`FileNotFoundError` when the cameras or images file is absent.
    """
    d = Path(directory)
    if ext is None:
        ext = next((e for e in _EXTS if (d / f"cameras{e}").exists() and (d / f"images{e}").exists()), None)
        if ext is None:
            raise FileNotFoundError(2, "no COLMAP model (cameras.txt/images.txt or cameras.bin/images.bin)", str(d))
    if ext not in _EXTS:
        raise ColmapModelError(f"COLMAP model extension must be .txt or .bin, got {ext!r}")
    for name in _FILES[:2]:
        if not (d / f"{name}{ext}").is_file():
            raise FileNotFoundError(2, f"no COLMAP {name}{ext}", str(d / f"{name}{ext}"))
    try:
        rec = _pycolmap_read(d, ext, _FILES)
    except _PYCOLMAP_ERRORS as exc:
        # name the file: the first one that fails when read with only the files before it
        culprit = next((n for k, n in enumerate(_FILES[:2], 1) if not _reads(d, ext, _FILES[:k])), _FILES[2])
        problem = _problem(exc) if ext == ".txt" else f"not a valid COLMAP binary file ({_problem(exc)})"
        raise ColmapModelError(f"{d / (culprit + ext)}: {problem}") from None
    name = "cameras"
    try:  # our records check what pycolmap lets through (an image size of 0, white space in a name)
        cameras = {int(k): _camera(c) for k, c in sorted(rec.cameras.items())}
        name = "images"
        images = {int(k): _image(im) for k, im in sorted(rec.images.items())}
        name = "points3D"
        points = _points(rec, images)
    except ColmapModelError as exc:
        raise ColmapModelError(f"{d / (name + ext)}: {exc}") from None
    except UnicodeDecodeError:
        raise ColmapModelError(f"{d / (name + ext)}: an image name is not UTF-8") from None
    model = ColmapModel(cameras, images, points)
    if ext == ".bin":
        _check_binary_sizes(d, model)
    log.debug("read COLMAP model %s: %d cameras, %d images, %d points", d, len(model.cameras), len(model.images),
              len(model.points3D))
    return model


def _check_binary_sizes(d: Path, model: ColmapModel) -> None:
    """Raise when a ``.bin`` file is longer or shorter than the records read from it.

    pycolmap reads past the end of a truncated binary file without complaint (the missing bytes come back as
    zeros or garbage); the record layout is fixed, so the file size tells.
    """
    want = {
        "cameras": 8 + sum(24 + 8 * c.params.size for c in model.cameras.values()),
        "images": 8 + sum(72 + len(im.name.encode("utf-8")) + 1 + 24 * im.xys.shape[0] for im in model.images.values()),
        "points3D": 8 + sum(51 + 8 * p.image_ids.size for p in model.points3D.values()),
    }
    for name, size in want.items():
        path = d / f"{name}.bin"
        if name == "points3D" and not path.exists():
            continue
        have = path.stat().st_size
        if have != size:
            raise ColmapModelError(f"{path}: {have} bytes, but the records in it need {size} (truncated or corrupt)")


def _reads(d: Path, ext: str, files: tuple[str, ...]) -> bool:
    try:
        _pycolmap_read(d, ext, files)
    except _PYCOLMAP_ERRORS:
        return False
    return True


def _check_tracks(model: ColmapModel) -> None:
    """Raise unless every image's point ids are what the tracks say (pycolmap keeps the tracks, derives the ids)."""
    pids = np.array(sorted(model.points3D), dtype=np.int64)
    pts = [model.points3D[int(p)] for p in pids]
    lengths = np.array([p.image_ids.size for p in pts], dtype=np.int64)
    owner = np.repeat(pids, lengths)
    where = np.concatenate([p.image_ids for p in pts]) if pts else np.zeros(0, np.int64)
    index = np.concatenate([p.point2D_idxs for p in pts]) if pts else np.zeros(0, np.int64)
    stray = sorted(set(where.tolist()) - set(model.images))
    if stray:
        pid = int(owner[np.isin(where, stray)][0])
        raise ColmapModelError(f"point {pid} track refers to missing image {stray[0]}")
    for iid, im in model.images.items():
        sel = where == iid
        n = im.xys.shape[0]
        bad = (index[sel] < 0) | (index[sel] >= n)
        if bad.any():
            raise ColmapModelError(f"point {int(owner[sel][bad][0])} track refers to keypoint {int(index[sel][bad][0])} "
                                   f"of image {iid} ({im.name}), which has {n}")
        want = np.full(n, -1, dtype=np.int64)
        want[index[sel]] = owner[sel]
        off = np.flatnonzero(want != np.where(im.point3D_ids >= 0, im.point3D_ids, -1))
        if off.size:
            k = int(off[0])
            raise ColmapModelError(f"image {iid} ({im.name}) keypoint {k} observes point {int(im.point3D_ids[k])}, "
                                   f"but the tracks say {int(want[k])}")


def _reconstruction(model: ColmapModel) -> pycolmap.Reconstruction:
    """``model`` as a pycolmap reconstruction: one trivial rig per camera, one trivial frame per image."""
    _check_tracks(model)
    rec = pycolmap.Reconstruction()
    for cid in sorted(model.cameras):
        c = model.cameras[cid]
        rec.add_camera_with_trivial_rig(pycolmap.Camera(camera_id=cid, model=c.model, width=c.width, height=c.height,
                                                        params=c.params))
    for iid in sorted(model.images):
        im = model.images[iid]
        if im.camera_id not in model.cameras:
            raise ColmapModelError(f"image {iid} ({im.name}) refers to missing camera {im.camera_id}")
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(im.qvec[[1, 2, 3, 0]]), im.tvec)
        rec.add_image_with_trivial_frame(pycolmap.Image(name=im.name, keypoints=im.xys, camera_id=im.camera_id,
                                                        image_id=iid), pose)
    for pid in sorted(model.points3D):
        p = model.points3D[pid]
        track = pycolmap.Track()
        for i, j in zip(p.image_ids.tolist(), p.point2D_idxs.tolist(), strict=True):
            track.add_element(i, j)
        point = pycolmap.Point3D()  # attributes, not keyword arguments: those go through a slow dict merge
        point.xyz, point.color, point.error, point.track = p.xyz, p.rgb, p.error, track
        rec.add_point3D_with_id(pid, point)  # also marks the track's keypoints as observing the point
    return rec


def write_model(directory: str | Path, model: ColmapModel, *, ext: str = ".txt") -> None:
    """Write ``model`` as ``cameras``/``images``/``points3D`` + ``ext`` (``.txt`` or ``.bin``) into ``directory``.

    Stale ``rigs``/``frames`` files of the same format there are removed (they would override the poses for
    COLMAP 4 readers).
    """
    if ext not in _EXTS:
        raise ColmapModelError(f"COLMAP model extension must be .txt or .bin, got {ext!r}")
    try:
        rec = _reconstruction(model)
    except ColmapModelError as exc:
        raise ColmapModelError(f"cannot write the COLMAP model to {directory}: {exc}") from None
    except _PYCOLMAP_ERRORS as exc:
        raise ColmapModelError(f"cannot write the COLMAP model to {directory}: {_problem(exc)}") from None
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="hairbooth-colmap-") as tmp:
        (rec.write_text if ext == ".txt" else rec.write_binary)(tmp)
        for name in _FILES:
            shutil.copyfile(os.path.join(tmp, name + ext), d / f"{name}{ext}")
    for name in ("rigs", "frames"):
        (d / f"{name}{ext}").unlink(missing_ok=True)
