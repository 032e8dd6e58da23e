"""The console's sketch tool (paper §7): strokes drawn over a shoot's reference photos, lifted onto its cloud,
a re-fit with them as user examples, and the technician's accept, which alone replaces the shoot's hairstyle.

Files, all in the shoot folder (the photos, the manifest and the calibration are never touched):

* ``sketch/strokes.json`` — the saved stroke file (:mod:`hairfit.sketch`; 2D strokes on the shoot's views by
  image name);
* ``sketch/candidate/hair.hair`` and ``report.json`` — the last re-fit's result, shown beside the current one;
* on accept the candidate becomes ``hair/hair.hair`` (and every hairstyle export already in ``hair/`` is
  rewritten from it), the result it replaced is kept as ``sketch/previous/hair.hair``, and
  ``sketch/accepted.json`` records the sketch's digest and when; the accepted strokes are kept as
  ``sketch/accepted.strokes.json``, which the daemon's later runs of the shoot use
  (:func:`recon.pipeline.run_shoot`), so a re-run keeps the sketch.

Console role only (``summary`` to look, ``pipeline`` to save, re-fit and accept):

=========================================  ======================================================================
``GET  /web/shots/{id}/sketch``            reference views ``[{name, url, width, height}]``, the saved strokes
                                           and their 3D lift, the re-fit job, the candidate, the accepted digest
``POST /web/shots/{id}/sketch``            a stroke file -> saved and lifted (``{"lifted": [[[x, y, z]…]…]}``);
                                           422 with one line where a stroke is unusable
``POST /web/shots/{id}/sketch/refit``      -> 202 the re-fit job (409 while one runs)
``POST /web/shots/{id}/sketch/accept``     the candidate replaces the result (409 without a finished one)
=========================================  ======================================================================
"""

import datetime as _dt
import json
import logging
import shutil
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from fastapi import Depends, FastAPI, Request
from fastapi.responses import JSONResponse

from capture.api import Auth, Principal, json_body
from capture.store import atomic_write_json
from hairfit.errors import HairfitError
from hairfit.sketch import SketchError, parse_strokes, read_strokes, strokes_to_world
from ui.web.control import ShootResults, file_url
from ui.web.errors import BadRequest, Busy, NotReady
from ui.web.results import EXPORT_FORMATS

__all__ = ["SketchJobs", "install_sketch_routes", "lift_for_shoot", "reference_views", "refit_shoot"]

log = logging.getLogger(__name__)

SKETCH_DIR = "sketch"
#: Reference views offered to draw on: the cameras looking most nearly along these world directions
#: (toward the face, from behind, from either side), each once.
VIEW_DIRECTIONS = ((0.0, 0.0, -1.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0))

Progress = Callable[[str, float], None]
Refit = Callable[[Path, Path, Path, Progress], dict[str, Any]]


