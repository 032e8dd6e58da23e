"""The console's calibration: run a calibration shoot, recover the rig's cameras with ``recon.calibrate``, and
show the reprojection error of every camera.

A run is: one shot through the daemon (the technician has put the calibration target in the booth; the shot
is a ``calibration`` shot — verified and stored like any other, but never queued for the hair pipeline, which
would spend minutes on a picture of a target), then :func:`recon.calibrate.calibrate` on its photos in a
background thread, with its stages (features, matching, mapping, refinement, alignment) as
progress. The metric frame (mm, head-centred, +y up) comes from the camera centres of the *current* rig
calibration used as the surveyed layout: a re-calibration after a camera was nudged keeps the frame, and a
camera that moved by more than ``layout_tolerance_mm`` is reported as a layout outlier. The result is
written to ``<store>/calibrations/<shot id>/`` (COLMAP text model + ``calibration.json``); making it the
rig calibration is a config change (``store.calibration``) and a daemon restart, because the daemon has
no call to swap its calibration while it runs.

Without a run, the page shows the rig calibration's own errors: its ``calibration.json`` record when it has
one, else the errors computed from its ``points3D`` (none when the model has no points).
"""

from __future__ import annotations

import json
import logging
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from recon import calibrate as recon_calibrate
from recon.colmap_model import ColmapModel, read_model, write_model
from recon.shoot import image_name
from ui.web.errors import Busy

__all__ = ["CalibrationRunner", "calibration_rows"]

log = logging.getLogger(__name__)

RECORD = "calibration.json"


def calibration_rows(config: Any, per_camera: dict[str, dict[str, Any]], registered: set[str]) -> list[dict[str, Any]]:
    """One row per rig camera in rig order: image, position, serial, registered, mean error (px), observations."""
    rows = []
    for e in sorted(config.cameras, key=lambda c: c.position):
        name = image_name(e.position, e.serial)
        pc = per_camera.get(name) or {}
        err = pc.get("mean_px")
        rows.append({
            "image": name, "position": e.position, "serial": e.serial,
            "registered": name in registered,
            "mean_error_px": None if err is None or not np.isfinite(err) else float(err),
            "observations": pc.get("observations"),
        })  # fmt: skip
    return rows


def _record_of_model(model: ColmapModel, errors_of: Callable[[ColmapModel], dict[str, np.ndarray]] | None) -> dict[str, Any]:
    """A ``calibration.json``-like record of a bare model: every image registered, errors from its points (if any)."""
    errors = errors_of(model) if errors_of is not None and model.points3D else {}
    per = {}
    for im in model.images.values():
        e = errors.get(im.name, np.zeros(0))
        per[im.name] = {"mean_px": float(e.mean()) if e.size else float("nan"), "observations": int(e.size)}
    allv = np.concatenate(list(errors.values())) if errors else np.zeros(0)
    return {"reprojection_error_px": {"mean": float(allv.mean()) if allv.size else None, "per_camera": per},
            "registered": len(model.images), "images": len(model.images), "points": len(model.points3D), "unregistered": []}


