"""The ``/web/*`` endpoints the booth page and the console call (session cookie + CSRF; see :mod:`ui.web.access`).

Booth role (and console):

=========================================  ======================================================================
``POST /web/shots``                        start a shot -> 202 ``{"id", "event_id", "stages"}`` (409 while busy;
                                           ``stages``: the pipeline's stage names when it declares them)
``GET  /web/shots/{id}/result``            ``{"hair": URL, "reference": URL, "reference_camera", "missing":
                                           [positions], "decision"}``; 404 until the pipeline wrote the hair
``POST /web/shots/{id}/decision``          ``{"keep": bool}`` -> recorded in the shoot's ``booth.json``; a
                                           retake (``false``) also cancels the shoot's pending pipeline job
                                           (``pipeline`` in the answer: that job, or null) — its result is
                                           no longer wanted, and the next shot should not wait behind it
``GET  /web/shots/{id}/files/{path}``      the result's hair file and reference photo (console: any file)
=========================================  ======================================================================

A booth session sees only the shots it started itself.

Console role only:

=========================================  ======================================================================
``GET  /web/rig``                          ``/api/rig`` plus each camera's last-frame thumbnail URL
``GET  /web/shots``                        shoot list with kind, missing cameras, timings, decision (keep /
                                           retake / null), pipeline state
``GET  /web/shots/{id}/summary``           kind, status, cameras ok/expected, missing, pipeline and its jobs,
                                           stages, images, previews, exports ``[{format, url}]``, hair URL
``GET  /web/shots/{id}/thumbs/{path}``     a JPEG thumbnail of a photo (``?w=`` px, default 216)
``POST /web/shots/{id}/pipeline``          ``{"stage": name}`` optional -> 202 job (409 if one is pending, or
                                           for a calibration shoot)
``POST /web/shots/{id}/pipeline/cancel``   cancel the shoot's pending job -> the job (``cancelled``, or
                                           ``running`` with ``cancelling``); 409 when none is pending
``POST /web/trigger-test``                 ``{"channel": N}`` or ``{"all": true}`` -> fire report
``POST /web/abort``                        stop the running shot at its next step
``GET  /web/wire-log``                     ``{"devices": [{"device", "lines"}]}`` (trigger adapters with
                                           ``wire_log()``; an ESPER chain is split per box)
``GET  /web/faults``                       fault log from the event history (``?after=<event id>``)
``GET  /web/calibration``                  the latest calibration, per camera (:mod:`ui.web.calibration`)
``POST /web/calibration``                  run a calibration shoot -> 202 job
=========================================  ======================================================================

Why a retake cancels: the queue runs one job at a time, oldest first, so the person retaking would otherwise
wait for minutes of work on the photos they just rejected before their new photos are even started.
"""

import asyncio
import functools
import importlib
import json
import logging
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import Depends, FastAPI, Request
from fastapi.responses import FileResponse, JSONResponse, Response

from capture.queue import PENDING_STATES
from ui.web.access import Access
from ui.web.calibration import CalibrationRunner
from ui.web.errors import BadRequest, Busy, Forbidden, NotReady
from ui.web.results import decision_word, find_outputs, read_decision, record_decision, reference_image
from ui.web.sessions import Session
from ui.web.thumbs import ThumbnailCache

__all__ = ["file_url", "install_control_routes", "stages_of", "wire_devices"]

log = logging.getLogger(__name__)

_MIME = {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png", ".json": "application/json",
         ".txt": "text/plain; charset=utf-8", ".ply": "application/octet-stream", ".hair": "application/octet-stream",
         ".usda": "text/plain; charset=utf-8", ".usdc": "application/octet-stream", ".usd": "application/octet-stream",
         ".data": "application/octet-stream"}
_IMAGE_EXTS = (".jpg", ".jpeg", ".png")
THUMB_WIDTH = 216


def file_url(shot_id: str, rel: str | None) -> str | None:
    return None if not rel else f"/web/shots/{quote(shot_id)}/files/{quote(rel, safe='/')}"


def thumb_url(shot_id: str, rel: str | None, width: int = THUMB_WIDTH) -> str | None:
    return None if not rel else f"/web/shots/{quote(shot_id)}/thumbs/{quote(rel, safe='/')}?w={int(width)}"


