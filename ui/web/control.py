"""The pages' own ``/web/*`` views (session cookie; see :mod:`ui.web.access`), beside the control API's routes.

Starting a shot, loading a shot's files, re-running or cancelling its pipeline, the trigger test and abort are
the control API's (:mod:`capture.api`, under ``/api``), which the pages call with their session like any other
client. What is here exists only for the pages: their result and decision, the console's views and tabs.

Booth role (and console):

=========================================  ======================================================================
``GET  /web/shots/{id}/result``            ``{"hair": URL, "preview": URL, "reference": URL, "reference_camera",
                                           "missing": [positions], "decision", "quality": {"total", "band"} |
                                           null, "colour"}`` (the self-grade, recon.quality; the captured hair
                                           colour ``[r, g, b]`` under the reference photo's hair mask, or null);
                                           404 until the pipeline wrote the hair
``GET  /web/shots/{id}/preview``           the hairstyle decimated for the viewer (``?strands=N&points=K``):
                                           strands, their captured colour, the head mesh
                                           (:mod:`ui.web.preview`)
``POST /web/shots/{id}/decision``          ``{"keep": bool}`` -> recorded in the shoot's ``booth.json``; a
                                           retake (``false``) also cancels the shoot's pending pipeline job
                                           (``pipeline`` in the answer: that job, or null) — its result is
                                           no longer wanted, and the next shot should not wait behind it
=========================================  ======================================================================

A booth session sees only the shots it started itself; the result's files are served by
``/api/shots/{id}/files/{path}`` (:meth:`ShootResults.result_files` says which ones a booth page may load).

Console role only:

=========================================  ======================================================================
``GET  /web/rig``                          ``/api/rig`` plus each camera's last-frame thumbnail URL
``GET  /web/shots``                        ``/api/shots`` plus missing cameras, timings, decision (keep /
                                           retake / null) and pipeline time per shot; a shot whose manifest
                                           is unusable is listed with ``damaged``: one line saying why
``GET  /web/shots/{id}/summary``           kind, status, cameras ok/expected, missing, pipeline and its jobs,
                                           stages, images, previews, exports ``[{format, url, name, bytes,
                                           suits}]``, hair and viewer-preview URLs,
                                           ``damaged`` (null, or why the manifest is unusable)
``GET  /web/shots/{id}/thumbs/{path}``     a JPEG thumbnail of a photo (``?w=`` px, default 216)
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
import json
import logging
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import Depends, FastAPI, Request
from fastapi.responses import JSONResponse, Response

from capture.api import Auth, Principal, json_body, list_shots, lookup_shot_file
from capture.queue import PENDING_STATES
from capture.store import checked_manifest
from ui.web.calibration import CalibrationRunner
from ui.web.errors import BadRequest, Busy, NotReady
from ui.web.preview import DEFAULT_POINTS, DEFAULT_STRANDS, PreviewCache
from ui.web.results import decision_word, find_outputs, hair_colour, read_decision, record_decision, reference_image
from ui.web.thumbs import ThumbnailCache

__all__ = ["ShootResults", "file_url", "install_page_routes", "pipeline_stage_names", "stages_of", "wire_devices"]

log = logging.getLogger(__name__)

_IMAGE_EXTS = (".jpg", ".jpeg", ".png")
THUMB_WIDTH = 216


#: what each export format suits, for the console's download buttons
EXPORT_SUITS = {
    "hair": "Cem Yuksel .hair: hair renderers and research code",
    "usdc": "USD groom with scalp and root UVs: Blender, Houdini, Omniverse",
    "usda": "USD groom (text) with scalp and root UVs: Blender, Houdini, Omniverse",
    "usd": "USD groom with scalp and root UVs: Blender, Houdini, Omniverse",
    "abc": "Alembic groom (metres, Y-up): Blender, Houdini, Maya; Unreal with import Scale 100",
    "ply": "PLY polylines: MeshLab, CloudCompare",
    "data": "USC-HairSalon .data: hair research code",
}


def preview_url(shot_id: str) -> str:
    return f"/web/shots/{quote(shot_id)}/preview?strands={DEFAULT_STRANDS}&points={DEFAULT_POINTS}"


def _export_entry(shot_id: str, folder: Path, fmt: str, rel: str) -> dict[str, Any]:
    p = folder / rel
    return {"format": fmt, "url": file_url(shot_id, rel), "name": Path(rel).name,
            "bytes": p.stat().st_size if p.is_file() else None, "suits": EXPORT_SUITS.get(fmt, "")}


def file_url(shot_id: str, rel: str | None) -> str | None:
    return None if not rel else f"/api/shots/{quote(shot_id)}/files/{quote(rel, safe='/')}"


def thumb_url(shot_id: str, rel: str | None, width: int = THUMB_WIDTH) -> str | None:
    return None if not rel else f"/web/shots/{quote(shot_id)}/thumbs/{quote(rel, safe='/')}?w={int(width)}"


def pipeline_stage_names() -> tuple[str, ...]:
    """``recon.pipeline.STAGES``: the stages a re-run may name (imported when the server is built, so the
    first button press does not pay for loading the pipeline)."""
    from recon.pipeline import STAGES

    return tuple(STAGES)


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
    """The shoot's manifest when it is there and valid; None when it is missing or damaged (the listing and the
    summary say which, :func:`capture.store.checked_manifest`)."""
    return checked_manifest(Path(folder))[0]


def _cameras(manifest: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    cams = [c for c in (manifest or {}).get("cameras") or [] if isinstance(c, dict)]
    return sorted(cams, key=lambda c: int(c.get("position", 0)))


def _missing(manifest: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    return [{"position": c.get("position"), "serial": c.get("serial"), "error": c.get("error") or c.get("status")}
            for c in _cameras(manifest) if c.get("status") != "ok"]


class ShootResults:
    """What a stored shoot offers the pages as its result: the hairstyle and the reference photo (the frontal
    camera's, cached per shoot: a stored shoot's photos and calibration do not change)."""

    def __init__(self, daemon: Any) -> None:
        self.daemon = daemon
        self._refs: dict[str, str | None] = {}
        self._colours: dict[str, list[int] | None] = {}
        self._lock = threading.Lock()

    def stored_folder(self, shot_id: str) -> tuple[str, Path]:
        """``(where, folder)`` of a shot that is no longer being taken (:class:`Busy` while it is)."""
        where, folder = self.daemon.store.locate(shot_id)
        if where == "staging":
            raise Busy(f"shot {shot_id} is still being taken")
        return where, folder

    def _cached(self, cache: dict[str, Any], shot_id: str, make: Any) -> Any:
        """``cache[shot_id]``, made once with ``make()`` (a stored shoot's photos, masks and calibration do not change)."""
        with self._lock:
            if shot_id in cache:
                return cache[shot_id]
        value = make()
        with self._lock:
            if len(cache) > 1000:
                cache.clear()
            cache[shot_id] = value
        return value

    def reference_of(self, shot_id: str, folder: Path, manifest: Mapping[str, Any] | None) -> str | None:
        return self._cached(self._refs, shot_id, lambda: reference_image(folder, manifest))

    def colour_of(self, shot_id: str, folder: Path, ref: str | None) -> list[int] | None:
        """The captured hair colour of the shot's reference photo (:func:`ui.web.results.hair_colour`), cached."""
        return self._cached(self._colours, shot_id, lambda: hair_colour(folder, ref))

    def result_files(self, shot_id: str) -> set[str]:
        """The shoot-relative paths of the shot's result (what ``/api/shots/{id}/files`` serves a booth page)."""
        _, folder = self.stored_folder(shot_id)
        found = (find_outputs(folder).hair, self.reference_of(shot_id, folder, _manifest(folder)))
        return {p for p in found if p is not None}


def _quality(folder: Path) -> dict[str, Any] | None:
    """``{"total", "band"}`` of the pipeline report's self-grade (None without one)."""
    try:
        q = json.loads((folder / "hair" / "report.json").read_text(encoding="utf-8")).get("quality")
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(q, dict) or q.get("band") is None:
        return None
    return {"total": q.get("total"), "band": q.get("band")}


def install_page_routes(app: FastAPI, daemon: Any, auth: Auth, results: ShootResults, *,
                        calibration: CalibrationRunner, stages: Sequence[str] | None = None,
                        thumbs: ThumbnailCache | None = None) -> None:
    """Add the ``/web/*`` routes (module docstring) for ``daemon`` to ``app``, guarded by ``auth`` (the sessions);
    ``stages``: the pipeline's declared stage names (the summary offers them for a re-run)."""
    thumbs = thumbs or ThumbnailCache()
    previews = PreviewCache()
    # the principal each route needs (evaluated now: this module has no `from __future__ import annotations`,
    # so FastAPI sees the dependency objects themselves)
    AsCalibration = Annotated[Principal, Depends(auth.require("calibration"))]
    AsDecide = Annotated[Principal, Depends(auth.require("decide"))]
    AsFaults = Annotated[Principal, Depends(auth.require("faults"))]
    AsFiles = Annotated[Principal, Depends(auth.require("files"))]
    AsResult = Annotated[Principal, Depends(auth.require("result"))]
    AsRig = Annotated[Principal, Depends(auth.require("rig"))]
    AsShots = Annotated[Principal, Depends(auth.require("shots"))]
    AsSummary = Annotated[Principal, Depends(auth.require("summary"))]
    AsWireLog = Annotated[Principal, Depends(auth.require("wire-log"))]

    # ------------------------------------------------------------------ booth (and console)
    @app.get("/web/shots/{shot_id}/result")
    def result(shot_id: str, who: AsResult) -> dict[str, Any]:
        who.check_sees(shot_id)
        where, folder = results.stored_folder(shot_id)
        manifest = _manifest(folder)
        out = find_outputs(folder)
        if out.hair is None:
            job = daemon.queue.latest_for(shot_id)
            state = "not queued" if job is None else f"pipeline {job.state}" + (f": {job.error}" if job.error else "")
            raise NotReady(f"the hairstyle of shot {shot_id} is not ready ({where}, {state})")
        ref = results.reference_of(shot_id, folder, manifest)
        ref_cam = next((c.get("position") for c in _cameras(manifest) if c.get("file") == ref), None)
        return {"id": shot_id, "hair": file_url(shot_id, out.hair), "preview": preview_url(shot_id),
                "reference": file_url(shot_id, ref),
                "reference_camera": ref_cam, "missing": [m["position"] for m in _missing(manifest)],
                "decision": read_decision(folder), "quality": _quality(folder),
                "colour": results.colour_of(shot_id, folder, ref)}

    @app.get("/web/shots/{shot_id}/preview")
    async def preview(shot_id: str, who: AsResult, strands: int = DEFAULT_STRANDS, points: int = DEFAULT_POINTS) -> Response:
        who.check_sees(shot_id)
        _, folder = results.stored_folder(shot_id)
        out = find_outputs(folder)
        if out.hair is None:
            raise NotReady(f"the hairstyle of shot {shot_id} is not ready")
        data = await asyncio.to_thread(previews.get, folder, out.hair, strands=strands, points=points)
        return Response(data, media_type="application/octet-stream", headers={"Cache-Control": "private, max-age=60"})

    @app.post("/web/shots/{shot_id}/decision")
    async def decision(shot_id: str, request: Request, who: AsDecide) -> dict[str, Any]:
        who.check_sees(shot_id)
        body = await json_body(request)
        keep = body.get("keep")
        if not isinstance(keep, bool):
            raise BadRequest('give {"keep": true} or {"keep": false}')
        where, folder = results.stored_folder(shot_id)
        if keep and where != "stored":
            raise Busy(f"shot {shot_id} is {where}: there is nothing to keep")
        rec = await asyncio.to_thread(record_decision, folder, shot_id, keep, by=who.role)
        log.info("shot %s: %s (%s)", shot_id, "kept" if keep else "retake", who.via)
        job = None
        if not keep:
            job = await asyncio.to_thread(daemon.cancel_pipeline, shot_id, reason=f"by a retake ({who.role} page)")
        return {"id": shot_id, "keep": rec["keep"], "decided_at": rec["decided_at"],
                "pipeline": None if job is None else job.to_json()}

    # ------------------------------------------------------------------ console
    @app.get("/web/shots/{shot_id}/thumbs/{path:path}")
    def thumb(shot_id: str, path: str, who: AsFiles, w: int = THUMB_WIDTH) -> Response:
        if not path.lower().endswith(_IMAGE_EXTS):
            raise NotReady(f"{path} is not a photo")
        p = lookup_shot_file(daemon, shot_id, path)
        try:
            data = thumbs.get(p, max(16, min(int(w), 1024)))
        except ValueError as exc:
            raise NotReady(str(exc)) from None
        return Response(data, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=300"})

    @app.get("/web/rig")
    async def rig(who: AsRig) -> dict[str, Any]:
        info = await asyncio.to_thread(daemon.rig)
        last = await asyncio.to_thread(_last_frames, daemon)
        for c in info.get("cameras", []):
            sid, rel = last.get(c.get("serial"), (None, None))
            c["last_frame"] = None if sid is None else thumb_url(sid, rel)
            c["last_frame_shot"] = sid
            c["differs"] = bool(c.get("settings_differences"))
        return info

    @app.get("/web/shots")
    def shot_list(who: AsShots, limit: int = 50) -> dict[str, Any]:
        rows = list_shots(daemon, limit)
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
    def summary(shot_id: str, who: AsSummary) -> dict[str, Any]:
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
            "id": shot_id, "where": info["where"], "kind": info.get("kind", "hair"), "damaged": info.get("damaged"),
            "status": manifest.get("status") or capture.get("state"),
            "state": capture.get("state"), "trigger_time": manifest.get("trigger_time"),
            "cameras_ok": sum(c.get("status") == "ok" for c in cams), "cameras_expected": len(cams),
            "missing": [m["position"] for m in _missing(manifest)], "missing_detail": _missing(manifest),
            "pipeline": latest["state"] if latest is not None else "deferred" if info.get("deferred") else None,
            "pipeline_job": latest, "pipeline_error": None if latest is None else latest.get("error"),
            "pipeline_jobs": [{k: j.get(k) for k in ("id", "stage", "state", "seconds", "attempts", "error", "cancelling")}
                              for j in jobs],
            "pipeline_cancellable": latest is not None and latest["state"] in PENDING_STATES,
            "stages": stages_of(jobs, stages),
            "images": [{"position": c.get("position"), "serial": c.get("serial"), "status": c.get("status"),
                        "error": c.get("error"),
                        "url": file_url(shot_id, c.get("file")) if c.get("status") == "ok" else None,
                        "thumb": thumb_url(shot_id, c.get("file")) if c.get("status") == "ok" else None} for c in cams],
            "cloud_preview": file_url(shot_id, out.cloud_preview), "fit_preview": file_url(shot_id, out.fit_preview),
            "cloud": file_url(shot_id, out.cloud), "report": file_url(shot_id, out.report),
            "exports": [_export_entry(shot_id, folder, f, p) for f, p in out.exports],
            "hair": file_url(shot_id, out.hair), "preview": preview_url(shot_id) if out.hair else None,
            "timings_s": ((manifest.get("capture") or {}).get("timings_s")) or {},
            "history": capture.get("history") or [],
            "decision": decision, "decision_word": decision_word(decision),
        }  # fmt: skip

    @app.get("/web/wire-log")
    def wire_log(who: AsWireLog) -> dict[str, Any]:
        return {"devices": wire_devices(daemon.devices.trigger)}

    @app.get("/web/faults")
    def faults(who: AsFaults, after: int = 0) -> dict[str, Any]:
        out = []
        for ev in daemon.events.since(max(0, after)):
            text = _fault_text(ev.kind, ev.data)
            if text is not None:
                out.append({"id": ev.id, "kind": ev.kind, "time": ev.time, "text": text})
        return {"events": out, "last_event_id": daemon.events.last_id}

    @app.get("/web/calibration")
    def calibration_status(who: AsCalibration) -> dict[str, Any]:
        return calibration.status()

    @app.post("/web/calibration", status_code=202)
    def calibration_start(who: AsCalibration) -> JSONResponse:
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
            if isinstance(s, str) and c.get("status") == "ok" and s in want and s not in out and c.get("file"):
                out[s] = (sid, str(c["file"]))
    return out
