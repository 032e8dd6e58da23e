"""A virtual 66-camera capture rig like the paper's capture set A (Hu et al. 2014, §7).

Set A: 66 synchronised Canon EOS Rebel T3i, 864×1296 images, 30 mm lenses. The T3i's APS-C sensor is
22.3 × 14.9 mm; the cameras stand in portrait, so the 14.9 mm side spans the 864 image columns and the
22.3 mm side the 1296 rows::

    fx = 30 mm · 864 px / 14.9 mm ≈ 1739.6 px        fy = 30 mm · 1296 px / 22.3 mm ≈ 1743.5 px

(the sensor is not exactly 3:2, so the pixels are 0.2 % non-square; we keep that honestly.)

Layout: rings of cameras around the seated subject plus a few overhead, 1.0–1.5 m from the head centre,
each aimed at a point near the head centre (small seeded jitter in aim, distance, roll, focal length and
principal point, as real mounted cameras have). Everything is in the project world frame: mm, +y up,
origin at the head centre, +z toward the face. Serial numbers, jitter and ids are deterministic in ``seed``.

:func:`make_rig` builds the rig; :meth:`VirtualRig.colmap_model` exports the calibration (one PINHOLE
camera per rig camera, image names as in :func:`recon.shoot.image_name`); :meth:`VirtualRig.write_toml`
writes the simple rig configuration the capture daemon reads.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hwmocks.errors import StudioError
from recon.colmap_model import Camera, ColmapModel, Image, rotmat_to_qvec
from recon.shoot import image_name

__all__ = ["IMAGE_HEIGHT", "IMAGE_WIDTH", "LENS_MM", "SENSOR_MM", "RigCamera", "VirtualRig", "make_rig"]

log = logging.getLogger(__name__)

IMAGE_WIDTH = 864
IMAGE_HEIGHT = 1296
LENS_MM = 30.0
#: APS-C sensor of the Canon EOS Rebel T3i, (long side, short side) in mm
SENSOR_MM = (22.3, 14.9)

#: rings: (elevation of the camera above the head centre in degrees, number of cameras, distance in mm).
#: 18 + 20 + 16 + 8 + 4 = 66 for the default rig.
_RINGS_66 = ((-20.0, 18, 1250.0), (2.0, 20, 1300.0), (25.0, 16, 1250.0), (50.0, 8, 1150.0), (72.0, 4, 1050.0))


def nominal_focal_px() -> tuple[float, float]:
    """``(fx, fy)`` in pixels of a 30 mm lens on the portrait APS-C sensor at 864×1296."""
    long_mm, short_mm = SENSOR_MM
    return LENS_MM * IMAGE_WIDTH / short_mm, LENS_MM * IMAGE_HEIGHT / long_mm


@dataclass(frozen=True)
class RigCamera:
    """One camera of the rig.

    Attributes:
        position: rig position number (1-based, as labelled on the booth), also the COLMAP image/camera id.
        serial: camera serial number, e.g. ``"SN4DA1C3"``.
        trigger_channel: output channel of the trigger box wired to this camera.
        camera: intrinsics (PINHOLE, 864×1296).
        image: extrinsics (world → camera) with ``name`` = the shoot image name.
    """

    position: int
    serial: str
    trigger_channel: int
    camera: Camera
    image: Image

    @property
    def name(self) -> str:
        return self.image.name

    @property
    def centre(self) -> np.ndarray:
        """``(3,)`` camera centre, mm."""
        return self.image.centre


@dataclass(frozen=True)
class VirtualRig:
    """The whole rig: an id and its cameras in position order."""

    rig_id: str
    cameras: tuple[RigCamera, ...]

    def __len__(self) -> int:
        return len(self.cameras)

    def colmap_model(self) -> ColmapModel:
        """The calibration as a COLMAP model (no 3D points)."""
        return ColmapModel(
            cameras={c.camera.camera_id: c.camera for c in self.cameras},
            images={c.image.image_id: c.image for c in self.cameras},
        )

    def toml(self) -> str:
        """The rig configuration as TOML text (``rig_id``, image size, ``[[cameras]]`` entries)."""
        lines = [
            "# hairbooth rig configuration (virtual studio). Units: mm; frame: +y up, +z toward the face.",
            f'rig_id = "{self.rig_id}"',
            f"image_width = {IMAGE_WIDTH}",
            f"image_height = {IMAGE_HEIGHT}",
            f"lens_mm = {LENS_MM}",
            "",
        ]
        for c in self.cameras:
            x, y, z = (float(v) for v in c.centre)
            lines += [
                "[[cameras]]",
                f'serial = "{c.serial}"',
                f"position = {c.position}",
                f"trigger_channel = {c.trigger_channel}",
                f'image = "{c.name}"',
                f"centre_mm = [{x:.3f}, {y:.3f}, {z:.3f}]",
                "",
            ]
        return "\n".join(lines)

    def write_toml(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(self.toml(), encoding="utf-8")
        return path


def look_at(
    centre: np.ndarray, target: np.ndarray, *, up: tuple[float, float, float] = (0.0, 1.0, 0.0), roll_deg: float = 0.0
) -> np.ndarray:
    """``(3, 3)`` world-to-camera rotation of a camera at ``centre`` looking at ``target`` (x right, y down)."""
    z = np.asarray(target, float) - np.asarray(centre, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise StudioError("a camera cannot look straight along the up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    if roll_deg:
        a = np.deg2rad(roll_deg)
        rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        r = rz @ r
    return r


def _serials(rng: np.random.Generator, n: int) -> list[str]:
    out: list[str] = []
    while len(out) < n:
        s = f"SN{int(rng.integers(0, 16**6)):06X}"
        if s not in out:
            out.append(s)
    return out


def make_rig(
    *,
    seed: int = 0,
    n_cameras: int = 66,
    aim: tuple[float, float, float] = (0.0, -30.0, 10.0),
    jitter: bool = True,
    rig_id: str | None = None,
) -> VirtualRig:
    """Build a virtual rig of ``n_cameras`` (default 66) around the head.

    With ``n_cameras != 66`` the five rings keep their proportions. ``jitter=False`` gives the nominal rig
    (exact aim, nominal focal, centred principal point). Every camera sees the whole head.
    """
    if not 1 <= n_cameras <= 500:
        raise StudioError(f"n_cameras must be in [1, 500], got {n_cameras}")
    rng = np.random.default_rng([seed, 0x5EED_C0DE])
    counts = np.array([r[1] for r in _RINGS_66], dtype=float)
    if n_cameras == 66:
        per_ring = counts.astype(int)
    else:
        per_ring = np.floor(counts / counts.sum() * n_cameras).astype(int)
        for i in np.argsort(-(counts / counts.sum() * n_cameras - per_ring))[: n_cameras - per_ring.sum()]:
            per_ring[i] += 1
    fx0, fy0 = nominal_focal_px()
    serials = _serials(rng, n_cameras)
    target0 = np.asarray(aim, dtype=float)
    cams: list[RigCamera] = []
    pos = 0
    for ring, ((elev, _, dist), n) in enumerate(zip(_RINGS_66, per_ring, strict=True)):
        offset = 0.5 * (ring % 2)  # stagger neighbouring rings
        for k in range(n):
            pos += 1
            az = 2 * np.pi * (k + offset) / max(n, 1)
            el = np.deg2rad(elev)
            d = dist
            target = target0.copy()
            roll = 0.0
            fx, fy, cx, cy = fx0, fy0, IMAGE_WIDTH / 2, IMAGE_HEIGHT / 2
            if jitter:
                az += np.deg2rad(rng.uniform(-2.0, 2.0))
                el += np.deg2rad(rng.uniform(-1.5, 1.5))
                d *= rng.uniform(0.96, 1.04)
                target = target + rng.uniform(-15.0, 15.0, 3)
                roll = rng.uniform(-1.5, 1.5)
                s = rng.uniform(0.995, 1.005)
                fx, fy = fx * s, fy * s
                cx += rng.uniform(-4.0, 4.0)
                cy += rng.uniform(-4.0, 4.0)
            # azimuth 0 is in front of the face (+z), increasing toward the subject's left (+x)
            centre = target0 + d * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
            r = look_at(centre, target, roll_deg=roll)
            t = -r @ centre
            camera = Camera(pos, "PINHOLE", IMAGE_WIDTH, IMAGE_HEIGHT, np.array([fx, fy, cx, cy]))
            image = Image(pos, rotmat_to_qvec(r), t, pos, image_name(pos, serials[pos - 1]))
            cams.append(RigCamera(pos, serials[pos - 1], pos, camera, image))
    rid = rig_id or f"virtual-setA-{n_cameras}cam-seed{seed}"
    log.debug("built rig %s with %d cameras", rid, len(cams))
    return VirtualRig(rid, tuple(cams))
