"""Synthetic shoots: render a hairstyle from the virtual rig and write the shoot folder recon reads.

:func:`write_synthetic_shoot` writes the layout of :mod:`recon.shoot` (through its :class:`~recon.shoot.ShootWriter`):
one JPEG per camera, the COLMAP calibration of the rig, the rig configuration ``rig.toml``, clean plates and
the ground truth (strands, head mesh, per-view hair masks and orientation maps). Output is deterministic in
``seed`` (noise, rig jitter, serials and timestamps).

One :class:`~studio.render.HairRenderer` prepares the strands once; then one worker thread per core
(numba's thread setting) takes the next camera and does all of that view on its own: render (single-threaded
kernels, the mesh pass on the renderer's GL thread), clean plate (the backdrop the render just drew, no strand
pass), develop (noise, JPEG) and write (checksums, truth PNGs). Whole views in flight, rather than each view's
kernels split over the cores, keep both cores busy the whole time: no barrier per kernel, no serial GL or
encoding step between them. The output does not depend on the order the views finish in.

:func:`contact_sheet` draws every view of a shoot into one PNG grid.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numba
import numpy as np

from hairfit.formats import write_strands
from hairfit.mesh import TriangleMesh, write_mesh
from hairfit.strands import StrandSet
from recon.shoot import ShootWriter, load_shoot
from studio.camera import develop, encode_jpeg
from studio.errors import StudioError
from studio.render import HairLook, HairRenderer, StudioLook, ViewRender
from studio.rig import IMAGE_HEIGHT, IMAGE_WIDTH, RigCamera, VirtualRig, make_rig

__all__ = ["contact_sheet", "write_synthetic_shoot"]

log = logging.getLogger(__name__)

_EPOCH = dt.datetime(2026, 1, 1, 9, 0, 0, tzinfo=dt.UTC)


def write_synthetic_shoot(
    out_dir: str | Path,
    strands: StrandSet,
    head_mesh: TriangleMesh | None,
    *,
    seed: int,
    n_cameras: int = 66,
    rig: VirtualRig | None = None,
    shoot_id: str | None = None,
    hair: HairLook = HairLook(),  # noqa: B008 - frozen dataclass
    studio: StudioLook = StudioLook(),  # noqa: B008
    samples: int = 0,
    plates: bool = True,
    truth: bool = True,
    exist_ok: bool = False,
) -> Path:
    """Render ``strands`` (+ ``head_mesh``) from every camera and write a complete shoot into ``out_dir``.

    Args:
        out_dir: the shoot folder (created; an existing shoot is refused unless ``exist_ok``).
        strands: hair in mm, project world frame.
        head_mesh: occluding head/body mesh in mm, or None.
        seed: seeds the rig (when ``rig`` is None), sensor noise, serials and timestamps.
        n_cameras: cameras of the default rig (ignored when ``rig`` is given).
        samples: MSAA samples of the renderer's mesh pass (0: one sample per pixel, fastest); the strands are
            always anti-aliased.
        plates, truth: also write clean plates / ground truth.

    Returns the shoot folder. The result passes :func:`recon.shoot.load_shoot`.
    """
    if strands.n_strands == 0:
        raise StudioError("cannot shoot an empty strand set")
    out = Path(out_dir)
    rig = rig or make_rig(seed=seed, n_cameras=n_cameras)
    trigger = _EPOCH + dt.timedelta(seconds=int(seed) % 86400)
    writer = ShootWriter(
        out,
        shoot_id=shoot_id or f"synthetic-seed{seed}",
        rig_id=rig.rig_id,
        calibration_ref=f"{rig.rig_id}:colmap",
        trigger_time=trigger,
        synthetic=True,
        exist_ok=exist_ok,
    )
    writer.write_calibration(rig.colmap_model())
    rig.write_toml(out / "rig.toml")
    if truth:
        tdir = writer.truth_dir()
        write_strands(tdir / "strands.hair", strands)
        if head_mesh is not None:
            write_mesh(tdir / "head.ply", head_mesh)
        else:
            write_mesh(tdir / "head.ply", TriangleMesh(np.zeros((3, 3), np.float32), np.array([[0, 1, 2]])))
    t0 = time.perf_counter()
    with HairRenderer(
        strands, head_mesh, width=IMAGE_WIDTH, height=IMAGE_HEIGHT, hair=hair, studio=studio, samples=samples, seed=seed
    ) as r:

        def shoot_view(cam: RigCamera) -> None:
            view = r.render(cam.camera, cam.image, threads=1)
            plate = r.render_plate(cam.camera, cam.image, threads=1) if plates else None
            stamp = trigger + dt.timedelta(microseconds=int(np.random.default_rng([seed, cam.position, 7]).integers(0, 4000)))
            _finish_view(writer, cam, view, plate, stamp, seed, studio, truth)

        _on_threads(shoot_view, rig.cameras, max(1, numba.get_num_threads()))
    manifest = writer.finish()
    log.info("wrote synthetic shoot %s: %d views in %.1f s", out, len(manifest.cameras), time.perf_counter() - t0)
    return out


def _on_threads(fn: Callable[[RigCamera], None], cams: Sequence[RigCamera], n_threads: int) -> None:
    """``fn(cam)`` for every camera, ``n_threads`` at a time; the first error cancels the views not yet started."""
    with ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="synthetic-shoot") as pool:
        futures = [pool.submit(fn, cam) for cam in cams]
        try:
            for f in futures:
                f.result()
        except BaseException:
            for f in futures:
                f.cancel()
            raise


def _finish_view(
    writer: ShootWriter,
    cam: RigCamera,
    view: ViewRender,
    plate: np.ndarray | None,
    stamp: dt.datetime,
    seed: int,
    studio: StudioLook,
    truth: bool,
) -> None:
    rng = np.random.default_rng([seed, cam.position])
    photo = develop(view.linear, rng=rng, studio=studio)
    writer.add_image(
        position=cam.position, serial=cam.serial, data=encode_jpeg(photo, quality=studio.jpeg_quality), timestamp=stamp
    )
    if plate is not None:
        plate_rgb = develop(plate, rng=np.random.default_rng([seed, cam.position, 1]), studio=studio)
        writer.add_plate(position=cam.position, serial=cam.serial, data=encode_jpeg(plate_rgb, quality=studio.jpeg_quality))
    if truth:
        writer.write_truth_maps(position=cam.position, serial=cam.serial, mask=view.mask, angle=view.angle, valid=view.valid)


def contact_sheet(shoot_dir: str | Path, png_path: str | Path, *, columns: int = 11, thumb_width: int = 144) -> Path:
    """Draw every view of a shoot (validated first) into a labelled grid PNG; returns ``png_path``."""
    import cv2

    shoot = load_shoot(shoot_dir, verify_checksums=False)
    cams = shoot.cameras
    if not cams:
        raise StudioError(f"shoot {shoot_dir} has no images")
    thumbs = []
    for cam in cams:
        img = shoot.read_image(cam)
        h, w = img.shape[:2]
        th = round(thumb_width * h / w)
        t = cv2.resize(img, (thumb_width, th), interpolation=cv2.INTER_AREA)
        label = f"{cam.position:02d} {cam.serial}"
        cv2.putText(t, label, (4, th - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 2, cv2.LINE_AA)
        cv2.putText(t, label, (4, th - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (255, 255, 255), 1, cv2.LINE_AA)
        thumbs.append(t)
    th = max(t.shape[0] for t in thumbs)
    rows = -(-len(thumbs) // columns)
    gap = 2
    sheet = np.full((rows * (th + gap) + gap, columns * (thumb_width + gap) + gap, 3), 24, np.uint8)
    for i, t in enumerate(thumbs):
        r, c = divmod(i, columns)
        y, x = gap + r * (th + gap), gap + c * (thumb_width + gap)
        sheet[y : y + t.shape[0], x : x + t.shape[1]] = t
    png_path = Path(png_path)
    if not cv2.imwrite(str(png_path), sheet):
        raise StudioError(f"cannot write {png_path}")
    return png_path
