"""The whole images → hairstyle pipeline, stage by stage and resumable (``hairbooth recon`` / ``hairbooth run``).

Stages (:data:`STAGES`), each reading the previous ones' files (paths under the dataset folder):

* ``segment`` — a hair mask per view (:func:`recon.segment.segment_hair`, with the clean plate when the shoot
  has one): ``recon/views/<stem>.mask.png``.
* ``orient`` — 2D orientation + confidence per view inside its mask (:func:`recon.orient2d.orientation_map`):
  ``recon/views/<stem>.orient.png`` and ``<stem>.orient.conf.png``.
* ``stereo`` — a hair depth map per view (:func:`recon.mvs.compute_depth_maps`): ``recon/views/<stem>.depth.npz``.
* ``cloud`` — fusion + 3D orientation (:func:`recon.mvs.hair_cloud`): ``recon/cloud.ply`` (x y z, orientation
  in nx ny nz, confidence) and the preview ``recon/cloud.png`` coloured by orientation.
* ``hairstyle`` — grow → fit → synthesis (:func:`hairfit.hairstyle.reconstruct_hairstyle`): ``hair/hair.hair``,
  ``hair/cover.hair``, the scalp it is rooted on ``hair/scalp.ply``, the fitted head ``hair/head.ply`` and its
  report ``hair/hairstyle.json``.
* ``export`` — each strand's captured colour (:func:`recon.colour.sample_strand_colours`: ``hair/colour.npy``,
  the summary in ``hair/colour.json``) and the hairstyle in every format, USD and Alembic as grooms bound to the
  scalp: ``hair/hair.usdc`` (or ``.usda``), ``hair/hair.abc``, ``hair/hair.ply``, ``hair/hair.data``, and
  ``hair/preview.png``.

``hairbooth recon`` runs the first four (:data:`RECON_STAGES`) and writes ``recon/report.json``;
``hairbooth run`` (and :func:`run_shoot`, the capture daemon's entry) all six and ``hair/report.json``.

**Resuming.** After a stage finishes it writes ``recon/stages/<stage>.json``: the SHA-256 of every input file
(photos, plates, calibration, earlier stages' outputs), the digest of the stage's own config, and the digest
of each output. A stage whose record matches its current inputs and config, and whose outputs are all there
unchanged, is skipped. So changing one stage's config reruns that stage, and the later stages rerun exactly
when its outputs change; ``force`` reruns the named stages regardless. (The record keys on data and config,
not on code: after changing the code of a stage, force it.)

Inputs are :func:`recon.dataset.load_dataset` folders: our shoots (``partial`` ones reconstruct from the
cameras that fired) or plain ``images/`` + COLMAP-model folders. Progress goes to
``progress(stage, fraction, message)`` (:class:`hairfit.progress.Progress`, what the capture queue takes).
The per-view thread pool runs each view in a copy of the caller's context, so the log records of its
threads carry the capture job's shoot id (:mod:`capture.logcontext`). Units: mm, world frame.

**On a Dask cluster** (``cluster``, :mod:`recon.cluster`) the same stages' work runs as tasks: one per view
for ``segment``, ``orient`` and ``stereo`` (each view's depth map computed alone, the same map), one for each
later stage; this process still checks and writes the records. Every output is written through a temporary
file and a rename, so a task rerun after its worker died replaces whole files.
"""

from __future__ import annotations

import contextvars
import datetime as _dt
import hashlib
import json
import logging
import os
import resource
import time
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hairfit.cloud import OrientedCloud, read_cloud, write_cloud
from hairfit.drawing import draw_views, write_png
from hairfit.formats import bind_groom, read_strands, write_groom, write_strands
from hairfit.hairstyle import HairstyleConfig, head_mesh, reconstruct_hairstyle
from hairfit.mesh import read_mesh, write_mesh
from hairfit.progress import Progress, no_progress
from hairfit.sketch import Projector, read_strokes, strokes_to_world
from recon.colour import ColourView, sample_strand_colours
from recon.dataset import Dataset, View, load_dataset, read_bgr
from recon.errors import ReconError
from recon.imagefile import imread
from recon.mvs import DepthMap, MVSConfig, StereoView, compute_depth_maps, hair_cloud, select_neighbours
from recon.mvs_files import cloud_preview, read_depth_map, write_depth_map
from recon.orient2d import OrientationMap, OrientConfig, load_orientation_map, orientation_map, save_orientation_map
from recon.parallel import one_cv2_thread_per_worker
from recon.segment import SegmentConfig, segment_hair
from recon.shoot import decode_orientation

if TYPE_CHECKING:
    from recon.cluster import Cluster