@functools.cache
def _pipeline_stage_names() -> tuple[str, ...] | None:
    """``recon.pipeline.STAGES`` when the pipeline module declares its stages (looked up once: importing it loads
    the reconstruction code, which the daemon's pipeline worker has loaded anyway)."""
    try:
        mod = importlib.import_module("recon.pipeline")
    except ImportError as exc:
        log.info("recon.pipeline is not available (%s): stage names come from the jobs' reports", exc)
        return None
    st = getattr(mod, "STAGES", None)
    if isinstance(st, tuple | list) and st and all(isinstance(x, str) for x in st):
        return tuple(st)
    return None


def stages_of(jobs: list[Mapping[str, Any]], declared: Sequence[str] | None = None) -> list[str]:
    """The stage names to offer for a re-run: ``declared`` (the pipeline's own list), else the stages its jobs
    reported in their reports and progress, oldest job first."""
    if declared:
        return list(declared)
    seen: list[str] = []
    for j in reversed(jobs):
        st = (j.get("report") or {}).get("stages") if isinstance(j.get("report"), dict) else None
        names: list[Any] = []
        if isinstance(st, dict):
            names = list(st)
        elif isinstance(st, list):
            names = [x if isinstance(x, str) else (x.get("name") or x.get("stage")) for x in st if isinstance(x, str | dict)]
        names.append((j.get("progress") or {}).get("stage"))
        for n in names:
            if isinstance(n, str) and n and n != "pipeline" and n not in seen:
                seen.append(n)
    return seen


def wire_devices(trigger: Any) -> list[dict[str, Any]]:
    """The trigger adapter's wire log split per device (``box0 >>> S`` lines go to ``<name> box0``)."""
    fn = getattr(trigger, "wire_log", None)
    if not callable(fn):
        return []
    for _ in range(3):  # the adapter appends from the firing thread: a copy may race with it
        try:
            lines = [str(x) for x in fn()]
            break
        except RuntimeError:
            continue
    else:
        lines = []
    name = str(getattr(trigger, "name", type(trigger).__name__))
    groups: dict[str, list[str]] = {}
    for ln in lines:
        head, sep, rest = ln.partition(" ")
        key = f"{name} {head}" if sep and rest[:3] in (">>>", "<<<") else name
        groups.setdefault(key, []).append(ln)
    return [{"device": k, "lines": v} for k, v in groups.items()] or [{"device": name, "lines": []}]


def _fault_text(kind: str, d: Mapping[str, Any]) -> str | None:
    shot = f"shot {d['shot']}: " if d.get("shot") else ""
    if kind == "fault":
        return f"{shot}{d.get('device')}: {d.get('cause')}"
    if kind == "camera":
        return f"{shot}camera {d.get('position')} ({d.get('serial')}): {d.get('error')}"
    if kind == "rig" and not d.get("ok", True):
        return "rig: " + "; ".join(f"{k}: {v}" for k, v in (d.get("failures") or {}).items())
    if kind == "stored" and (d.get("missing") or not d.get("stored", True)):
        n = len(d.get("missing") or {})
        note = f" ({d['note']})" if d.get("note") else ""
        return f"{shot}{d.get('state')}" + (f", {n} camera(s) missing" if n else "") + note
    if kind == "pipeline" and d.get("state") == "failed":
        return f"{shot}pipeline job {d.get('job')} failed: {d.get('error')}"
    return None