class CalibrationRunner:
    """One calibration at a time for ``daemon`` (see the module docstring); results under ``out_root``.

    ``calibrate`` replaces :func:`recon.calibrate.calibrate` (same signature: ``(image_dir, names, *, layout,
    rig_id, progress) -> CalibrationResult``), e.g. in tests.
    """

    def __init__(self, daemon: Any, config: Any, *, out_root: str | Path, calibrate: Callable[..., Any] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.daemon = daemon
        self.config = config
        self.out_root = Path(out_root)
        self._calibrate = calibrate
        self._clock = clock
        self._lock = threading.Lock()
        self._job: dict[str, Any] | None = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ running
    @property
    def running(self) -> bool:
        with self._lock:
            return self._job is not None and self._job["state"] in ("shooting", "calibrating")

    def start(self) -> dict[str, Any]:
        """Start a calibration shoot now (it runs on); :class:`Busy` while one runs. Returns the job record."""
        fn = self._calibrate or recon_calibrate.calibrate
        with self._lock:
            if self._job is not None and self._job["state"] in ("shooting", "calibrating"):
                raise Busy(f"a calibration is already running (shot {self._job['shot']}, {self._job['state']})")
            shot_id = self.daemon.shoot(kind="calibration")  # DaemonBusy / CalibrationMissing reach the caller
            self._job = {"state": "shooting", "shot": shot_id, "stage": "shot", "fraction": None,
                         "message": f"calibration shoot {shot_id} running", "started_at": self._clock(),
                         "finished_at": None, "out_dir": None, "calibration_id": None}
            job = dict(self._job)
            self._thread = threading.Thread(target=self._run, args=(shot_id, fn), name="web-calibration", daemon=True)
            self._thread.start()
        log.info("calibration shoot %s started from the console", shot_id)
        return job

    def _update(self, **fields: Any) -> None:
        with self._lock:
            if self._job is not None:
                self._job.update(fields)

    def _run(self, shot_id: str, fn: Callable[..., Any]) -> None:
        try:
            timeout = float(self.config.timeouts.shot_s) + 30.0
            result = self.daemon.wait(shot_id, timeout)
            if not result.stored or result.shoot_dir is None:
                raise RuntimeError(f"the calibration shoot stored nothing ({result.state.value}: {result.note or 'no photos'})")
            shoot = Path(result.shoot_dir)
            manifest = json.loads((shoot / "manifest.json").read_text(encoding="utf-8"))
            names = [Path(c["file"]).name for c in manifest["cameras"] if c.get("status") == "ok"]
            self._update(state="calibrating", stage="features", fraction=0.0,
                         message=f"calibrating {len(names)} cameras from shoot {shot_id}")
            layout = self._layout(names)

            def progress(stage: str, fraction: float, message: str = "", /) -> None:
                self._update(stage=str(stage), fraction=float(fraction))

            res = fn(shoot / "images", names, layout=layout, rig_id=self.config.rig_id, progress=progress)
            out = self.out_root / shot_id
            tmp = self.out_root / f".{shot_id}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            write_model(tmp, res.model, ext=".txt")
            report = {**res.report, "source_shoot": {"dir": str(shoot), "shoot_id": shot_id}}
            (tmp / RECORD).write_text(json.dumps(report, indent=2, default=float) + "\n", encoding="utf-8")
            shutil.rmtree(out, ignore_errors=True)
            tmp.rename(out)
            self._update(state="done", stage=None, fraction=1.0, finished_at=self._clock(), out_dir=str(out),
                         calibration_id=res.calibration_id,
                         message=(f"calibration {res.calibration_id}: {len(res.registered)} of {len(names)} cameras "
                                  f"registered, mean reprojection error {res.mean_px:.3f} px; written to {out}"))
            log.info("calibration from shoot %s written to %s", shot_id, out)
        except Exception as exc:  # every failure ends the job with a one-line reason the console shows
            log.warning("calibration from shoot %s failed: %s", shot_id, exc)
            self._update(state="failed", finished_at=self._clock(),
                         message=f"calibration failed: {' '.join(f'{type(exc).__name__}: {exc}'.split())}")

    def _layout(self, names: list[str]) -> recon_calibrate.CameraLayout | None:
        """Camera centres of the current rig calibration as the survey (None without one or with < 3 cameras)."""
        if self.config.calibration_dir is None:
            return None
        try:
            model = read_model(self.config.calibration_dir)
        except (OSError, ValueError) as exc:
            log.warning("no layout for the calibration: the rig calibration is unreadable (%s)", exc)
            return None
        centres = {im.name: im.centre for im in model.images.values() if im.name in set(names)}
        if len(centres) < 3:
            return None
        return recon_calibrate.CameraLayout(self.config.rig_id, centres, source=f"rig calibration {self.config.calibration_dir}")

    def wait(self, timeout_s: float) -> bool:
        """Block until the running calibration (if any) has ended; True when nothing is running."""
        t = self._thread
        if t is not None:
            t.join(timeout_s)
            return not t.is_alive()
        return True

    # ------------------------------------------------------------------ showing
    def _latest_run(self) -> Path | None:
        if not self.out_root.is_dir():
            return None
        runs = [p for p in self.out_root.iterdir() if p.is_dir() and not p.name.startswith(".") and (p / RECORD).is_file()]
        return max(runs, key=lambda p: (p / RECORD).stat().st_mtime_ns) if runs else None

    def _rig_record(self) -> tuple[dict[str, Any] | None, str]:
        d = self.config.calibration_dir
        if d is None:
            return None, "the rig has no calibration (store.calibration in the rig config)"
        d = Path(d)
        rec = d / RECORD
        if rec.is_file():
            try:
                return json.loads(rec.read_text(encoding="utf-8")), f"rig calibration {d}"
            except (OSError, ValueError, RecursionError) as exc:
                log.warning("%s is unreadable (%s); computing the errors from the model", rec, exc)
        try:
            model = read_model(d)
        except (OSError, ValueError) as exc:
            return None, f"the rig calibration {d} is unreadable: {' '.join(str(exc).split())}"
        return _record_of_model(model, recon_calibrate.reprojection_errors), f"rig calibration {d}"

    def status(self) -> dict[str, Any]:
        """What the console's calibration tab shows (the running job, else the latest result, per camera)."""
        with self._lock:
            job = None if self._job is None else dict(self._job)
        latest = self._latest_run()
        record: dict[str, Any] | None = None
        source = ""
        if latest is not None:
            try:
                record = json.loads((latest / RECORD).read_text(encoding="utf-8"))
                source = f"calibration run {latest}"
            except (OSError, ValueError, RecursionError) as exc:
                log.warning("%s is unreadable: %s", latest / RECORD, exc)
        if not isinstance(record, dict):
            record, source = self._rig_record()
        record = record if isinstance(record, dict) else {}
        rep = record.get("reprojection_error_px") or {}
        per = rep.get("per_camera") or {}
        per_norm = {n: {"mean_px": v.get("mean_px"), "observations": v.get("observations")} for n, v in per.items()
                    if isinstance(v, dict)}
        registered = set(per_norm) - set(record.get("unregistered") or [])
        rows = calibration_rows(self.config, per_norm, registered)
        mean = rep.get("mean")
        if job is not None and job["state"] in ("shooting", "calibrating", "failed"):
            message = job["message"]
        elif record:
            n_reg = sum(r["registered"] for r in rows)
            err = "unknown (no 3D points)" if mean is None or not np.isfinite(mean) else f"{mean:.3f} px"
            message = f"{source}: {n_reg} of {len(rows)} cameras registered, mean reprojection error {err}"
        else:
            message = source
        return {
            "running": job is not None and job["state"] in ("shooting", "calibrating"),
            "job": job,
            "source": source,
            "calibration_id": record.get("calibration_id"),
            "rig_calibration": str(self.config.calibration_dir) if self.config.calibration_dir else None,
            "mean_px": None if mean is None or not np.isfinite(mean) else float(mean),
            "layout": (record.get("frame") or {}).get("residual_mm"),
            "cameras": rows,
            "message": message,
        }
