"""Rig calibration from photographs: COLMAP structure-from-motion in-process (pycolmap), then the metric frame.

``hairbooth calibrate SHOOT_DIR --out CALIB_DIR`` photographs a textured target with every camera (see
:mod:`studio.calib_target` for the synthetic one) and recovers every camera's intrinsics and pose:

1. **features** — SIFT per image (``pycolmap.extract_features``), one COLMAP camera per physical camera
   (``CameraMode.PER_IMAGE``; model ``OPENCV`` by default: the booth's sensors are not exactly square-pixelled,
   which ``SIMPLE_RADIAL`` cannot express).
2. **matching** — image pairs: all of them, or with a camera layout only cameras whose viewing directions
   differ by less than ``neighbour_angle_deg`` (cameras on opposite sides of the booth share nothing; this cuts
   66 cameras' 2145 pairs to a few hundred). ``pycolmap.match_image_pairs`` with geometric verification.
3. **mapping** — ``pycolmap.incremental_mapping``; its ``next_image_callback`` drives the progress. The
   largest model is kept; images outside it are reported as unregistered. Lens distortion is held at zero
   while the model grows (estimated from one new image's matches it can drag that image's pose far off) and
   freed in a last global bundle adjustment with every view in (``pycolmap.create_default_bundle_adjuster``), optionally
   with the principal points (``refine_principal_point``).
4. **metric frame** — SfM has no scale and no world frame. Both come from the **camera layout**: the
   surveyed camera centres of the rig (``centre_mm`` per camera in the layout file, by default
   ``SHOOT_DIR/layout.toml``; :func:`read_layout`, :func:`write_layout`). A robust similarity (Umeyama,
   refitted without cameras that sit more than ``layout_tolerance_mm`` from their surveyed place) maps the
   reconstruction onto them, giving mm, the head-centred origin and +y up at once. This is the "known
   distance" method generalised to every camera pair (the scale error falls as 1/√N with survey noise); the
   per-camera residual is reported so a camera knocked out of place shows up. Without a layout the model
   stays in SfM's arbitrary frame and is marked unscaled.

Outputs (:func:`calibrate_shoot`): ``CALIB_DIR/cameras.txt, images.txt, points3D.txt`` (COLMAP text, image
names as in the shoot) and ``CALIB_DIR/calibration.json`` (:data:`CALIBRATION_FILE`): the calibration id, rig
id, reprojection errors (overall and per camera), unregistered cameras, the layout fit, config and timings.

**Reuse by later shoots.** A rig calibration serves every later shoot of the same rig until a camera moves.
Its id is ``<rig_id>@<12 hex digits of the SHA-256 of cameras.txt + images.txt>`` (the same model always gets
the same id). A shoot references it by (a) a copy of the model in its ``calibration/`` folder (image names
match, since shoot image names are ``posNN_SERIAL.jpg`` for every shoot of a rig) plus the ``calibration.json``,
and (b) the id in its manifest's ``calibration.ref``; :func:`install_calibration` does (a) and returns the id
for (b), and :func:`recon.shoot.load_shoot` checks that the two agree when the ``calibration.json`` is there.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import logging
import shutil
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hairfit.progress import Progress, no_progress
from recon.colmap_model import CAMERA_MODELS, ColmapModel, Image, Point3D, read_model, rotmat_to_qvec, write_model
from recon.errors import ReconError, ShootError
from recon.imagefile import image_size
from recon.shoot import MANIFEST_NAME, NestedTooDeep, image_name, parse_bounded, read_manifest

__all__ = [
    "CALIBRATION_FILE",
    "LAYOUT_FILE",
    "CalibrationConfig",
    "CalibrationError",
    "CalibrationResult",
    "CameraLayout",
    "calibrate",
    "calibrate_shoot",
    "calibration_id",
    "drop_images",
    "install_calibration",
    "load_calibration",
    "neighbour_pairs",
    "read_layout",
    "reprojection_errors",
    "robust_similarity",
    "transform_model",
    "umeyama",
    "write_layout",
]

log = logging.getLogger(__name__)

#: the calibration record next to the model
CALIBRATION_FILE = "calibration.json"
#: the camera layout a calibration shoot carries (surveyed camera centres)
LAYOUT_FILE = "layout.toml"
_FORMAT = "hairbooth-calibration"
_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


class CalibrationError(ReconError, RuntimeError):
    """Calibration could not produce a usable model (too few images, nothing registered, a bad layout)."""


@dataclass(frozen=True)
class CalibrationConfig:
    """Options of :func:`calibrate`.

    Attributes:
        camera_model: COLMAP model of every camera (``OPENCV``, ``SIMPLE_RADIAL``, ``RADIAL``, ``PINHOLE``, ...).
        focal_px: initial focal length in pixels (None: the layout's ``focal_px``, else the photos' EXIF focal
            length, else COLMAP's guess of 1.2 × the larger image side). A prior matters: without one, a camera
            that sees mostly one plane can register with a wrong focal length and pose (seen in our tests).
        max_features: SIFT features per image.
        first_octave: SIFT's first octave (-1 upsamples the image: finer features, 3-4x slower; 0 is enough for
            a target whose blobs span a few pixels).
        pairing: ``"layout"`` (neighbours by viewing direction, needs a layout; falls back to exhaustive
            without one) or ``"exhaustive"``.
        neighbour_angle_deg: with ``"layout"`` pairing, match cameras whose directions from the layout's
            target differ by less than this (degrees).
        refine_principal_point: refine principal points in a last global bundle adjustment (off: with a compact
            target they trade against the rotations and made the poses worse in our tests).
        layout_tolerance_mm: a camera whose aligned centre is further than this from its surveyed centre is
            left out of the similarity fit and reported as rejected.
        drop_rejected: also remove rejected cameras from the model (a mis-registered camera would poison the
            stereo; a camera that really moved needs its layout entry fixed and a new calibration).
        min_registered: fail unless at least this many images register.
        num_threads: threads for pycolmap (-1: all cores).
        seed: pycolmap's random seed (RANSAC and mapper).
    """

    camera_model: str = "OPENCV"
    focal_px: float | None = None
    max_features: int = 3000
    first_octave: int = 0
    pairing: str = "layout"
    neighbour_angle_deg: float = 60.0
    refine_principal_point: bool = False
    layout_tolerance_mm: float = 25.0
    drop_rejected: bool = True
    min_registered: int = 3
    num_threads: int = -1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.camera_model not in CAMERA_MODELS:
            raise CalibrationError(f"unknown COLMAP camera model {self.camera_model!r}; known: {', '.join(CAMERA_MODELS)}")
        if self.focal_px is not None and not self.focal_px > 0:
            raise CalibrationError(f"focal_px must be positive, got {self.focal_px}")
        if not 100 <= self.max_features <= 100_000:
            raise CalibrationError(f"max_features must be in [100, 100000], got {self.max_features}")
        if self.first_octave not in (-1, 0, 1):
            raise CalibrationError(f"first_octave must be -1, 0 or 1, got {self.first_octave}")
        if self.pairing not in ("layout", "exhaustive"):
            raise CalibrationError(f"pairing must be 'layout' or 'exhaustive', got {self.pairing!r}")
        if not 0 < self.neighbour_angle_deg <= 180:
            raise CalibrationError(f"neighbour_angle_deg must be in (0, 180], got {self.neighbour_angle_deg}")
        if not self.layout_tolerance_mm > 0:
            raise CalibrationError(f"layout_tolerance_mm must be positive, got {self.layout_tolerance_mm}")
        if self.min_registered < 2:
            raise CalibrationError(f"min_registered must be >= 2, got {self.min_registered}")


@dataclass(frozen=True)
class CameraLayout:
    """What a technician knows of the rig before calibrating it.

    Attributes:
        rig_id: the rig.
        centres: ``centres[name]`` is a camera's surveyed ``(3,)`` float64 centre, mm, world frame.
        focal_px: the lenses' nominal focal length in pixels (lens mm × image px / sensor mm), or None.
        target: ``(3,)`` mm, the point the cameras look at: the world origin (the head centre) unless the file
            says ``target_mm`` — a subset of the rig (a front sector) would bias the cameras' mean.
        source: where it was read from.
    """

    rig_id: str
    centres: dict[str, np.ndarray]
    focal_px: float | None = None
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = "<layout>"


@dataclass
class CalibrationResult:
    """What :func:`calibrate` recovered.

    Attributes:
        model: the COLMAP model, in mm in the world frame when ``scaled`` (else SfM units).
        calibration_id: ``<rig_id>@<digest>`` (see :func:`calibration_id`).
        registered: names of the images in the model; ``unregistered``: the others.
        per_camera_px: mean reprojection error (px) per registered image name.
        mean_px: mean reprojection error over every observation (px).
        report: the JSON-ready record written to ``calibration.json``.
    """

    model: ColmapModel
    calibration_id: str
    registered: list[str]
    unregistered: list[str]
    per_camera_px: dict[str, float]
    mean_px: float
    scaled: bool
    report: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------- layout
def read_layout(path: str | Path) -> CameraLayout:
    """Read camera centres from a TOML layout.

    Accepted: a top-level ``rig_id``, an optional ``focal_px`` (the lenses' nominal focal length, pixels: the
    calibration's initial guess), an optional ``target_mm`` (what the cameras look at; default the origin)
    and an array of tables ``[[camera]]`` (or ``[[cameras]]``), each with ``centre_mm = [x, y, z]`` (mm,
    project world frame) and either ``image = "posNN_SERIAL.jpg"`` or ``position`` + ``serial``. Entries
    without ``centre_mm`` are skipped and other keys ignored, so a rig configuration that carries the centres
    serves too. Raises :class:`CalibrationError` naming the file and entry on a bad value.
    """
    path = Path(path)
    try:
        doc = parse_bounded(tomllib.loads, path.read_text(encoding="utf-8"))
    except NestedTooDeep as exc:
        raise CalibrationError(f"{path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{path}: not valid TOML: {exc}") from None
    entries = next((doc[k] for k in ("camera", "cameras") if isinstance(doc.get(k), list)), None)
    if entries is None:
        raise CalibrationError(f"{path}: no [[camera]] entries (each with image or position + serial, and centre_mm)")
    centres: dict[str, np.ndarray] = {}
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or "centre_mm" not in e:
            continue
        c = e["centre_mm"]
        if not (isinstance(c, list) and len(c) == 3 and all(isinstance(v, int | float) and not isinstance(v, bool) for v in c)):
            raise CalibrationError(f"{path}: cameras[{i}].centre_mm must be three numbers (mm), got {c!r}")
        if isinstance(e.get("image"), str):
            name = Path(e["image"]).name
        elif isinstance(e.get("position"), int) and isinstance(e.get("serial"), str):
            name = image_name(e["position"], e["serial"])
        else:
            raise CalibrationError(f"{path}: cameras[{i}] needs 'image' or 'position' and 'serial'")
        if name in centres:
            raise CalibrationError(f"{path}: cameras[{i}]: image {name} is listed twice")
        centres[name] = np.asarray(c, dtype=np.float64)
    if len(centres) < 3:
        raise CalibrationError(f"{path}: a layout needs centre_mm for at least 3 cameras, found {len(centres)}")
    focal = doc.get("focal_px")
    if focal is not None and not (isinstance(focal, int | float) and not isinstance(focal, bool) and focal > 0):
        raise CalibrationError(f"{path}: focal_px must be a positive number of pixels, got {focal!r}")
    target = doc.get("target_mm", [0.0, 0.0, 0.0])
    if not (isinstance(target, list) and len(target) == 3 and all(isinstance(v, int | float) for v in target)):
        raise CalibrationError(f"{path}: target_mm must be three numbers (mm), got {target!r}")
    tx, ty, tz = (float(v) for v in target)
    return CameraLayout(str(doc.get("rig_id", "")), centres, None if focal is None else float(focal), (tx, ty, tz), str(path))


def write_layout(path: str | Path, layout: CameraLayout) -> Path:
    """Write ``layout`` as the TOML :func:`read_layout` reads (``rig_id``, ``focal_px``, one ``[[camera]]`` per image)."""
    lines = ["# hairbooth camera layout: surveyed camera centres, mm, world frame (+y up, origin at the head centre).",
             f"rig_id = {json.dumps(layout.rig_id)}"]
    if layout.focal_px is not None:
        lines.append(f"focal_px = {float(layout.focal_px):.3f}  # nominal lens focal length, pixels")
    tx, ty, tz = (float(v) for v in layout.target)
    lines.append(f"target_mm = [{tx:.3f}, {ty:.3f}, {tz:.3f}]  # the point the cameras look at")
    lines.append("")
    for name in sorted(layout.centres):
        x, y, z = (float(v) for v in layout.centres[name])
        lines += ["[[camera]]", f"image = {json.dumps(name)}", f"centre_mm = [{x:.3f}, {y:.3f}, {z:.3f}]", ""]
    path = Path(path)
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------------------- similarity
def umeyama(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ≈ s R src + t`` (Umeyama 1991) of ``(N, 3)`` point sets, N ≥ 3.

    Returns ``(s, R (3, 3), t (3,))`` float64 with ``det R = +1``.
    """
    a = np.asarray(src, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(dst, dtype=np.float64).reshape(-1, 3)
    if a.shape != b.shape or a.shape[0] < 3:
        raise CalibrationError(f"a similarity needs two equal sets of >= 3 points, got {a.shape} and {b.shape}")
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    ac, bc = a - ma, b - mb
    u, sv, vt = np.linalg.svd(bc.T @ ac / a.shape[0])
    d = np.ones(3)
    d[2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    r = u @ np.diag(d) @ vt
    var = float((ac**2).sum(axis=1).mean())
    if var < 1e-18:
        raise CalibrationError("the source points coincide: no similarity is defined")
    s = float((sv * d).sum() / var) if with_scale else 1.0
    return s, r, mb - s * r @ ma


def robust_similarity(src: np.ndarray, dst: np.ndarray, *, tolerance: float,
                      iterations: int = 10) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`umeyama` refitted without pairs whose residual exceeds ``tolerance`` (dst units).

    Starts from all pairs; each round drops those beyond ``max(tolerance, 3 × the median residual)`` …
    converging to the pairs within ``tolerance``. Returns ``(s, R, t, inlier (N,) bool)``.
    """
    a = np.asarray(src, dtype=np.float64)
    b = np.asarray(dst, dtype=np.float64)
    inlier = np.ones(a.shape[0], dtype=bool)
    s, r, t = umeyama(a, b)
    for _ in range(iterations):
        res = np.linalg.norm(a @ r.T * s + t - b, axis=1)
        limit = max(tolerance, 3.0 * float(np.median(res[inlier]))) if inlier.sum() > 3 else tolerance
        new = res <= limit
        if new.sum() < 3:
            break
        if np.array_equal(new, inlier) and limit <= tolerance:
            break
        inlier = new
        s, r, t = umeyama(a[inlier], b[inlier])
    res = np.linalg.norm(a @ r.T * s + t - b, axis=1)
    return s, r, t, res <= tolerance


def transform_model(model: ColmapModel, scale: float, rotation: np.ndarray, translation: np.ndarray) -> ColmapModel:
    """The model moved by ``x_new = scale · R x_old + t``: poses, camera units (× scale) and points; cameras kept."""
    r = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    images = {}
    for iid, im in model.images.items():
        r_new = im.rotation @ r.T
        images[iid] = Image(iid, rotmat_to_qvec(r_new), scale * im.tvec - r_new @ t, im.camera_id, im.name,
                            im.xys.copy(), im.point3D_ids.copy())
    points = {pid: Point3D(pid, scale * r @ p.xyz + t, p.rgb, p.error, p.image_ids, p.point2D_idxs)
              for pid, p in model.points3D.items()}
    return ColmapModel(dict(model.cameras), images, points)


def drop_images(model: ColmapModel, names: Sequence[str]) -> ColmapModel:
    """The model without the images ``names``: their observations leave the tracks; points seen twice or less go."""
    gone = {im.image_id for im in model.images.values() if im.name in set(names)}
    images = {iid: im for iid, im in model.images.items() if iid not in gone}
    points = {}
    for pid, p in model.points3D.items():
        keep = ~np.isin(p.image_ids, list(gone))
        if keep.sum() >= 2:
            points[pid] = Point3D(pid, p.xyz, p.rgb, p.error, p.image_ids[keep], p.point2D_idxs[keep])
    alive = set(points)
    for iid, im in images.items():
        ids = np.where(np.isin(im.point3D_ids, list(alive)), im.point3D_ids, -1)
        images[iid] = Image(iid, im.qvec, im.tvec, im.camera_id, im.name, im.xys, ids)
    cams = {cid: c for cid, c in model.cameras.items() if any(im.camera_id == cid for im in images.values())}
    return ColmapModel(cams, images, points)


# ---------------------------------------------------------------------------------------------- errors
def reprojection_errors(model: ColmapModel) -> dict[str, np.ndarray]:
    """Per image name: ``(M,)`` float64 pixel distances between each triangulated keypoint and its 3D point's projection."""
    xyz_by_id = {pid: p.xyz for pid, p in model.points3D.items()}
    ids_all = np.fromiter(xyz_by_id.keys(), dtype=np.int64, count=len(xyz_by_id))
    xyz_all = np.stack(list(xyz_by_id.values())) if xyz_by_id else np.zeros((0, 3))
    order = np.argsort(ids_all)
    ids_sorted, xyz_sorted = ids_all[order], xyz_all[order]
    out: dict[str, np.ndarray] = {}
    for im in model.images.values():
        obs = im.point3D_ids >= 0
        ids = im.point3D_ids[obs]
        if ids.size == 0 or ids_sorted.size == 0:
            out[im.name] = np.zeros(0)
            continue
        pos = np.clip(np.searchsorted(ids_sorted, ids), 0, ids_sorted.size - 1)
        known = ids_sorted[pos] == ids
        px, _ = model.project(im, xyz_sorted[pos[known]])
        out[im.name] = np.linalg.norm(px - im.xys[obs][known], axis=1)
    return out


# ---------------------------------------------------------------------------------------------- pairs
def neighbour_pairs(names: Sequence[str], layout: CameraLayout | None, *, max_angle_deg: float) -> list[tuple[str, str]]:
    """Image pairs to match: every pair, or with a layout those whose directions from its target are within the angle.

    A camera the layout does not place is paired with every other one (so it still has a chance to register).
    """
    names = list(names)
    pairs = []
    if layout is None:
        return [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))]
    centre = np.asarray(layout.target, dtype=np.float64)
    dirs = {}
    for n in names:
        if n in layout.centres:
            d = layout.centres[n] - centre
            dirs[n] = d / max(float(np.linalg.norm(d)), 1e-9)
    cos_max = np.cos(np.deg2rad(max_angle_deg))
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            a, b = dirs.get(names[i]), dirs.get(names[j])
            if a is None or b is None or float(a @ b) >= cos_max:
                pairs.append((names[i], names[j]))
    return pairs


# ---------------------------------------------------------------------------------------------- pycolmap
@contextlib.contextmanager
def _quiet_colmap() -> Iterator[None]:
    """Keep COLMAP's glog lines off the terminal unless our log is at DEBUG (progress comes by callback)."""
    import pycolmap

    old = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 0 if log.isEnabledFor(logging.DEBUG) else 2
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _camera_params(model: str, width: int, height: int, focal: float) -> str:
    """COLMAP's parameter string for an initial camera: focal, centred principal point, no distortion."""
    import pycolmap

    cam = pycolmap.Camera.create_from_model_name(1, model, focal, width, height)
    return ",".join(repr(float(v)) for v in cam.params)


def _chunks(seq: Sequence, n: int) -> Iterator[Sequence]:
    step = max(1, -(-len(seq) // n))
    for i in range(0, len(seq), step):
        yield seq[i : i + step]


def _extract(pycolmap: Any, db: Path, image_dir: Path, names: list[str], focal: float | None, cfg: CalibrationConfig,
             say: Progress) -> None:
    """SIFT features of every image, one COLMAP camera each; a chunk of images per call so that progress advances."""
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = cfg.camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = cfg.num_threads
    extraction.sift.max_num_features = cfg.max_features
    extraction.sift.first_octave = cfg.first_octave
    say("features", 0.0)
    # images of one size share the initial camera parameters (with a focal prior they depend on the size)
    by_size: dict[tuple[int, int], list[str]] = {}
    for n in names:
        wh = image_size(image_dir / n)
        if wh is None:
            raise CalibrationError(f"{image_dir / n} is not a readable PNG or JPEG")
        by_size.setdefault(wh, []).append(n)
    done = 0
    for (w, h), group in by_size.items():
        if focal is not None:
            reader.camera_params = _camera_params(cfg.camera_model, w, h, focal)
        for chunk in _chunks(group, max(1, round(12 * len(group) / len(names)))):
            pycolmap.extract_features(db, image_dir, image_names=list(chunk), camera_mode=pycolmap.CameraMode.PER_IMAGE,
                                      reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
            done += len(chunk)
            say("features", done / len(names))


def _match(pycolmap: Any, db: Path, work: Path, pairs: list[tuple[str, str]], cfg: CalibrationConfig, say: Progress) -> None:
    """Match and geometrically verify the image pairs; the list goes in a few files so that progress advances."""
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = cfg.num_threads
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = cfg.seed
    say("matching", 0.0)
    done = 0
    for k, chunk in enumerate(_chunks(pairs, 10)):
        pair_file = work / f"pairs{k}.txt"
        pair_file.write_text("".join(f"{a} {b}\n" for a, b in chunk), encoding="utf-8")
        pairing = pycolmap.ImportedPairingOptions()
        pairing.match_list_path = str(pair_file)
        pycolmap.match_image_pairs(db, matching_options=matching, pairing_options=pairing,
                                   verification_options=verification, device=pycolmap.Device.cpu)
        done += len(chunk)
        say("matching", done / len(pairs))


def _map(pycolmap: Any, db: Path, image_dir: Path, work: Path, n_images: int, cfg: CalibrationConfig, say: Progress) -> Any:
    """Incremental mapping (progress from pycolmap's registration callbacks); the largest model."""
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = cfg.num_threads
    options.random_seed = cfg.seed
    # While the model grows, distortion stays at its initial zero: refined from one new image's 2D-3D matches
    # (COLMAP ties that to the bundle adjustments' setting) it can run away with the image's pose. The last
    # global adjustment frees it with every view in.
    options.ba_refine_extra_params = False
    options.ba_refine_principal_point = False
    registered = [0]

    def on_images(k: int) -> Callable[[], None]:
        def callback() -> None:  # called by the mapper after each registration (the first pair: two images)
            registered[0] += k
            say("mapping", min(registered[0] / n_images, 1.0))

        return callback

    say("mapping", 0.0)
    (work / "sparse").mkdir()
    recs = pycolmap.incremental_mapping(db, image_dir, work / "sparse", options=options,
                                        initial_image_pair_callback=on_images(2), next_image_callback=on_images(1))
    say("mapping", 1.0)  # also when some images never register
    if not recs:
        raise CalibrationError(f"no images of {image_dir} could be registered (is there enough texture in view?)")
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    log.info("mapping: %d model(s) of %s images; keeping the largest (%d points, mean reprojection error %.3f px)",
             len(recs), "/".join(str(r.num_reg_images()) for r in recs.values()), rec.num_points3D(),
             rec.compute_mean_reprojection_error())
    if rec.num_reg_images() < cfg.min_registered:
        raise CalibrationError(f"only {rec.num_reg_images()} of {n_images} images registered "
                               f"(need {cfg.min_registered}); the target may lack texture or overlap")
    return rec


def _refine(pycolmap: Any, rec: Any, cfg: CalibrationConfig, say: Progress) -> None:
    """A last global bundle adjustment with distortion (and optionally principal points) free."""
    say("refinement", 0.0)
    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_focal_length = True
    ba.refine_extra_params = True
    ba.refine_principal_point = cfg.refine_principal_point
    ba.print_summary = False
    problem = pycolmap.BundleAdjustmentConfig()
    for iid in rec.reg_image_ids():
        problem.add_image(iid)
    problem.fix_gauge(pycolmap.BundleAdjustmentGauge.THREE_POINTS)  # the layout fixes the frame afterwards
    # the adjuster rather than pycolmap.bundle_adjustment, which logs to the terminal whatever glog's level
    pycolmap.create_default_bundle_adjuster(ba, problem, rec).solve()
    rec.update_point_3d_errors()
    say("refinement", 1.0)


def _metric_frame(model: ColmapModel, layout: CameraLayout | None, cfg: CalibrationConfig) -> tuple[ColmapModel, dict[str, Any]]:
    """The model moved onto the layout's camera centres (mm, world frame) and the fit's record."""
    if layout is None:
        log.warning("no camera layout: the calibration stays in COLMAP's arbitrary frame and units (not mm)")
        return model, {"method": "none", "scaled": False}
    common = [im for im in model.images.values() if im.name in layout.centres]
    if len(common) < 3:
        raise CalibrationError(f"the layout {layout.source} places only {len(common)} registered cameras; need 3")
    src = np.stack([im.centre for im in common])
    dst = np.stack([layout.centres[im.name] for im in common])
    s, r, t, inlier = robust_similarity(src, dst, tolerance=cfg.layout_tolerance_mm)
    res = np.linalg.norm(src @ r.T * s + t - dst, axis=1)
    if inlier.sum() < 3:
        raise CalibrationError(f"only {int(inlier.sum())} of the {len(common)} registered cameras agree with the layout "
                               f"{layout.source} within {cfg.layout_tolerance_mm} mm (residuals "
                               f"{', '.join(f'{x:.0f}' for x in sorted(res))} mm); is it this rig's layout, "
                               "and do the cameras overlap enough?")
    model = transform_model(model, s, r, t)
    rejected = [im.name for im, ok in zip(common, inlier, strict=True) if not ok]
    if rejected:
        log.warning("cameras registered more than %.0f mm off their surveyed place%s: %s", cfg.layout_tolerance_mm,
                    " (dropped)" if cfg.drop_rejected else "", ", ".join(rejected))
        if cfg.drop_rejected:
            model = drop_images(model, rejected)
    return model, {
        "method": "layout camera centres (robust Umeyama similarity)",
        "scaled": True,
        "layout": layout.source,
        "cameras_used": int(inlier.sum()),
        "scale_mm_per_sfm_unit": s,
        "residual_mm": {"rms": float(np.sqrt(np.mean(res[inlier] ** 2))), "max": float(res.max()),
                        "per_camera": {im.name: round(float(x), 3) for im, x in zip(common, res, strict=True)}},
        "rejected": rejected,
        "rejected_dropped": bool(rejected and cfg.drop_rejected),
    }


def calibrate(image_dir: str | Path, names: Sequence[str], *, layout: CameraLayout | None = None,
              config: CalibrationConfig = CalibrationConfig(),
              rig_id: str | None = None, progress: Progress = no_progress,
              work_dir: str | Path | None = None) -> CalibrationResult:
    """Calibrate the cameras that took ``names`` (files in ``image_dir``), one COLMAP camera per image.

    ``layout`` gives the metric world frame (see the module docstring); ``progress(stage, fraction)`` is
    called with stages ``features``, ``matching``, ``mapping``, ``refinement``, ``alignment``. COLMAP's
    database and raw models go to a temporary folder, or to ``work_dir`` (kept, for inspection). Raises
    :class:`CalibrationError` when fewer than ``config.min_registered`` images register.
    """
    import pycolmap

    image_dir = Path(image_dir)
    names = list(names)
    if len(names) < 2:
        raise CalibrationError(f"calibration needs at least 2 images, got {len(names)} in {image_dir}")
    missing = [n for n in names if not (image_dir / n).is_file()]
    if missing:
        raise CalibrationError(f"{len(missing)} image(s) missing in {image_dir}: {', '.join(missing[:5])}")
    cfg = config
    focal = cfg.focal_px if cfg.focal_px is not None else (layout.focal_px if layout is not None else None)
    pairs = neighbour_pairs(names, layout if cfg.pairing == "layout" else None, max_angle_deg=cfg.neighbour_angle_deg)
    timings: dict[str, float] = {}
    pycolmap.set_random_seed(cfg.seed)
    if work_dir is not None:
        Path(work_dir).mkdir(parents=True, exist_ok=False)
    keep = contextlib.nullcontext(str(work_dir)) if work_dir is not None else None
    with keep or tempfile.TemporaryDirectory(prefix="hairbooth-calib-") as tmp, _quiet_colmap():
        work = Path(tmp)
        db = work / "database.db"
        t0 = time.perf_counter()
        _extract(pycolmap, db, image_dir, names, focal, cfg, progress)
        t1 = time.perf_counter()
        _match(pycolmap, db, work, pairs, cfg, progress)
        t2 = time.perf_counter()
        rec = _map(pycolmap, db, image_dir, work, len(names), cfg, progress)
        t3 = time.perf_counter()
        _refine(pycolmap, rec, cfg, progress)
        t4 = time.perf_counter()
        rec.write_text(work)
        model = read_model(work, ext=".txt")
    timings.update(features_s=t1 - t0, matching_s=t2 - t1, mapping_s=t3 - t2, refinement_s=t4 - t3)

    t0 = time.perf_counter()
    progress("alignment", 0.0)
    unregistered = [n for n in names if n not in set(model.names())]
    model, frame = _metric_frame(model, layout, cfg)
    timings["alignment_s"] = time.perf_counter() - t0
    progress("alignment", 1.0)

    reg_names = sorted(model.names())
    errors = reprojection_errors(model)
    all_err = np.concatenate(list(errors.values())) if errors else np.zeros(0)
    per_camera = {n: float(e.mean()) if e.size else float("nan") for n, e in sorted(errors.items())}
    mean_px = float(all_err.mean()) if all_err.size else float("nan")
    rid = rig_id or (layout.rig_id if layout is not None and layout.rig_id else "rig")
    cid = calibration_id(model, rid)
    report: dict[str, Any] = {
        "format": _FORMAT,
        "version": 1,
        "calibration_id": cid,
        "rig_id": rid,
        "created": _dt.datetime.now(_dt.UTC).isoformat(),
        "camera_model": cfg.camera_model,
        "images": len(names),
        "registered": len(reg_names),
        "unregistered": unregistered,
        "points": len(model.points3D),
        "pairs_matched": len(pairs),
        "reprojection_error_px": {
            "mean": mean_px,
            "median": float(np.median(all_err)) if all_err.size else float("nan"),
            "per_camera": {n: {"mean_px": round(v, 4), "observations": int(errors[n].size)} for n, v in per_camera.items()},
        },
        "frame": frame,
        "config": asdict(cfg),
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    }
    log.info("calibration %s: %d/%d images registered, mean reprojection error %.3f px", cid, len(reg_names), len(names), mean_px)
    return CalibrationResult(model, cid, reg_names, unregistered, per_camera, mean_px, frame["scaled"], report)


# ---------------------------------------------------------------------------------------------- ids, files
def calibration_id(model: ColmapModel, rig_id: str) -> str:
    """``<rig_id>@<12 hex>``: the SHA-256 of the model's cameras and poses (the same model, the same id).

    The digest is taken over a fixed text form (:func:`_id_text`), not over the files a writer produces, so the
    id of a model does not change with the COLMAP writer's number formatting.
    """
    return f"{rig_id}@{hashlib.sha256(_id_text(model).encode('utf-8')).hexdigest()[:12]}"


def _id_text(model: ColmapModel) -> str:
    """COLMAP's ``cameras.txt`` then ``images.txt`` layout (no keypoints), numbers as shortest round-trip decimals."""
    def num(x: float) -> str:
        return repr(float(x))

    cams = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
            f"# Number of cameras: {len(model.cameras)}"]
    for cid in sorted(model.cameras):
        c = model.cameras[cid]
        cams.append(" ".join([str(cid), c.model, str(c.width), str(c.height), *(num(p) for p in c.params)]))
    ims = ["# Image list with two lines of data per image:", "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
           "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(model.images)}, mean observations per image: 0.0"]
    for iid in sorted(model.images):
        im = model.images[iid]
        ims += [" ".join([str(iid), *(num(q) for q in im.qvec), *(num(t) for t in im.tvec), str(im.camera_id), im.name]), ""]
    return "\n".join(cams) + "\n" + "\n".join(ims) + "\n"


def _shoot_images(shoot_dir: Path) -> tuple[Path, list[str], str | None, str | None]:
    """``(image folder, image names, rig id, shoot id)`` of a calibration shoot (manifest) or a plain ``images/`` folder."""
    image_dir = shoot_dir / "images"
    if not image_dir.is_dir():
        raise ShootError(shoot_dir, [f"{image_dir} is missing (a calibration shoot holds its photos in images/)"])
    mpath = shoot_dir / MANIFEST_NAME
    if mpath.is_file():
        problems: list[str] = []
        read = read_manifest(mpath, problems)
        if read is None or problems:
            raise ShootError(shoot_dir, problems)
        manifest = read[1]
        names = [c.name for c in manifest.ok_cameras]
        lost = [n for n in names if not (image_dir / n).is_file()]
        if lost:
            raise ShootError(shoot_dir, [f"image images/{n} is missing" for n in lost])
        return image_dir, names, manifest.rig_id, manifest.shoot_id
    names = sorted(p.name for p in image_dir.iterdir() if p.is_file() and p.suffix.lower() in _IMAGE_SUFFIXES)
    if not names:
        raise ShootError(shoot_dir, [f"no PNG or JPEG images in {image_dir}"])
    return image_dir, names, None, shoot_dir.name


def calibrate_shoot(shoot_dir: str | Path, out_dir: str | Path, *, layout: str | Path | None = None,
                    config: CalibrationConfig = CalibrationConfig(),
                    progress: Progress = no_progress) -> CalibrationResult:
    """Calibrate from a calibration shoot and write the model + ``calibration.json`` into ``out_dir``.

    ``shoot_dir`` holds ``images/`` and, usually, ``manifest.json`` (its ``ok`` cameras are used) and the
    layout ``layout.toml`` (:data:`LAYOUT_FILE`); ``layout`` overrides the latter. Without any layout the model
    is left unscaled.
    """
    shoot_dir = Path(shoot_dir)
    image_dir, names, rig_id, shoot_id = _shoot_images(shoot_dir)
    layout_path = Path(layout) if layout is not None else (shoot_dir / LAYOUT_FILE)
    cam_layout = read_layout(layout_path) if (layout is not None or layout_path.is_file()) else None
    if cam_layout is not None and rig_id and cam_layout.rig_id and cam_layout.rig_id != rig_id:
        raise CalibrationError(f"layout {layout_path} is for rig {cam_layout.rig_id!r}, the shoot is of rig {rig_id!r}")
    result = calibrate(image_dir, names, layout=cam_layout, config=config, rig_id=rig_id, progress=progress)
    result.report["source_shoot"] = {"dir": str(shoot_dir), "shoot_id": shoot_id}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_model(out, result.model, ext=".txt")
    (out / CALIBRATION_FILE).write_text(json.dumps(result.report, indent=2) + "\n", encoding="utf-8")
    return result


def load_calibration(calib_dir: str | Path) -> tuple[str, ColmapModel, dict[str, Any]]:
    """``(calibration id, model, record)`` of a calibration folder (text or binary model + ``calibration.json``).

    A folder without ``calibration.json`` (any COLMAP model) gets the id ``"<folder name>@<digest>"``.
    """
    d = Path(calib_dir)
    model = read_model(d)
    rec_path = d / CALIBRATION_FILE
    if rec_path.is_file():
        try:
            record = parse_bounded(json.loads, rec_path.read_text(encoding="utf-8"))
        except NestedTooDeep as exc:
            raise CalibrationError(f"{rec_path}: {exc}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"{rec_path}: not valid JSON: {exc}") from None
        if not isinstance(record, dict) or not isinstance(record.get("calibration_id"), str):
            raise CalibrationError(f"{rec_path}: no calibration_id")
        return record["calibration_id"], model, record
    return calibration_id(model, d.name), model, {}


def install_calibration(calib_dir: str | Path, dest_dir: str | Path) -> str:
    """Copy a rig calibration (model as text + ``calibration.json``) into a shoot's ``calibration/`` folder.

    Returns the calibration id, which the shoot's manifest must carry as ``calibration.ref``.
    """
    ref, model, _ = load_calibration(calib_dir)
    dest = Path(dest_dir)
    write_model(dest, model, ext=".txt")
    src_rec = Path(calib_dir) / CALIBRATION_FILE
    if src_rec.is_file():
        shutil.copyfile(src_rec, dest / CALIBRATION_FILE)
    else:
        (dest / CALIBRATION_FILE).write_text(json.dumps({"format": _FORMAT, "version": 1, "calibration_id": ref}) + "\n",
                                             encoding="utf-8")
    return ref