__all__ = [
    "RECON_STAGES",
    "STAGES",
    "PipelineConfig",
    "PipelineError",
    "run_pipeline",
    "run_recon",
    "run_shoot",
    "stage_config",
]

log = logging.getLogger(__name__)

STAGES = ("segment", "orient", "stereo", "cloud", "hairstyle", "export")
RECON_STAGES = STAGES[:4]
_RECORD_FORMAT = "hairbooth-stage-1"


class PipelineError(ReconError, ValueError):
    """The pipeline cannot run: an unknown stage, a bad option, a dataset without usable views."""


@dataclass(frozen=True)
class PipelineConfig:
    """Options of every stage. Each stage's record keys on its own part only (see :func:`stage_config`).

    Attributes:
        masks: ``"segment"`` (automatic segmentation) or ``"truth"`` (a synthetic shoot's ground-truth masks).
        orientations: ``"estimate"`` (filter bank) or ``"truth"`` (a synthetic shoot's ground truth, confidence 1).
        segment, orient, mvs, hairstyle: the stages' own configs (``mvs.fusion`` / ``mvs.orientation`` belong
            to the ``cloud`` stage). The paper's parameters sit in ``hairstyle``: ``hairstyle.fit.threshold``
            (``T_E``), ``hairstyle.fit.sigma`` (``σ``), ``hairstyle.fit.roots_per_strand``,
            ``hairstyle.fit.root_radius``, ``hairstyle.max_databases`` and ``hairstyle.synthesis.alpha``
            (``α``); the rest of ``hairstyle`` is grouped by what it decides (``thinning``,
            ``cover_passes``, ``synthesis.roots`` …).
        usd: ``".usdc"`` (binary crate) or ``".usda"`` (text) for the USD export.
        workers: threads for the per-view stages (0: one per CPU core).
        sketch: a stroke file of user-sketched strands (:mod:`hairfit.sketch`; 2D strokes name the shoot's
            views) for the hairstyle stage; its content's digest is part of that stage's config, so a new
            sketch redoes only the hairstyle and the export.
    """

    masks: str = "segment"
    orientations: str = "estimate"
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    orient: OrientConfig = field(default_factory=OrientConfig)
    mvs: MVSConfig = field(default_factory=MVSConfig)
    hairstyle: HairstyleConfig = field(default_factory=HairstyleConfig)
    usd: str = ".usdc"
    workers: int = 0
    sketch: str | None = None

    def __post_init__(self) -> None:
        if self.masks not in ("segment", "truth"):
            raise PipelineError(f"masks must be 'segment' or 'truth', got {self.masks!r}")
        if self.orientations not in ("estimate", "truth"):
            raise PipelineError(f"orientations must be 'estimate' or 'truth', got {self.orientations!r}")
        if self.usd not in (".usdc", ".usda"):
            raise PipelineError(f"usd must be '.usdc' or '.usda', got {self.usd!r}")
        if not isinstance(self.workers, int) or self.workers < 0:
            raise PipelineError(f"workers must be an integer >= 0, got {self.workers!r}")

    @property
    def threads(self) -> int:
        return self.workers or (os.cpu_count() or 1)


def stage_config(config: PipelineConfig, stage: str) -> dict[str, Any]:
    """The part of ``config`` that ``stage``'s outputs depend on (JSON-ready); its digest goes in the record."""
    if stage == "segment":
        return {"masks": config.masks, **({"segment": asdict(config.segment)} if config.masks == "segment" else {})}
    if stage == "orient":
        return {"orientations": config.orientations,
                **({"orient": asdict(config.orient)} if config.orientations == "estimate" else {})}
    if stage == "stereo":
        return {"mvs": {k: v for k, v in asdict(config.mvs).items() if k not in ("fusion", "orientation")}}
    if stage == "cloud":
        return {"fusion": asdict(config.mvs.fusion), "orientation": asdict(config.mvs.orientation)}
    if stage == "hairstyle":
        sketch = {"sketch": read_strokes(config.sketch).digest} if config.sketch else {}
        return {"hairstyle": asdict(config.hairstyle), **sketch}
    if stage == "export":
        return {"usd": config.usd}
    raise PipelineError(f"unknown stage {stage!r}; stages are {', '.join(STAGES)}")


# ---------------------------------------------------------------------------------------------- digests
def _digest_json(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode("utf-8")).hexdigest()


