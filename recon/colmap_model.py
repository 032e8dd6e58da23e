"""COLMAP sparse models: read and write ``cameras``/``images``/``points3D`` (text), read the ``.bin`` variants.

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

Camera models with projection support: ``SIMPLE_PINHOLE``, ``PINHOLE``, ``SIMPLE_RADIAL``, ``RADIAL``,
``OPENCV``, ``FULL_OPENCV``. Every other COLMAP model is read and written (parameters kept verbatim) but
:meth:`Camera.project` raises for it.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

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

#: COLMAP model name -> (model id, number of parameters); ids as in ``colmap/sensor/models.h``.
CAMERA_MODELS: dict[str, tuple[int, int]] = {
    "SIMPLE_PINHOLE": (0, 3),
    "PINHOLE": (1, 4),
    "SIMPLE_RADIAL": (2, 4),
    "RADIAL": (3, 5),
    "OPENCV": (4, 8),
    "OPENCV_FISHEYE": (5, 8),
    "FULL_OPENCV": (6, 12),
    "FOV": (7, 5),
    "SIMPLE_RADIAL_FISHEYE": (8, 4),
    "RADIAL_FISHEYE": (9, 5),
    "THIN_PRISM_FISHEYE": (10, 12),
}
_MODEL_BY_ID = {mid: name for name, (mid, _) in CAMERA_MODELS.items()}
_PROJECTABLE = {"SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV"}
_INVALID_POINT3D = 2**64 - 1  # COLMAP's kInvalidPoint3DId as written in images.bin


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
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "FOV", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
            return float(p[0]), float(p[0])
        return float(p[0]), float(p[1])

    @property
    def principal_point(self) -> tuple[float, float]:
        """``(cx, cy)`` in COLMAP pixel coordinates (image centre is ``(W/2, H/2)``)."""
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "FOV", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
            return float(p[1]), float(p[2])
        return float(p[2]), float(p[3])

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


# ---------------------------------------------------------------------------------------------- text I/O
def _data_lines(path: Path) -> Iterator[tuple[int, str]]:
    with open(path, encoding="utf-8") as fh:
        for number, line in enumerate(fh, 1):
            yield number, line.rstrip("\r\n")


def _num(path: Path, number: int, tokens: list[str], kind: type) -> list:
    try:
        return [kind(t) for t in tokens]
    except ValueError:
        raise ColmapModelError(f"{path}:{number}: expected numbers, got {' '.join(tokens)!r}") from None


def read_cameras_text(path: str | Path) -> dict[int, Camera]:
    path = Path(path)
    cameras: dict[int, Camera] = {}
    for number, line in _data_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if len(tok) < 5:
            raise ColmapModelError(f"{path}:{number}: a camera line needs CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")
        cid, w, h = _num(path, number, [tok[0], tok[2], tok[3]], int)
        try:
            cameras[cid] = Camera(cid, tok[1], w, h, _num(path, number, tok[4:], float))
        except ColmapModelError as exc:
            raise ColmapModelError(f"{path}:{number}: {exc}") from None
    return cameras


def read_images_text(path: str | Path) -> dict[int, Image]:
    path = Path(path)
    images: dict[int, Image] = {}
    lines = list(_data_lines(path))
    i = 0
    while i < len(lines):
        number, line = lines[i]
        s = line.strip()
        i += 1
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if len(tok) != 10:
            raise ColmapModelError(f"{path}:{number}: an image line needs IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        image_id, camera_id = _num(path, number, [tok[0], tok[8]], int)
        pose = _num(path, number, tok[1:8], float)
        # the keypoint line follows unconditionally (it may be empty), as in COLMAP's reader
        pts = lines[i][1].split() if i < len(lines) else []
        i += 1
        if len(pts) % 3:
            raise ColmapModelError(f"{path}:{number + 1}: POINTS2D must be triples X Y POINT3D_ID")
        arr = np.array(_num(path, number + 1, pts, float), dtype=np.float64).reshape(-1, 3)
        try:
            images[image_id] = Image(image_id, pose[:4], pose[4:], camera_id, tok[9], arr[:, :2], arr[:, 2].astype(np.int64))
        except ColmapModelError as exc:
            raise ColmapModelError(f"{path}:{number}: {exc}") from None
    return images


def read_points3D_text(path: str | Path) -> dict[int, Point3D]:
    path = Path(path)
    points: dict[int, Point3D] = {}
    for number, line in _data_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if len(tok) < 8 or (len(tok) - 8) % 2:
            raise ColmapModelError(f"{path}:{number}: a point line needs POINT3D_ID X Y Z R G B ERROR TRACK[] pairs")
        pid = _num(path, number, tok[:1], int)[0]
        xyz = _num(path, number, tok[1:4], float)
        rgb = _num(path, number, tok[4:7], int)
        err = _num(path, number, tok[7:8], float)[0]
        track = np.array(_num(path, number, tok[8:], int), dtype=np.int64).reshape(-1, 2)
        points[pid] = Point3D(pid, xyz, rgb, err, track[:, 0], track[:, 1])
    return points


def _fmt(x: float) -> str:
    return repr(float(x))  # shortest round-trip representation


def write_cameras_text(path: str | Path, cameras: dict[int, Camera]) -> None:
    out = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    out.append(f"# Number of cameras: {len(cameras)}")
    for cid in sorted(cameras):
        c = cameras[cid]
        out.append(" ".join([str(cid), c.model, str(c.width), str(c.height), *(_fmt(p) for p in c.params)]))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


def write_images_text(path: str | Path, images: dict[int, Image]) -> None:
    n_obs = sum(im.xys.shape[0] for im in images.values())
    mean_obs = n_obs / len(images) if images else 0.0
    out = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(images)}, mean observations per image: {mean_obs}",
    ]
    for iid in sorted(images):
        im = images[iid]
        out.append(" ".join([str(iid), *(_fmt(q) for q in im.qvec), *(_fmt(t) for t in im.tvec), str(im.camera_id), im.name]))
        out.append(" ".join(f"{_fmt(x)} {_fmt(y)} {int(p)}" for (x, y), p in zip(im.xys, im.point3D_ids, strict=True)))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


def write_points3D_text(path: str | Path, points: dict[int, Point3D]) -> None:
    track_len = sum(p.image_ids.size for p in points.values())
    mean_track = track_len / len(points) if points else 0.0
    out = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
        f"# Number of points: {len(points)}, mean track length: {mean_track}",
    ]
    for pid in sorted(points):
        p = points[pid]
        track = " ".join(f"{int(i)} {int(j)}" for i, j in zip(p.image_ids, p.point2D_idxs, strict=True))
        line = " ".join([str(pid), *(_fmt(x) for x in p.xyz), *(str(int(c)) for c in p.rgb), _fmt(p.error)])
        out.append(f"{line} {track}".rstrip())
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


# ---------------------------------------------------------------------------------------------- binary I/O
class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.data = path.read_bytes()
        self.pos = 0

    def take(self, fmt: str) -> tuple:
        size = struct.calcsize(fmt)
        if self.pos + size > len(self.data):
            raise ColmapModelError(f"{self.path}: truncated at byte {self.pos}")
        out = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return out

    def array(self, dtype: np.dtype, count: int) -> np.ndarray:
        dtype = np.dtype(dtype)
        size = dtype.itemsize * count
        if self.pos + size > len(self.data):
            raise ColmapModelError(f"{self.path}: truncated at byte {self.pos}")
        out = np.frombuffer(self.data, dtype=dtype, count=count, offset=self.pos).copy()
        self.pos += size
        return out

    def cstring(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise ColmapModelError(f"{self.path}: unterminated image name at byte {self.pos}")
        s = self.data[self.pos : end].decode("utf-8")
        self.pos = end + 1
        return s


def read_cameras_binary(path: str | Path) -> dict[int, Camera]:
    r = _Reader(Path(path))
    (n,) = r.take("<Q")
    cameras = {}
    for _ in range(n):
        cid, mid, w, h = r.take("<iiQQ")
        if mid not in _MODEL_BY_ID:
            raise ColmapModelError(f"{path}: camera {cid} has unknown model id {mid}")
        name = _MODEL_BY_ID[mid]
        params = r.array("<f8", CAMERA_MODELS[name][1])
        cameras[cid] = Camera(cid, name, w, h, params)
    return cameras


def read_images_binary(path: str | Path) -> dict[int, Image]:
    r = _Reader(Path(path))
    (n,) = r.take("<Q")
    images = {}
    for _ in range(n):
        vals = r.take("<I7dI")
        name = r.cstring()
        (n2d,) = r.take("<Q")
        rec = r.array(np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<u8")]), n2d)
        ids = rec["id"].astype(np.int64)  # 2**64 - 1 wraps to -1
        xys = np.stack([rec["x"], rec["y"]], axis=1) if n2d else np.zeros((0, 2))
        images[vals[0]] = Image(vals[0], vals[1:5], vals[5:8], vals[8], name, xys, ids)
    return images


def read_points3D_binary(path: str | Path) -> dict[int, Point3D]:
    r = _Reader(Path(path))
    (n,) = r.take("<Q")
    points = {}
    for _ in range(n):
        pid, x, y, z, cr, cg, cb, err, tl = r.take("<Q3d3BdQ")
        track = r.array("<i4", 2 * tl).reshape(-1, 2).astype(np.int64)
        points[pid] = Point3D(pid, (x, y, z), (cr, cg, cb), err, track[:, 0], track[:, 1])
    return points


def write_cameras_binary(path: str | Path, cameras: dict[int, Camera]) -> None:
    parts = [struct.pack("<Q", len(cameras))]
    for cid in sorted(cameras):
        c = cameras[cid]
        parts.append(struct.pack("<iiQQ", cid, CAMERA_MODELS[c.model][0], c.width, c.height))
        parts.append(c.params.astype("<f8").tobytes())
    Path(path).write_bytes(b"".join(parts))


def write_images_binary(path: str | Path, images: dict[int, Image]) -> None:
    parts = [struct.pack("<Q", len(images))]
    for iid in sorted(images):
        im = images[iid]
        parts.append(struct.pack("<I7dI", iid, *im.qvec, *im.tvec, im.camera_id))
        parts.append(im.name.encode("utf-8") + b"\0")
        parts.append(struct.pack("<Q", im.xys.shape[0]))
        rec = np.zeros(im.xys.shape[0], dtype=np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")]))
        rec["x"], rec["y"], rec["id"] = im.xys[:, 0], im.xys[:, 1], im.point3D_ids
        parts.append(rec.tobytes())
    Path(path).write_bytes(b"".join(parts))


def write_points3D_binary(path: str | Path, points: dict[int, Point3D]) -> None:
    parts = [struct.pack("<Q", len(points))]
    for pid in sorted(points):
        p = points[pid]
        parts.append(struct.pack("<Q3d3BdQ", pid, *p.xyz, *(int(c) for c in p.rgb), p.error, p.image_ids.size))
        parts.append(np.stack([p.image_ids, p.point2D_idxs], axis=1).astype("<i4").tobytes())
    Path(path).write_bytes(b"".join(parts))


# ---------------------------------------------------------------------------------------------- model I/O
def read_model(directory: str | Path, *, ext: str | None = None) -> ColmapModel:
    """Read ``cameras``/``images``/``points3D`` from ``directory`` (``ext`` ``".txt"`` or ``".bin"``; found if None).

    ``points3D`` may be missing (an empty point set is read). Raises :class:`ColmapModelError` on any
    malformed file and :class:`FileNotFoundError` when the cameras or images file is absent.
    """
    d = Path(directory)
    if ext is None:
        if (d / "cameras.txt").exists() and (d / "images.txt").exists():
            ext = ".txt"
        elif (d / "cameras.bin").exists() and (d / "images.bin").exists():
            ext = ".bin"
        else:
            raise FileNotFoundError(2, "no COLMAP model (cameras.txt/images.txt or cameras.bin/images.bin)", str(d))
    if ext not in (".txt", ".bin"):
        raise ColmapModelError(f"COLMAP model extension must be .txt or .bin, got {ext!r}")
    text = ext == ".txt"
    cameras = (read_cameras_text if text else read_cameras_binary)(d / f"cameras{ext}")
    images = (read_images_text if text else read_images_binary)(d / f"images{ext}")
    pfile = d / f"points3D{ext}"
    points = (read_points3D_text if text else read_points3D_binary)(pfile) if pfile.exists() else {}
    model = ColmapModel(cameras, images, points)
    log.debug("read COLMAP model %s: %d cameras, %d images, %d points", d, len(cameras), len(images), len(points))
    return model


def write_model(directory: str | Path, model: ColmapModel, *, ext: str = ".txt") -> None:
    """Write ``model`` as ``cameras``/``images``/``points3D`` + ``ext`` (``.txt`` or ``.bin``) into ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    if ext == ".txt":
        write_cameras_text(d / "cameras.txt", model.cameras)
        write_images_text(d / "images.txt", model.images)
        write_points3D_text(d / "points3D.txt", model.points3D)
    elif ext == ".bin":
        write_cameras_binary(d / "cameras.bin", model.cameras)
        write_images_binary(d / "images.bin", model.images)
        write_points3D_binary(d / "points3D.bin", model.points3D)
    else:
        raise ColmapModelError(f"COLMAP model extension must be .txt or .bin, got {ext!r}")