def _manifest(folder: Path) -> dict[str, Any] | None:
    try:
        m = json.loads((Path(folder) / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) else None


def _cameras(manifest: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    cams = [c for c in (manifest or {}).get("cameras") or [] if isinstance(c, dict)]
    return sorted(cams, key=lambda c: int(c.get("position", 0)))


def _missing(manifest: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    return [{"position": c.get("position"), "serial": c.get("serial"), "error": c.get("error") or c.get("status")}
            for c in _cameras(manifest) if c.get("status") != "ok"]


async def _json_body(request: Request) -> dict[str, Any]:
    raw = await request.body()
    if not raw.strip():
        return {}
    try:
        body = json.loads(raw)
    except ValueError:
        raise BadRequest("request body must be JSON") from None
    if not isinstance(body, dict):
        raise BadRequest("request body must be a JSON object")
    return body


def install_control_routes(app: FastAPI, daemon: Any, config: Any, access: Access, *, calibration: CalibrationRunner,
                           thumbs: ThumbnailCache | None = None) -> None:
    """Add the ``/web/*`` routes (module docstring) for ``daemon`` to ``app``."""
    thumbs = thumbs or ThumbnailCache()
    _pipeline_stage_names()  # look the stages up now, not during the first button press
    # the session each route needs (evaluated now: this module has no `from __future__ import annotations`,
    # so FastAPI sees the dependency objects themselves)
    AsAbort = Annotated[Session, Depends(access.require("abort"))]
    AsCalibration = Annotated[Session, Depends(access.require("calibration"))]
    AsDecide = Annotated[Session, Depends(access.require("decide"))]
    AsFaults = Annotated[Session, Depends(access.require("faults"))]
    AsFiles = Annotated[Session, Depends(access.require("files"))]
    AsPipeline = Annotated[Session, Depends(access.require("pipeline"))]
    AsResult = Annotated[Session, Depends(access.require("result"))]
    AsRig = Annotated[Session, Depends(access.require("rig"))]
    AsShoot = Annotated[Session, Depends(access.require("shoot"))]
    AsShots = Annotated[Session, Depends(access.require("shots"))]
    AsSummary = Annotated[Session, Depends(access.require("summary"))]
    AsTrigger = Annotated[Session, Depends(access.require("trigger"))]
    AsWireLog = Annotated[Session, Depends(access.require("wire-log"))]
    refs: dict[str, str | None] = {}
    refs_lock = threading.Lock()

    def reference_of(shot_id: str, folder: Path, manifest: Mapping[str, Any] | None) -> str | None:
        """The frontal photo of a stored shoot (cached: a stored shoot's photos and calibration do not change)."""
        with refs_lock:
            if shot_id in refs:
                return refs[shot_id]
        ref = reference_image(folder, manifest)
        with refs_lock:
            if len(refs) > 1000:
                refs.clear()
            refs[shot_id] = ref
        return ref

    def stored_folder(shot_id: str) -> tuple[str, Path]:
        where, folder = daemon.store.locate(shot_id)
        if where == "staging":
            raise Busy(f"shot {shot_id} is still being taken")
        return where, folder

    # ------------------------------------------------------------------ booth (and console)
    @app.post("/web/shots", status_code=202)
    def start_shot(session: AsShoot) -> dict[str, Any]:
        before = daemon.events.last_id
        sid = daemon.shoot()
        session.shots.append(sid)
        log.info("shot %s started from the %s page", sid, session.role)
        return {"id": sid, "event_id": before, "stages": list(_pipeline_stage_names() or ())}

    @app.get("/web/shots/{shot_id}/result")
    def result(shot_id: str, session: AsResult) -> dict[str, Any]:
        access.owns(session, shot_id)
        where, folder = stored_folder(shot_id)
        manifest = _manifest(folder)
        out = find_outputs(folder)
        if out.hair is None:
            job = daemon.queue.latest_for(shot_id)
            state = "not queued" if job is None else f"pipeline {job.state}" + (f": {job.error}" if job.error else "")
            raise NotReady(f"the hairstyle of shot {shot_id} is not ready ({where}, {state})")
        ref = reference_of(shot_id, folder, manifest)
        ref_cam = next((c.get("position") for c in _cameras(manifest) if c.get("file") == ref), None)
        return {"id": shot_id, "hair": file_url(shot_id, out.hair), "reference": file_url(shot_id, ref),
                "reference_camera": ref_cam, "missing": [m["position"] for m in _missing(manifest)],
                "decision": read_decision(folder)}

    @app.post("/web/shots/{shot_id}/decision")
    async def decision(shot_id: str, request: Request, session: AsDecide) -> dict[str, Any]:
        access.owns(session, shot_id)
        body = await _json_body(request)
        keep = body.get("keep")
        if not isinstance(keep, bool):
            raise BadRequest('give {"keep": true} or {"keep": false}')
        where, folder = stored_folder(shot_id)
        if keep and where != "stored":
            raise Busy(f"shot {shot_id} is {where}: there is nothing to keep")
        rec = await asyncio.to_thread(record_decision, folder, shot_id, keep, by=session.role)
        log.info("shot %s: %s (from the %s page)", shot_id, "kept" if keep else "retake", session.role)
        job = None
        if not keep:
            job = await asyncio.to_thread(daemon.cancel_pipeline, shot_id, reason=f"by a retake ({session.role} page)")
        return {"id": shot_id, "keep": rec["keep"], "decided_at": rec["decided_at"],
                "pipeline": None if job is None else job.to_json()}

    @app.get("/web/shots/{shot_id}/files/{path:path}")
    def shot_file(shot_id: str, path: str, session: AsResult) -> FileResponse:
        if session.role != "console":
            access.owns(session, shot_id)
            _, folder = stored_folder(shot_id)
            allowed = {find_outputs(folder).hair, reference_of(shot_id, folder, _manifest(folder))} - {None}
            if path not in allowed:
                raise Forbidden("the booth page may only load its hairstyle and reference photo")
        p = daemon.shot_file(shot_id, path)
        return FileResponse(p, media_type=_MIME.get(p.suffix.lower(), "application/octet-stream"),
                            headers={"Cache-Control": "private, no-cache"})

    # ------------------------------------------------------------------ console
    @app.get("/web/shots/{shot_id}/thumbs/{path:path}")
    def thumb(shot_id: str, path: str, session: AsFiles, w: int = THUMB_WIDTH) -> Response:
        if not path.lower().endswith(_IMAGE_EXTS):
            raise NotReady(f"{path} is not a photo")
        p = daemon.shot_file(shot_id, path)
        try:
            data = thumbs.get(p, max(16, min(int(w), 1024)))
        except ValueError as exc:
            raise NotReady(str(exc)) from None
        return Response(data, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=300"})

    @app.get("/web/rig")
    async def rig(session: AsRig) -> dict[str, Any]:
        info = await asyncio.to_thread(daemon.rig)
        last = await asyncio.to_thread(_last_frames, daemon)
        for c in info.get("cameras", []):
            sid, rel = last.get(c.get("serial"), (None, None))
            c["last_frame"] = None if sid is None else thumb_url(sid, rel)
            c["last_frame_shot"] = sid
            c["differs"] = bool(c.get("settings_differences"))
        return info

    @app.get("/web/shots")
    def shot_list(session: AsShots, limit: int = 50) -> dict[str, Any]:
        rows = daemon.shots(limit=max(1, min(limit, 500)))
        jobs = {j.shoot_id: j for j in reversed(daemon.queue.jobs(limit=2000))}
        for r in rows:
            m = _manifest(Path(r["dir"]))
            r["missing"] = _missing(m)
            r["cameras_expected"] = len(_cameras(m))
            r["timings_s"] = ((m or {}).get("capture") or {}).get("timings_s") or {}
            job = jobs.get(r["id"])
            r["pipeline_seconds"] = None if job is None else job.seconds
            r["decision"] = decision_word(read_decision(Path(r["dir"])))
        return {"shots": rows}

    @app.get("/web/shots/{shot_id}/summary")
    def summary(shot_id: str, session: AsSummary) -> dict[str, Any]:
        info = daemon.shot(shot_id)
        folder = Path(info["dir"])
        manifest = info.get("manifest") or {}
        cams = _cameras(manifest)
        jobs = info.get("pipeline") or []
        latest = jobs[0] if jobs else None
        out = find_outputs(folder)
        capture = info.get("capture") or {}
        decision = read_decision(folder)
        return {
            "id": shot_id, "where": info["where"], "kind": info.get("kind", "hair"),
            "status": manifest.get("status") or capture.get("state"),
            "state": capture.get("state"), "trigger_time": manifest.get("trigger_time"),
            "cameras_ok": sum(c.get("status") == "ok" for c in cams), "cameras_expected": len(cams),
            "missing": [m["position"] for m in _missing(manifest)], "missing_detail": _missing(manifest),
            "pipeline": None if latest is None else latest["state"],
            "pipeline_job": latest, "pipeline_error": None if latest is None else latest.get("error"),
            "pipeline_jobs": [{k: j.get(k) for k in ("id", "stage", "state", "seconds", "attempts", "error", "cancelling")}
                              for j in jobs],
            "pipeline_cancellable": latest is not None and latest["state"] in PENDING_STATES,
            "stages": stages_of(jobs, _pipeline_stage_names()),
            "images": [{"position": c.get("position"), "serial": c.get("serial"), "status": c.get("status"),
                        "error": c.get("error"),
                        "url": file_url(shot_id, c.get("file")) if c.get("status") == "ok" else None,
                        "thumb": thumb_url(shot_id, c.get("file")) if c.get("status") == "ok" else None} for c in cams],
            "cloud_preview": file_url(shot_id, out.cloud_preview), "fit_preview": file_url(shot_id, out.fit_preview),
            "cloud": file_url(shot_id, out.cloud), "report": file_url(shot_id, out.report),
            "exports": [{"format": f, "url": file_url(shot_id, p), "name": Path(p).name} for f, p in out.exports],
            "hair": file_url(shot_id, out.hair),
            "timings_s": ((manifest.get("capture") or {}).get("timings_s")) or {},
            "history": capture.get("history") or [],
            "decision": decision, "decision_word": decision_word(decision),
        }  # fmt: skip

    @app.post("/web/shots/{shot_id}/pipeline", status_code=202)
    async def rerun(shot_id: str, request: Request, session: AsPipeline) -> dict[str, Any]:
        body = await _json_body(request)
        stage = body.get("stage")
        if stage is not None and (not isinstance(stage, str) or not stage.strip()):
            raise BadRequest("stage must be a non-empty string")
        fixed = _pipeline_stage_names()
        if stage is not None and fixed and stage not in fixed:
            raise BadRequest(f"unknown stage {stage!r} (stages: {', '.join(fixed)})")
        job = await asyncio.to_thread(daemon.rerun_pipeline, shot_id, stage)
        log.info("pipeline of shot %s re-queued from the console%s", shot_id, f" (stage {stage})" if stage else "")
        return job.to_json()

    @app.post("/web/shots/{shot_id}/pipeline/cancel")
    async def cancel_pipeline(shot_id: str, session: AsPipeline) -> dict[str, Any]:
        job = await asyncio.to_thread(daemon.cancel_pipeline, shot_id, reason="from the console")
        if job is None:
            raise Busy(f"shot {shot_id} has no queued or running pipeline job to cancel")
        log.info("pipeline job %d of shot %s cancelled from the console (%s)", job.id, shot_id, job.state)
        return job.to_json()

    @app.post("/web/trigger-test")
    async def trigger_test(request: Request, session: AsTrigger) -> dict[str, Any]:
        body = await _json_body(request)
        channel = body.get("channel")
        if channel is None and body.get("all") is not True:
            raise BadRequest('give {"channel": N} or {"all": true}')
        if channel is not None and (isinstance(channel, bool) or not isinstance(channel, int)):
            raise BadRequest(f"channel must be an integer, got {channel!r}")
        return await asyncio.to_thread(daemon.trigger_test, channel)

    @app.post("/web/abort")
    def abort(session: AsAbort) -> dict[str, Any]:
        return {"aborting": daemon.abort()}

    @app.get("/web/wire-log")
    def wire_log(session: AsWireLog) -> dict[str, Any]:
        return {"devices": wire_devices(daemon.devices.trigger)}

    @app.get("/web/faults")
    def faults(session: AsFaults, after: int = 0) -> dict[str, Any]:
        out = []
        for ev in daemon.events.since(max(0, after)):
            text = _fault_text(ev.kind, ev.data)
            if text is not None:
                out.append({"id": ev.id, "kind": ev.kind, "time": ev.time, "text": text})
        return {"events": out, "last_event_id": daemon.events.last_id}

    @app.get("/web/calibration")
    def calibration_status(session: AsCalibration) -> dict[str, Any]:
        return calibration.status()

    @app.post("/web/calibration", status_code=202)
    def calibration_start(session: AsCalibration) -> JSONResponse:
        job = calibration.start()
        return JSONResponse(job, status_code=202)


def _last_frames(daemon: Any, max_shots: int = 20) -> dict[str, tuple[str, str]]:
    """serial -> (shot id, image path) of each camera's latest delivered photo, from the newest ``max_shots`` shots."""
    want = {e.serial for e in daemon.devices.entries}
    out: dict[str, tuple[str, str]] = {}
    for k, (sid, _where, folder) in enumerate(daemon.store.iter_shots()):
        if k >= max_shots or len(out) >= len(want):
            break
        for c in _cameras(_manifest(folder)):
            s = c.get("serial")
            if c.get("status") == "ok" and s in want and s not in out and c.get("file"):
                out[s] = (sid, str(c["file"]))
    return out