def reference_views(shoot_dir: Path, manifest: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    """The photos to sketch on: per :data:`VIEW_DIRECTIONS`, the delivered camera whose optical axis is nearest
    it (``{name, file, width, height}``, the image name being the view a 2D stroke names)."""
    from recon.calibrate import load_calibration

    files = {Path(str(c.get("file"))).name: str(c.get("file")) for c in (manifest or {}).get("cameras") or []
             if isinstance(c, dict) and c.get("status") == "ok" and c.get("file")}
    try:
        _, model, _ = load_calibration(shoot_dir / "calibration")
    except (OSError, ValueError) as exc:
        raise NotReady(f"the shoot has no usable calibration to lift strokes with ({exc})") from None
    images = [im for im in model.images.values() if im.name in files]
    if len(images) < 2:
        raise NotReady("the shoot has fewer than two calibrated photos to sketch on")
    axes = np.array([im.rotation[2] for im in images])  # optical axes in the world
    out: list[dict[str, Any]] = []
    for d in VIEW_DIRECTIONS:
        order = np.argsort(-(axes @ np.asarray(d)))
        im = next((images[int(i)] for i in order if images[int(i)].name not in {v["name"] for v in out}), None)
        if im is not None:
            cam = model.camera_of(im)
            out.append({"name": im.name, "file": files[im.name], "width": cam.width, "height": cam.height})
    return out


def _projectors(shoot_dir: Path) -> dict[str, Any]:
    from recon.calibrate import load_calibration

    _, model, _ = load_calibration(shoot_dir / "calibration")

    def one(name: str) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
        return lambda pts: model.project(name, pts)

    return {name: one(name) for name in model.names()}


def lift_for_shoot(shoot_dir: Path, data: object) -> tuple[Any, list[np.ndarray]]:
    """``(stroke file, world polylines)`` of the stroke-file JSON ``data`` drawn on the shoot's views, lifted onto
    its cloud (``recon/cloud.ply``)."""
    from hairfit.cloud import read_cloud

    strokes = parse_strokes(data, source="the sketch")
    cloud = shoot_dir / "recon" / "cloud.ply"
    if not cloud.is_file():
        raise NotReady("the shoot has no hair cloud yet (run its pipeline first)")
    points = read_cloud(cloud).points
    return strokes, strokes_to_world(strokes, views=_projectors(shoot_dir), cloud_points=points, source="the sketch")


def refit_shoot(shoot_dir: Path, strokes_path: Path, out_dir: Path, progress: Progress) -> dict[str, Any]:
    """The hairstyle of the shoot's cloud re-fitted with the saved strokes (the pipeline's hairstyle config),
    written to ``out_dir/hair.hair`` with its report; returns the report."""
    from hairfit.cloud import read_cloud
    from hairfit.formats import write_strands
    from hairfit.hairstyle import reconstruct_hairstyle
    from recon.pipeline import PipelineConfig

    strokes = read_strokes(strokes_path)
    cloud = read_cloud(shoot_dir / "recon" / "cloud.ply")
    cfg = PipelineConfig().hairstyle
    lines = strokes_to_world(strokes, views=_projectors(shoot_dir), cloud_points=cloud.points, config=cfg.sketch,
                             source=str(strokes_path))
    result = reconstruct_hairstyle(cloud, config=cfg, strokes=lines, mirror_strokes=strokes.mirror,
                                   progress=lambda stage, frac, *_: progress(stage, frac))
    out_dir.mkdir(parents=True, exist_ok=True)
    write_strands(out_dir / "hair.hair", result.strands)
    report = {**result.report, "sketch": {**result.report.get("sketch", {}), "digest": strokes.digest}}
    (out_dir / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return report


class SketchJobs:
    """One re-fit at a time per shoot, each in its own thread (``refit`` does the work; tests give a quick one)."""

    def __init__(self, refit: Refit | None = None) -> None:
        self.refit = refit or refit_shoot
        self._jobs: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()

    def status(self, shot_id: str) -> dict[str, Any] | None:
        with self._lock:
            job = self._jobs.get(shot_id)
            return None if job is None else dict(job)

    def start(self, shot_id: str, folder: Path) -> dict[str, Any]:
        strokes = folder / SKETCH_DIR / "strokes.json"
        if not strokes.is_file():
            raise Busy("save a sketch before re-fitting")
        with self._lock:
            job = self._jobs.get(shot_id)
            if job is not None and job["state"] == "running":
                raise Busy(f"shot {shot_id} is being re-fitted already")
            job = {"shot": shot_id, "state": "running", "stage": "starting", "fraction": 0.0, "error": None,
                   "digest": read_strokes(strokes).digest}
            self._jobs[shot_id] = job

        def progress(stage: str, fraction: float) -> None:
            with self._lock:
                job.update(stage=stage, fraction=round(float(fraction), 3))

        def work() -> None:
            out = folder / SKETCH_DIR / "candidate"
            try:
                shutil.rmtree(out, ignore_errors=True)
                self.refit(folder, strokes, out, progress)
                state, error = "done", None
            except (HairfitError, OSError, ValueError) as exc:
                state, error = "failed", str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
            except Exception as exc:  # a bug: logged with its traceback, the job says it failed
                log.exception("sketch re-fit of shot %s failed", shot_id)
                state, error = "failed", f"internal error ({exc.__class__.__name__})"
            with self._lock:
                job.update(state=state, error=error, fraction=1.0 if state == "done" else job["fraction"])
            log.info("sketch re-fit of shot %s: %s%s", shot_id, state, f" ({error})" if error else "")

        threading.Thread(target=work, name=f"sketch-refit-{shot_id}", daemon=True).start()
        return dict(job)


def _accept(folder: Path, digest: str | None) -> dict[str, Any]:
    from hairfit.formats import read_strands, write_strands

    cand = folder / SKETCH_DIR / "candidate" / "hair.hair"
    if not cand.is_file():
        raise Busy("there is no re-fitted hairstyle to accept")
    hair_dir = folder / "hair"
    hair_dir.mkdir(exist_ok=True)
    current = hair_dir / "hair.hair"
    prev = folder / SKETCH_DIR / "previous"
    if current.is_file():
        prev.mkdir(parents=True, exist_ok=True)
        shutil.copy2(current, prev / "hair.hair")
    strands = read_strands(cand)
    tmp = hair_dir / "hair.sketch-tmp.hair"
    write_strands(tmp, strands)
    tmp.replace(current)
    for p in hair_dir.iterdir():  # the exports already there follow the accepted hairstyle
        if p.suffix in EXPORT_FORMATS and p.stem == "hair" and p.suffix != ".hair":
            write_strands(p, strands)
    strokes = folder / SKETCH_DIR / "strokes.json"
    if strokes.is_file():  # the daemon's later runs of the shoot keep the accepted sketch (recon.pipeline.run_shoot)
        from recon.pipeline import ACCEPTED_SKETCH

        shutil.copy2(strokes, folder / ACCEPTED_SKETCH)
    rec = {"digest": digest, "accepted_at": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
           "strands": strands.n_strands}
    (folder / SKETCH_DIR).mkdir(exist_ok=True)
    atomic_write_json(folder / SKETCH_DIR / "accepted.json", rec)
    shutil.rmtree(folder / SKETCH_DIR / "candidate", ignore_errors=True)
    return rec


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def install_sketch_routes(app: FastAPI, daemon: Any, auth: Auth, results: ShootResults, jobs: SketchJobs) -> None:
    """Add the sketch routes (module docstring) to ``app``."""
    AsSummary = Annotated[Principal, Depends(auth.require("summary"))]
    AsPipeline = Annotated[Principal, Depends(auth.require("pipeline"))]

    def stored(shot_id: str) -> Path:
        where, folder = results.stored_folder(shot_id)
        if where != "stored":
            raise Busy(f"shot {shot_id} is {where}: there is nothing to sketch on")
        return Path(folder)

    @app.get("/web/shots/{shot_id}/sketch")
    def sketch_state(shot_id: str, who: AsSummary) -> dict[str, Any]:
        folder = stored(shot_id)
        info = daemon.shot(shot_id)
        views = [{**v, "url": file_url(shot_id, v.pop("file"))} for v in reference_views(folder, info.get("manifest"))]
        saved = folder / SKETCH_DIR / "strokes.json"
        strokes = _read_json(saved) if saved.is_file() else None
        lifted: list[Any] = []
        lift_error = None
        if strokes is not None:
            try:
                lifted = [np.round(p, 2).tolist() for p in lift_for_shoot(folder, strokes)[1]]
            except (HairfitError, NotReady) as exc:
                lift_error = str(exc)
        cand = folder / SKETCH_DIR / "candidate" / "hair.hair"
        return {"id": shot_id, "views": views, "strokes": strokes, "lifted": lifted, "lift_error": lift_error,
                "job": jobs.status(shot_id),
                "candidate": file_url(shot_id, f"{SKETCH_DIR}/candidate/hair.hair") if cand.is_file() else None,
                "current": file_url(shot_id, "hair/hair.hair") if (folder / "hair" / "hair.hair").is_file() else None,
                "accepted": _read_json(folder / SKETCH_DIR / "accepted.json")}

    @app.post("/web/shots/{shot_id}/sketch")
    async def save_sketch(shot_id: str, request: Request, who: AsPipeline) -> dict[str, Any]:
        folder = stored(shot_id)
        body = await json_body(request)
        try:
            strokes, lines = lift_for_shoot(folder, body)
        except SketchError as exc:
            raise BadRequest(str(exc)) from None
        (folder / SKETCH_DIR).mkdir(exist_ok=True)
        atomic_write_json(folder / SKETCH_DIR / "strokes.json", strokes.to_dict())
        log.info("shot %s: a sketch of %d strokes saved (%s)", shot_id, len(strokes.strokes), who.via)
        return {"id": shot_id, "digest": strokes.digest, "lifted": [np.round(p, 2).tolist() for p in lines]}

    @app.post("/web/shots/{shot_id}/sketch/refit", status_code=202)
    def refit(shot_id: str, who: AsPipeline) -> JSONResponse:
        return JSONResponse(jobs.start(shot_id, stored(shot_id)), status_code=202)

    @app.post("/web/shots/{shot_id}/sketch/accept")
    def accept(shot_id: str, who: AsPipeline) -> dict[str, Any]:
        folder = stored(shot_id)
        job = jobs.status(shot_id)
        if job is not None and job["state"] == "running":
            raise Busy(f"shot {shot_id} is still being re-fitted")
        rec = _accept(folder, None if job is None else job.get("digest"))
        log.info("shot %s: the sketched re-fit accepted (%s)", shot_id, who.via)
        return {"id": shot_id, **rec, "hair": file_url(shot_id, "hair/hair.hair")}