class _Digests:
    """SHA-256 of files, cached by (path, size, mtime) for one run (a stage's outputs are the next one's inputs)."""

    def __init__(self) -> None:
        self._cache: dict[Path, tuple[int, int, str]] = {}

    def file(self, path: Path) -> str:
        st = path.stat()
        hit = self._cache.get(path)
        if hit is not None and hit[0] == st.st_size and hit[1] == st.st_mtime_ns:
            return hit[2]
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            while chunk := fh.read(1 << 20):
                h.update(chunk)
        self._cache[path] = (st.st_size, st.st_mtime_ns, h.hexdigest())
        return h.hexdigest()

    def files(self, root: Path, paths: Sequence[Path]) -> dict[str, str]:
        """``{path relative to root: sha256}``; a missing input is recorded as such (and forces a rerun)."""
        out = {}
        for p in paths:
            key = p.relative_to(root).as_posix() if p.is_relative_to(root) else str(p)
            out[key] = self.file(p) if p.is_file() else "missing"
        return out


# ---------------------------------------------------------------------------------------------- context
@dataclass
class _Files:
    """Where a dataset's pipeline files go (small and picklable: what a cluster task gets)."""

    root: Path

    @property
    def recon_dir(self) -> Path:
        return self.root / "recon"

    @property
    def views_dir(self) -> Path:
        return self.recon_dir / "views"

    @property
    def hair_dir(self) -> Path:
        return self.root / "hair"

    def mask_path(self, v: View) -> Path:
        return self.views_dir / f"{v.stem}.mask.png"

    def orient_path(self, v: View) -> Path:
        return self.views_dir / f"{v.stem}.orient.png"

    def conf_path(self, v: View) -> Path:
        return self.views_dir / f"{v.stem}.orient.conf.png"

    def depth_path(self, v: View) -> Path:
        return self.views_dir / f"{v.stem}.depth.npz"


@dataclass
class _Run(_Files):
    """Everything a stage needs: the dataset, where files go, the config and the progress sink; ``cluster``:
    the Dask cluster the stages' work is submitted to (None: this process, :mod:`recon.cluster`)."""

    dataset: Dataset
    config: PipelineConfig
    progress: Progress
    digests: _Digests
    cluster: Cluster | None = None

    @property
    def files(self) -> _Files:
        return _Files(self.root)

    def calibration_files(self) -> list[Path]:
        d = self.dataset.calibration_dir
        return sorted(p for p in d.iterdir() if p.is_file() and p.name.split(".")[0] in ("cameras", "images"))

    def say(self, stage: str, fraction: float, message: str = "") -> None:
        """Progress from inside a stage: below 1 (the runner reports the end, with the stage's time)."""
        self.progress(stage, min(float(fraction), 0.99), message)

    def map_views(self, stage: str, fn: Callable[..., Any], *args: Any, span: tuple[float, float] = (0.0, 1.0),
                  here: bool = False) -> list[Any]:
        """``fn(files, config, *args, view)`` over every view, progress per view (the stage's fraction moves
        across ``span``: a stage that loads views first reports them as its start). On the cluster one task per
        view (``fn`` a module-level function writing its outputs atomically); else, or with ``here``, on the
        thread pool (cv2 held to one thread per worker, :mod:`recon.parallel`; each view in a copy of the
        caller's context)."""
        views = self.dataset.views
        say = self._view_done(stage, span)
        if self.cluster is not None and not here:
            return self.cluster.map(f"{stage}-{self.dataset.dataset_id}", fn, views, self.files, self.config, *args,
                                    done=lambda i, _: say(i), heartbeat=lambda d, n: self.heartbeat(stage, span, d, n))
        out: list[Any] = [None] * len(views)
        one = partial(fn, self.files, self.config, *args)
        workers = min(self.config.threads, len(views))
        with one_cv2_thread_per_worker(workers):
            pool = ThreadPoolExecutor(max_workers=workers)
            try:
                futures = {pool.submit(contextvars.copy_context().run, one, v): i for i, v in enumerate(views)}
                for fut in futures:
                    out[futures[fut]] = fut.result()
                    say(futures[fut])
            except BaseException:
                # a failed view or a cancelled job (raised by the progress report): the views not started yet
                # are dropped rather than computed for nothing; those running finish
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
        return out

    def _view_done(self, stage: str, span: tuple[float, float]) -> Callable[[int], None]:
        views = self.dataset.views
        count = [0]

        def say(i: int) -> None:
            count[0] += 1
            self.say(stage, span[0] + (span[1] - span[0]) * count[0] / len(views), views[i].name)

        return say

    def heartbeat(self, stage: str, span: tuple[float, float], done: int, total: int) -> None:
        """While the cluster works: the stage's progress again (a cancelled job raises from it)."""
        self.say(stage, span[0] + (span[1] - span[0]) * done / max(total, 1),
                 f"{done}/{total} on the cluster" if total > 1 else "on the cluster")


