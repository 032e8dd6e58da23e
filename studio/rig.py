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
writes the rig configuration (:mod:`rig.config` schema) of a simulated booth the capture daemon reads.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from recon.colmap_model import Camera, ColmapModel, Image, rotmat_to_qvec
from recon.shoot import image_name
from studio.errors import StudioError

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

    def toml(
        self,
        *,
        store_dir: str | Path = "store",
        replay_dir: str | Path | None = None,
        trigger_backend: str = "gpiod",
        calibration_dir: str | Path | None = None,
        n_buses: int = 6,
        channels_per_box: int = 24,
        feedback: bool = True,
        pulse_ms: float = 50.0,
        api_port: int = 8080,
    ) -> str:
        """The rig configuration (schema of :mod:`rig.config`) as TOML text, for a simulated booth.

        The trigger is ``simulated`` (the real adapter over a hwmocks transport) with ``trigger_backend``
        ``"gpiod"`` (release/focus line offsets ``2k``/``2k + 1`` on ``/dev/gpiochip0`` for the ``k``-th
        camera, flash feedback on ``/dev/gpiochip1`` line ``k`` when ``feedback``), ``"esper"`` (enough
        chained boxes of ``channels_per_box`` outputs for the highest channel), ``"usb"`` (enough stock 8-relay HID
        boards ``HB001``, ``HB002``, … for the highest channel) or ``"ch340"`` (enough 8-relay CH340 boards on
        ``/dev/ttyUSB0``, …). Cameras are replay cameras (``replay_dir``: the shoot
        they replay), spread in position order over ``n_buses`` USB buses ``usb0``… as contiguous blocks
        (neighbouring cameras share a hub). Relative paths are relative to the file's folder.
        """
        if trigger_backend not in ("gpiod", "esper", "usb", "ch340"):
            raise StudioError(f"trigger_backend must be 'gpiod', 'esper', 'usb' or 'ch340', got {trigger_backend!r}")
        if not 1 <= n_buses <= 64:
            raise StudioError(f"n_buses must be in [1, 64], got {n_buses}")
        if not 1 <= channels_per_box <= 64:
            raise StudioError(f"channels_per_box must be in [1, 64], got {channels_per_box}")
        n = len(self.cameras)
        max_ch = max(c.trigger_channel for c in self.cameras)
        lines = [
            "# hairbooth rig configuration of the virtual studio (studio.rig); schema: rig/config/.",
            "# Simulated trigger and replay cameras. Units are in the key names (_ms, _s, _mb_per_s).",
            f"rig_id = {_toml_str(self.rig_id)}",
            "",
            "[store]",
            f"path = {_toml_str(store_dir)}",
        ]
        if calibration_dir is not None:
            lines.append(f"calibration = {_toml_str(calibration_dir)}")
        lines += [
            "",
            "[api]",
            'host = "127.0.0.1"',
            f"port = {int(api_port)}",
            "",
            "[timeouts]",
            "camera_open_s = 10.0",
            "frame_s = 5.0",
            "download_s = 30.0",
            "trigger_ack_ms = 50.0",
            "max_capture_spread_ms = 40.0",
            "shot_s = 120.0",
            "",
            "[trigger]",
            f'backend = "{trigger_backend}"',
            "simulated = true",
            f"pulse_ms = {float(pulse_ms)}",
            "focus_lead_ms = 200.0",
            "",
        ]
        if trigger_backend == "gpiod":
            lines += ["[trigger.gpiod]", 'chip = "/dev/gpiochip0"', 'consumer = "hairbooth"', "active_low = false"]
            if feedback:
                lines.append('feedback_chip = "/dev/gpiochip1"')
            for table, offset in (("release_lines", lambda k: 2 * k), ("focus_lines", lambda k: 2 * k + 1)) + (
                (("feedback_lines", lambda k: k),) if feedback else ()
            ):
                lines += ["", f"[trigger.gpiod.{table}]"]
                lines += [f'"{c.trigger_channel}" = {offset(k)}' for k, c in enumerate(self.cameras)]
        elif trigger_backend == "esper":
            boxes = max_ch // channels_per_box + 1
            ports = ", ".join(f'"/dev/ttyACM{i}"' for i in range(boxes))
            lines += ["[trigger.esper]", f"ports = [{ports}]", f"channels_per_box = {channels_per_box}", "baud = 115200",
                      "ack_timeout_ms = 50.0"]
        elif trigger_backend == "ch340":
            ports = ", ".join(f'"/dev/ttyUSB{i}"' for i in range((max_ch + 1 + 7) // 8))  # 8-relay boards
            lines += ["[trigger.ch340]", f"ports = [{ports}]", "channels_per_board = 8", "baud = 9600"]
        else:
            serials = ", ".join(f'"HB{i + 1:03d}"' for i in range((max_ch + 1 + 7) // 8))  # stock 8-relay boards
            lines += ["[trigger.usb]", "vendor_id = 0x16c0", "product_id = 0x05df", f"serials = [{serials}]",
                      "channels_per_board = 8"]
        lines += [
            "",
            "[cameras]",
            'backend = "replay"',
            "max_downloads_per_bus = 2",
            "keepalive_s = 30.0",
            "delete_after_download = false",
            "",
            "[cameras.settings]",
            "iso = 100",
            'aperture = "8"',
            'shutter = "1/125"',
            'capture_target = "card"',
            'image_format = "jpeg"',
            "",
            "[cameras.replay]",
        ]
        if replay_dir is not None:
            lines.append(f"shoot_dir = {_toml_str(replay_dir)}")
        lines += ["shutter_lag_ms = 97.0", "shutter_jitter_ms = 7.0", "bus_mb_per_s = 18.0", "seed = 0", ""]
        for k, c in enumerate(self.cameras):
            lines += [
                "[[camera]]",
                f"serial = {_toml_str(c.serial)}",
                f"position = {c.position}",
                f'bus = "usb{k * n_buses // n}"',
                f"trigger_channel = {c.trigger_channel}",
                "",
            ]
        return "\n".join(lines)

    def write_toml(self, path: str | Path, **options: Any) -> Path:
        """Write :meth:`toml` (with ``options``) to ``path``; returns the path."""
        path = Path(path)
        path.write_text(self.toml(**options), encoding="utf-8")
        return path


def _toml_str(value: str | Path) -> str:
    """A TOML basic string (JSON's escapes are valid TOML escapes)."""
    return json.dumps(str(value), ensure_ascii=False)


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