def _temp_beside(path: Path) -> Path:
    """A unique temporary name in ``path``'s folder with the same suffixes (cv2 and numpy pick the format by it)."""
    return path.with_name(f".tmp-{uuid.uuid4().hex[:12]}.{path.name}")


def _imwrite(path: Path, image: np.ndarray) -> None:
    """Write an image through a temporary file and a rename: a reader (or a task rerun elsewhere) never sees
    half a file."""
    import cv2

    tmp = _temp_beside(path)
    try:
        if not cv2.imwrite(str(tmp), image):
            raise OSError(5, "cannot write image", str(path))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _read_mask(path: Path) -> np.ndarray:
    import cv2

    m = imread(path, cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise FileNotFoundError(2, "cannot read mask", str(path))
    return m > 127


# ---------------------------------------------------------------------------------------------- stages
@dataclass(frozen=True)
class _Stage:
    name: str
    inputs: Callable[[_Run], list[Path]]
    outputs: Callable[[_Run], list[Path]]
    run: Callable[[_Run], dict[str, Any]]
    per_view: bool = False
    """On a cluster: a task per view (the stage's ``run`` submits them); else the whole ``run`` is one task."""


def _segment_inputs(r: _Run) -> list[Path]:
    out = []
    for v in r.dataset.views:
        if r.config.masks == "truth":
            out.append(_truth(v, "mask"))
        else:
            out.append(v.image_path)
            if v.plate_path is not None:
                out.append(v.plate_path)
    return out


def _truth(v: View, what: str) -> Path:
    p = v.truth_mask_path if what == "mask" else v.truth_orientation_path
    if p is None:
        raise PipelineError(f"view {v.name} has no ground-truth {what} (use automatic {what}s for this dataset)")
    return p


def _segment_view(f: _Files, cfg: PipelineConfig, v: View) -> int:
    """One view's hair mask (written); its hair pixels."""
    if cfg.masks == "truth":
        mask = _read_mask(_truth(v, "mask"))
    else:
        plate = read_bgr(v.plate_path, size=v.size) if v.plate_path is not None else None
        mask = segment_hair(read_bgr(v.image_path, size=v.size), plate=plate, config=cfg.segment)
    _imwrite(f.mask_path(v), np.where(mask, 255, 0).astype(np.uint8))
    return int(mask.sum())


def _run_segment(r: _Run) -> dict[str, Any]:
    pixels = r.map_views("segment", _segment_view)
    return {"hair_pixels": dict(zip([v.name for v in r.dataset.views], pixels, strict=True)),
            "views_without_hair": [v.name for v, n in zip(r.dataset.views, pixels, strict=True) if n == 0]}


def _orient_inputs(r: _Run) -> list[Path]:
    if r.config.orientations == "truth":
        return [_truth(v, "orientation") for v in r.dataset.views] + [r.mask_path(v) for v in r.dataset.views]
    return [p for v in r.dataset.views for p in (v.image_path, r.mask_path(v))]


def _orient_view(f: _Files, cfg: PipelineConfig, v: View) -> float:
    """One view's orientation map and confidence (written, each through a temporary file); its mean confidence."""
    import cv2

    mask = _read_mask(f.mask_path(v))
    if cfg.orientations == "truth":
        raw = imread(_truth(v, "orientation"), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise FileNotFoundError(2, "cannot read orientation map", str(_truth(v, "orientation")))
        angle, valid = decode_orientation(raw)
        valid &= mask
        omap = OrientationMap(np.where(valid, angle, 0).astype(np.float32), valid.astype(np.float32))
    else:
        omap = orientation_map(read_bgr(v.image_path, size=v.size), mask=mask, config=cfg.orient)
    tmp = _temp_beside(f.orient_path(v))
    written = save_orientation_map(tmp, omap)
    try:
        os.replace(written[1], f.conf_path(v))
        os.replace(written[0], f.orient_path(v))
    finally:
        for p in written:
            p.unlink(missing_ok=True)
    conf = omap.confidence[mask]
    return float(conf.mean()) if conf.size else 0.0


def _run_orient(r: _Run) -> dict[str, Any]:
    means = r.map_views("orient", _orient_view)
    return {"mean_confidence": round(float(np.mean(means)), 4) if means else 0.0}


def _stereo_inputs(r: _Run) -> list[Path]:
    per_view = [p for v in r.dataset.views for p in (v.image_path, r.mask_path(v), r.orient_path(v), r.conf_path(v))]
    return per_view + r.calibration_files()


#: Share of the stereo and cloud stages' progress given to loading their views.
_LOAD_SHARE = 0.05


def _stereo_view(f: _Files, cfg: PipelineConfig, v: View) -> StereoView:
    """One view as stereo and fusion take it (photo in grey, mask, orientation map)."""
    import cv2

    grey = cv2.cvtColor(read_bgr(v.image_path, size=v.size), cv2.COLOR_BGR2GRAY).astype(np.float32) * np.float32(1 / 255)
    omap = load_orientation_map(f.orient_path(v))
    return StereoView(v.name, v.camera, v.image, grey, _read_mask(f.mask_path(v)), omap.angle, omap.confidence)


def _stereo_views(r: _Run, stage: str) -> list[StereoView]:
    r.say(stage, 0.0, "loading views")
    return r.map_views(stage, _stereo_view, span=(0.0, _LOAD_SHARE), here=True)


def _depth_view(f: _Files, cfg: PipelineConfig, views: Sequence[View], v: View) -> int:
    """One view's depth map (a cluster task), the map a run over all views makes; written through a temporary
    file; its pixels with depth.

    The scene centre, the neighbours and the hull need only every view's pose and mask: the photos and
    orientation maps are read for this view and its source views only (the others' stay zeros, unused).
    """
    light = []
    for w in views:
        blank = np.zeros((w.camera.height, w.camera.width), np.float32)
        light.append(StereoView(w.name, w.camera, w.image, blank, _read_mask(f.mask_path(w)), blank, blank))
    m = cfg.mvs
    i = next(k for k, w in enumerate(views) if w.name == v.name)
    sources = select_neighbours(light, count=m.neighbours, min_angle_deg=m.min_angle_deg, max_angle_deg=m.max_angle_deg)[i]
    loaded = [_stereo_view(f, cfg, w) if k == i or k in sources else light[k] for k, w in enumerate(views)]
    d = compute_depth_maps(loaded, config=m, only=(v.name,))[v.name]
    _write_atomically(f.depth_path(v), partial(_write_depth, d))
    return int(d.valid.sum())


def _write_depth(d: DepthMap, path: Path) -> None:
    write_depth_map(path, d)


def _write_atomically(path: Path, write: Callable[[Path], object]) -> None:
    tmp = _temp_beside(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _run_stereo(r: _Run) -> dict[str, Any]:
    if r.cluster is not None:  # one task per view
        pixels = r.map_views("stereo", _depth_view, r.dataset.views)
        return {"depth_pixels": dict(zip([v.name for v in r.dataset.views], pixels, strict=True))}
    views = _stereo_views(r, "stereo")

    def say(stage: str, fraction: float, message: str = "", /) -> None:  # after the views are loaded
        r.say("stereo", _LOAD_SHARE + (1 - _LOAD_SHARE) * fraction, stage)

    depths = compute_depth_maps(views, config=r.config.mvs, progress=say)
    valid = {}
    for v in r.dataset.views:
        d = depths[v.name]
        _write_atomically(r.depth_path(v), partial(_write_depth, d))
        valid[v.name] = int(d.valid.sum())
    return {"depth_pixels": valid}


def _cloud_inputs(r: _Run) -> list[Path]:
    return _stereo_inputs(r) + [r.depth_path(v) for v in r.dataset.views]


def _run_cloud(r: _Run) -> dict[str, Any]:
    views = _stereo_views(r, "cloud")
    depths = {v.name: read_depth_map(r.depth_path(v)) for v in r.dataset.views}

    def say(stage: str, fraction: float, message: str = "", /) -> None:  # fusion the first half, 3D orientation the second
        r.say("cloud", 0.5 if stage == "fusion" else 0.5 + 0.5 * fraction, stage)

    cloud = hair_cloud(views, config=r.config.mvs, depths=depths, progress=say)
    if len(cloud) == 0:
        raise PipelineError("the hair cloud is empty: no depth survived fusion (check the masks and the calibration)")
    _write_atomically(r.recon_dir / "cloud.ply", lambda p: write_cloud(p, cloud))
    _imwrite(r.recon_dir / "cloud.png", cloud_preview(cloud, views))
    return {"points": len(cloud), "mean_confidence": round(float(cloud.confidence.mean()), 4)
            if cloud.confidence is not None else None}


def _projector(v: View) -> Projector:
    """World points → (pixels, depth) in view ``v`` (what a 2D stroke on it is lifted with)."""
    def project(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return v.image.project(v.camera, points)
    return project


def _run_hairstyle(r: _Run) -> dict[str, Any]:
    cloud: OrientedCloud = read_cloud(r.recon_dir / "cloud.ply")
    order = ("head", "cover", "examples", "selection", "fitting", "synthesis", "done")

    def say(stage: str, frac: float, message: str = "", /) -> None:  # reconstruct_hairstyle's own stages, in order
        i = order.index(stage) if stage in order else 0
        r.say("hairstyle", (i + min(max(frac, 0.0), 1.0)) / (len(order) - 1), stage)

    strokes, mirror = None, False
    if r.config.sketch:
        sketch = read_strokes(r.config.sketch)
        views: dict[str, Projector] = {}
        for v in r.dataset.views:  # by view name and by image name
            views[v.name] = views[v.image.name] = _projector(v)
        strokes = strokes_to_world(sketch, views=views, cloud_points=cloud.points, config=r.config.hairstyle.sketch,
                                   source=str(r.config.sketch))
        mirror = sketch.mirror
    result = reconstruct_hairstyle(cloud, config=r.config.hairstyle, strokes=strokes, mirror_strokes=mirror, progress=say)
    r.hair_dir.mkdir(parents=True, exist_ok=True)
    _write_atomically(r.hair_dir / "hair.hair", lambda p: write_strands(p, result.strands))
    _write_atomically(r.hair_dir / "cover.hair", lambda p: write_strands(p, result.cover))
    _write_atomically(r.hair_dir / "scalp.ply", lambda p: write_mesh(p, result.head.scalp))
    _write_atomically(r.hair_dir / "head.ply", lambda p: write_mesh(p, head_mesh(result.head)))
    _write_atomically(r.hair_dir / "hairstyle.json",
                      lambda p: p.write_text(json.dumps(result.report, indent=2) + "\n", encoding="utf-8"))
    return {"strands": result.strands.n_strands, "cover_strands": result.cover.n_strands, "clusters": len(result.clusters),
            "timings_s": result.report.get("timings_s", {})}


_HAIRSTYLE_OUTPUTS = ("hair.hair", "cover.hair", "scalp.ply", "head.ply", "hairstyle.json")


def _export_inputs(r: _Run) -> list[Path]:
    views = [p for v in r.dataset.views for p in (v.image_path, r.mask_path(v), r.depth_path(v))]
    return [r.hair_dir / n for n in ("hair.hair", "cover.hair", "scalp.ply")] + views


def _export_outputs(r: _Run) -> list[Path]:
    return ([r.hair_dir / f"hair{ext}" for ext in (r.config.usd, ".abc", ".ply", ".data")]
            + [r.hair_dir / n for n in ("colour.npy", "colour.json", "preview.png")])


def _colour_view(f: _Files, cfg: PipelineConfig, v: View) -> ColourView:
    """One view's photo, hair mask and depth map for the colour sampling (None where the stage left none)."""
    depth = read_depth_map(f.depth_path(v)) if f.depth_path(v).is_file() else None
    mask = _read_mask(f.mask_path(v)) if f.mask_path(v).is_file() else None
    return ColourView(v.name, v.camera, v.image, read_bgr(v.image_path, size=v.size), mask, depth)


def _colour_views(r: _Run) -> list[ColourView]:
    # loaded where the export runs (the photos are the bulk a cluster must not ship through its scheduler)
    return r.map_views("export", _colour_view, span=(0.0, 0.3), here=True)


def _run_export(r: _Run) -> dict[str, Any]:
    hair = read_strands(r.hair_dir / "hair.hair")
    cover = read_strands(r.hair_dir / "cover.hair")
    scalp = read_mesh(r.hair_dir / "scalp.ply")
    colours = sample_strand_colours(hair, _colour_views(r))
    _write_atomically(r.hair_dir / "colour.npy", lambda p: np.save(p, colours.rgb))
    _write_atomically(r.hair_dir / "colour.json",
                      lambda p: p.write_text(json.dumps(colours.report, indent=2) + "\n", encoding="utf-8"))
    groom = bind_groom(hair, scalp, strand_color=colours.rgb)
    paths = _export_outputs(r)
    strand_files = paths[:4]
    for i, path in enumerate(strand_files):
        _write_atomically(path, lambda p: write_groom(p, groom))
        r.say("export", 0.3 + 0.6 * (i + 1) / len(strand_files), path.name)
    top = draw_views([(cover, (90, 60, 30))], title=f"cover strands ({cover.n_strands})")
    bottom = draw_views([(hair, (30, 50, 90))], title=f"hairstyle ({hair.n_strands} strands)")
    _write_atomically(paths[-1], lambda p: write_png(p, np.concatenate([top, bottom], axis=0)))
    return {"files": [p.name for p in paths], "hair_colour": colours.report,
            "guides": 0 if groom.guides is None else len(groom.guides)}


_STAGE_TABLE: dict[str, _Stage] = {
    "segment": _Stage("segment", _segment_inputs, lambda r: [r.mask_path(v) for v in r.dataset.views], _run_segment,
                       per_view=True),
    "orient": _Stage("orient", _orient_inputs, lambda r: [p for v in r.dataset.views for p in (r.orient_path(v), r.conf_path(v))],
                     _run_orient, per_view=True),
    "stereo": _Stage("stereo", _stereo_inputs, lambda r: [r.depth_path(v) for v in r.dataset.views], _run_stereo,
                      per_view=True),
    "cloud": _Stage("cloud", _cloud_inputs, lambda r: [r.recon_dir / "cloud.ply", r.recon_dir / "cloud.png"], _run_cloud),
    "hairstyle": _Stage("hairstyle", lambda r: [r.recon_dir / "cloud.ply"],
                        lambda r: [r.hair_dir / n for n in _HAIRSTYLE_OUTPUTS], _run_hairstyle),
    "export": _Stage("export", _export_inputs, _export_outputs, _run_export),
}


# ---------------------------------------------------------------------------------------------- the runner
def _record_path(r: _Run, stage: str) -> Path:
    return r.recon_dir / "stages" / f"{stage}.json"


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _up_to_date(r: _Run, stage: _Stage, inputs: dict[str, str], config_digest: str) -> dict[str, Any] | None:
    """The stage's record if it is still valid (same inputs, config, intact outputs), else None."""
    path = _record_path(r, stage.name)
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):  # damaged: the stage runs again
        return None
    if not isinstance(rec, dict) or rec.get("format") != _RECORD_FORMAT:
        return None
    if rec.get("inputs") != inputs or rec.get("config_digest") != config_digest:
        return None
    outs = stage.outputs(r)
    if rec.get("outputs") != r.digests.files(r.root, outs):
        return None
    return rec


def _run_stage(r: _Run, stage: _Stage, *, force: bool) -> dict[str, Any]:
    cfg_part = stage_config(r.config, stage.name)
    cfg_digest = _digest_json(cfg_part)
    inputs = r.digests.files(r.root, stage.inputs(r))
    lost = sorted(k for k, v in inputs.items() if v == "missing")
    rec = None if force else _up_to_date(r, stage, inputs, cfg_digest)
    if rec is not None:
        r.progress(stage.name, 1.0, "up to date")
        log.info("stage %s of %s is up to date", stage.name, r.dataset.dataset_id)
        return {"status": "skipped", "seconds": 0.0, "ran_seconds": rec.get("seconds"), "info": rec.get("info", {})}
    if lost:
        raise PipelineError(f"stage {stage.name} lacks {len(lost)} input file(s), e.g. {lost[0]} (run the earlier stages)")
    record_path = _record_path(r, stage.name)
    record_path.parent.mkdir(parents=True, exist_ok=True)
    record_path.unlink(missing_ok=True)  # a crash mid-stage must not leave a valid-looking record
    r.views_dir.mkdir(parents=True, exist_ok=True)
    r.progress(stage.name, 0.0, "forced" if force else "")
    t0 = time.perf_counter()
    if r.cluster is None or stage.per_view:
        info = stage.run(r)
    else:  # one task; its files appear in the shoot folder, the driver records them
        info = r.cluster.call(f"{stage.name}-{r.dataset.dataset_id}", _stage_task, r.root, r.config, stage.name,
                              heartbeat=lambda d, n: r.heartbeat(stage.name, (0.0, 0.0), d, n))
    seconds = time.perf_counter() - t0
    rec = {
        "format": _RECORD_FORMAT,
        "stage": stage.name,
        "dataset": r.dataset.dataset_id,
        "finished": _dt.datetime.now(_dt.UTC).isoformat(),
        "seconds": round(seconds, 3),
        "config": cfg_part,
        "config_digest": cfg_digest,
        "inputs": inputs,
        "outputs": r.digests.files(r.root, stage.outputs(r)),
        "info": info,
    }
    tmp = record_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rec, indent=1, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, record_path)
    r.progress(stage.name, 1.0, f"done in {seconds:.1f} s")
    log.info("stage %s of %s done in %.1f s", stage.name, r.dataset.dataset_id, seconds)
    return {"status": "forced" if force else "ran", "seconds": round(seconds, 3), "info": info}


def _stage_task(root: Path, config: PipelineConfig, stage: str) -> dict[str, Any]:
    """A whole-shoot stage as a cluster task: the stage's work on the worker (its record is the driver's)."""
    dataset = load_dataset(root)
    return _STAGE_TABLE[stage].run(_Run(dataset.root, dataset, config, no_progress, _Digests()))


def run_pipeline(directory: str | Path, *, stages: Sequence[str] = STAGES,
                 config: PipelineConfig = PipelineConfig(),
                 force: Sequence[str] = (), progress: Progress = no_progress,
                 cluster: Cluster | None = None) -> dict[str, Any]:
    """Run ``stages`` (in pipeline order) on a dataset folder; returns the report (also written as JSON).

    ``cluster``: submit the stages' work to this Dask cluster (:mod:`recon.cluster`; per-view tasks for
    segment, orient and stereo, one task per later stage) instead of running it in this process; the folder
    must be at the same path on every worker. The records, the report and the results are the same.

    The report: dataset id and kind, views used and left out, per stage ``status`` (``ran``, ``skipped``,
    ``forced``), ``seconds``, ``peak_rss_mb`` (the process's peak so far) and the stage's own figures, the total
    time and the output paths. It is written to ``hair/report.json`` when the hairstyle stages ran, else
    ``recon/report.json``.
    """
    bad = [s for s in (*stages, *force) if s not in STAGES]
    if bad:
        raise PipelineError(f"unknown stage {bad[0]!r}; stages are {', '.join(STAGES)}")
    wanted = [s for s in STAGES if s in stages]
    t_start = time.perf_counter()
    dataset = load_dataset(directory)
    if not dataset.views:
        raise PipelineError(f"{dataset.root}: no camera delivered an image; nothing to reconstruct")
    run = _Run(dataset.root, dataset, config, progress, _Digests(), cluster)
    report: dict[str, Any] = {
        "dataset": dataset.dataset_id,
        "cluster": None if cluster is None else cluster.address,
        "kind": dataset.kind,
        "root": str(dataset.root),
        "views": len(dataset.views),
        "left_out": dataset.missing,
        "stages": {},
    }
    for name in wanted:
        entry = _run_stage(run, _STAGE_TABLE[name], force=name in force)
        entry["peak_rss_mb"] = round(_peak_rss_mb(), 1)
        report["stages"][name] = entry
    report["total_s"] = round(time.perf_counter() - t_start, 3)
    outputs: dict[str, Any] = {"cloud": str(run.recon_dir / "cloud.ply"), "cloud_preview": str(run.recon_dir / "cloud.png"),
                               "views": str(run.views_dir)}
    if "hairstyle" in wanted or "export" in wanted:
        outputs.update({"hair": str(run.hair_dir / "hair.hair"), "exports": [str(p) for p in _export_outputs(run)]})
        out_dir = run.hair_dir
    else:
        out_dir = run.recon_dir
    report["outputs"] = outputs
    if (run.hair_dir / "hair.hair").is_file() and ("hairstyle" in wanted or "export" in wanted):
        report["quality"] = _quality(run)
    out_dir.mkdir(parents=True, exist_ok=True)
    report["report"] = str(out_dir / "report.json")
    (out_dir / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n", encoding="utf-8")
    return report


def _quality(run: _Run) -> dict[str, Any]:
    """The self-grade of the hairstyle (:mod:`recon.quality`, per view and in total); never fails the run."""
    from recon.quality import grade_dataset

    t0 = time.perf_counter()
    try:
        q = grade_dataset(run.root)
    except (ReconError, OSError, ValueError) as exc:
        log.warning("%s: the hairstyle could not be graded: %s", run.root, exc)
        return {"total": None, "band": None, "error": str(exc)}
    q["seconds"] = round(time.perf_counter() - t0, 3)
    return q


def run_recon(directory: str | Path, *, config: PipelineConfig = PipelineConfig(),
              force: Sequence[str] = (), progress: Progress = no_progress, cluster: Cluster | None = None) -> dict[str, Any]:
    """Images → oriented hair cloud (:data:`RECON_STAGES`); see :func:`run_pipeline`."""
    return run_pipeline(directory, stages=RECON_STAGES, config=config, force=force, progress=progress, cluster=cluster)


#: The sketch a technician accepted for a shoot (the console's sketch tool, :mod:`ui.web.sketch`), which the
#: daemon's runs of the shoot keep using.
ACCEPTED_SKETCH = Path("sketch") / "accepted.strokes.json"


def run_shoot(shoot_dir: str | Path, progress: Progress = no_progress, *, force: Sequence[str] = (),
              cluster: Cluster | None = None) -> dict[str, Any]:
    """The capture daemon's entry (a :class:`capture.pipeline.Pipeline`): the whole pipeline on a stored shoot
    with the default config, and the shoot's accepted sketch (:data:`ACCEPTED_SKETCH`) where it has one;
    returns the report. ``force`` names stages to redo even if up to date; ``cluster`` as in
    :func:`run_pipeline`."""
    sketch = Path(shoot_dir) / ACCEPTED_SKETCH
    config = PipelineConfig(sketch=str(sketch) if sketch.is_file() else None)
    return run_pipeline(shoot_dir, stages=STAGES, config=config, force=tuple(force), progress=progress,
                        cluster=cluster)

