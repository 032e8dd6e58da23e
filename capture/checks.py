"""Shot checks: within seconds of a shot being stored, name the cameras whose photo will spoil the hairstyle.

A bad photo (a lens focused off the subject, a blown exposure, hair cut off by the frame, a camera knocked
since the calibration) otherwise shows only as a poor hairstyle minutes later, after the subject has left.
:class:`ShotChecker` runs after the shoot is committed (never before: a check can never keep a shot from being
stored), one camera per worker thread, on the working-size photos (half of it where the measure allows), and
records what it found beside the shoot: ``checks.json`` (every measure, the thresholds) and a summary in the
manifest's ``capture.checks`` (both written atomically: a reader sees the manifest before or after, never a
part; the shoot was already whole before either). Per camera:

* **focus** — the hair's sharpness: over the hair (the texture cue of :mod:`recon.segment`, dilated) the
  energy of the finest band (the photo minus its 1 px Gaussian) over that of the next band (1 px minus 3 px
  Gaussian), as an amplitude ratio. A lens focused off the subject loses the fine band before the coarse
  one, so the ratio drops whatever the hair's colour or contrast. It is judged against the camera's own
  recent shots (the median of the last ``history`` that passed), or, on a camera's first shot, against the
  median of its ``neighbours`` nearest cameras of the rig (they see the same hair from nearly the same side).
  Fails below ``focus_min`` of that reference.
* **exposure** — clipped pixels of the hair: the share at or above 250 in any channel (blown highlights) or
  at most 5 in every channel (crushed shadows). Fails above ``highlights_max`` / ``shadows_max``. (The hair's
  median brightness against its neighbours' is recorded too, ``stops``, but not judged: it varies ±1.5 stops
  between the views of a healthy rig, as the lights fall on the hair from each side.)
* **coverage** — the hair mask touching the frame: the share of any edge's band (``edge_band_px``) that is
  hair, above ``edge_hair_max``, means hair cut off there; a hair area below ``hair_min`` of the neighbours'
  median means a camera that should see hair sees none (not judged on a camera out of focus: its texture
  is gone with its focus; nor on a badly exposed one, whose clipped skin and backdrop read as hair).
* **drift** — the camera moved since the calibration: ORB features of the photo matched against the
  camera's reference photo (the calibration shoot's image of it, else its first shot in this session),
  a RANSAC homography between them (a camera turned about its centre moves every point by one homography,
  near or far), and the median displacement of the matched inliers, in working-size px (and the angle it
  makes at the camera's focal length). Fails above ``drift_max_px``; a failure asks for a recalibration.
  It needs the static booth to dominate the matches (a backdrop with some texture, or fiducials): on a bare
  backdrop with a moving subject it reads the subject's motion, and with too few matches it is not judged.

Each failure has a plain-words message naming the camera by rig position ("camera 12 is out of focus"). The
thresholds are measured (``benchmarks/bench_checks.py``, figures in ``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

import contextvars
import datetime as _dt
import json
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from capture.files import PRIVATE, Privacy
from capture.store import atomic_write_json
from recon.colmap_model import ColmapModel
from recon.shoot import MANIFEST_NAME, image_name

__all__ = ["CHECKS_FILE", "CHECK_KINDS", "CameraChecks", "CheckConfig", "ShotChecker", "ShotChecks", "check_photo"]

log = logging.getLogger(__name__)

CHECKS_FILE = "checks.json"
CHECK_KINDS = ("focus", "exposure", "coverage", "drift")
_FORMAT = "hairbooth-checks"


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds of the shot checks (measured: module docstring).

    Attributes:
        focus_min: sharpness ratio below this share of the camera's reference fails focus.
        highlights_max, shadows_max: shares of the hair's pixels blown white / crushed black that fail exposure.
        edge_hair_max: share of one frame edge's band that is hair above which the hair is cut off there.
        hair_min: hair area below this share of the neighbours' median: the camera sees no hair.
        drift_max_px: median displacement from the reference photo (working-size px) above which the camera moved.
        edge_band_px: width (working-size px) of the band along each frame edge.
        neighbours: how many nearest rig cameras make a camera's reference on its first shot; only those seeing the
            head from within ``neighbour_max_deg`` of its own direction count (a sparse rig has none: its
            cameras' first shots are not judged on focus and hair area).
        history: how many of a camera's recent passed shots make its own focus reference.
        workers: checker threads (cameras checked in parallel; 0: one per CPU core).
        min_matches: fewer RANSAC inliers than this and drift is not judged.
    """

    focus_min: float = 0.7
    highlights_max: float = 0.25
    shadows_max: float = 0.25
    edge_hair_max: float = 0.05
    hair_min: float = 0.1
    drift_max_px: float = 3.0
    edge_band_px: int = 8
    neighbours: int = 6
    neighbour_max_deg: float = 40.0
    history: int = 5
    workers: int = 0
    min_matches: int = 20


# ---------------------------------------------------------------------------------------------- one photo
@dataclass
class _Reference:
    """A camera's drift reference: its half-size grey photo's ORB keypoints (px) and descriptors."""

    source: str
    points: np.ndarray
    descriptors: np.ndarray | None


def _orb(grey: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    import cv2

    orb = cv2.ORB_create(nfeatures=1000, fastThreshold=10)  # type: ignore[attr-defined]
    kps, desc = orb.detectAndCompute(grey, None)
    pts = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
    return pts, desc


#: a hair blob is at least this many px (half size) from its middle to its edge; booth lines are 1-2 px
_MIN_HAIR_HALF_WIDTH_PX = 4.0


def _hair_mask(half: np.ndarray) -> np.ndarray:
    """A quick hair mask of a half-size BGR photo: the texture cue's sure and probable hair (no GrabCut)."""
    import cv2

    from recon.segment import hair_cues

    cues = hair_cues(half)
    mask = np.isin(cues.labels, (cv2.GC_FGD, cv2.GC_PR_FGD)).astype(np.uint8)
    # the hair is one or a few thick blobs; booth lines (a pole, a seam) read as texture too but stay thin
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return mask.astype(bool)
    depth = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    thick = np.zeros(n, np.float32)
    np.maximum.at(thick, lab.ravel().astype(np.intp), depth.ravel())
    areas = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    keep = thick >= _MIN_HAIR_HALF_WIDTH_PX
    keep[0] = False
    if keep.any():
        keep &= areas >= 0.2 * areas[keep].max()
    return np.asarray(keep[lab])


def _drift(grey: np.ndarray, ref: _Reference, config: CheckConfig) -> tuple[float | None, int]:
    """Median inlier displacement (half-size px) from the reference, and the inlier count (None: too few)."""
    import cv2

    pts, desc = _orb(grey)
    if desc is None or ref.descriptors is None or len(pts) < config.min_matches:
        return None, 0
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    pairs = matcher.knnMatch(ref.descriptors, desc, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
    if len(good) < config.min_matches:
        return None, len(good)
    a = ref.points[[m.queryIdx for m in good]]
    b = pts[[m.trainIdx for m in good]]
    H, inl = cv2.findHomography(a, b, cv2.RANSAC, 2.0)
    if H is None or inl is None or int(inl.sum()) < config.min_matches:
        return None, 0 if inl is None else int(inl.sum())
    keep = inl.ravel().astype(bool)
    return float(np.median(np.linalg.norm(b[keep] - a[keep], axis=1))), int(keep.sum())


def check_photo(image: np.ndarray, *, reference: _Reference | None, config: CheckConfig) -> dict[str, Any]:
    """The measures of one working-size BGR photo ``(H, W, 3)`` uint8 (no judgement: :class:`ShotChecker` judges).

    Returns ``sharpness`` (amplitude ratio of the finest band to the next, over the hair), ``hair_fraction``
    (share of the frame that is hair), ``edge_hair`` (per edge, share of its band that is hair), ``highlights``
    / ``shadows`` (shares of the hair clipped white / black), ``brightness`` (median linear luminance of the
    hair, 0-1), and with a reference ``drift_px`` (working px) and ``drift_matches``."""
    import cv2

    h, w = image.shape[:2]
    half = cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    hair = _hair_mask(half)
    hair_frac = float(hair.mean())
    band = max(1, config.edge_band_px // 2)
    # the segmentation forces its outer 2 px to non-hair: read the band just inside them
    edge_hair = {"top": hair[2:2 + band], "bottom": hair[-2 - band:-2], "left": hair[:, 2:2 + band],
                 "right": hair[:, -2 - band:-2]}
    # sharpness over the hair (dilated a little: the strands' edges are where the fine band lives), at full size,
    # on the hair's bounding box only
    region_h = cv2.dilate(hair.astype(np.uint8), np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero(region_h)
    if len(ys) >= 500:  # >= 2000 working px of hair
        y0, y1, x0, x1 = 2 * int(ys.min()), 2 * int(ys.max() + 1), 2 * int(xs.min()), 2 * int(xs.max() + 1)
        grey = cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY).astype(np.float32)
        region = cv2.resize(region_h[ys.min():ys.max() + 1, xs.min():xs.max() + 1], (x1 - x0, y1 - y0),
                            interpolation=cv2.INTER_NEAREST).astype(bool)
    else:  # little hair found (blurred away, or none): the frame's most detailed tenth
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
        region = None
    g1 = cv2.GaussianBlur(grey, (0, 0), 1.0)
    g3 = cv2.GaussianBlur(grey, (0, 0), 3.0)
    fine, mid = (grey - g1) ** 2, (g1 - g3) ** 2
    if region is None:
        region = mid >= np.percentile(mid, 90)
    sharp = float(math.sqrt(float(fine[region].mean()) / max(float(mid[region].mean()), 1e-9)))
    # exposure of the hair: clipped shares and its median linear luminance
    hair_h = hair
    pix = half[hair_h] if hair_h.sum() >= 50 else half[h // 8: 3 * h // 8, w // 8: 3 * w // 8].reshape(-1, 3)
    highlights = float((pix.max(axis=1) >= 250).mean())
    shadows = float((pix.max(axis=1) <= 5).mean())
    luma = (0.114 * pix[:, 0] + 0.587 * pix[:, 1] + 0.299 * pix[:, 2]) / 255.0
    bright = float(np.median(np.power(luma, 2.2)))
    out: dict[str, Any] = {"sharpness": round(sharp, 4), "hair_fraction": round(hair_frac, 4),
                           "edge_hair": {k: round(float(v.mean()), 4) for k, v in edge_hair.items()},
                           "highlights": round(highlights, 4), "shadows": round(shadows, 4),
                           "brightness": round(bright, 5)}
    if reference is not None:
        d, n = _drift(cv2.cvtColor(half, cv2.COLOR_BGR2GRAY), reference, config)
        out["drift_px"] = None if d is None else round(2.0 * d, 2)
        out["drift_matches"] = n
        out["drift_reference"] = reference.source
    return out


def _cpu_s() -> float:
    import resource

    u = resource.getrusage(resource.RUSAGE_SELF)
    return float(u.ru_utime + u.ru_stime)


def _serial_of(name: str) -> str | None:
    """``posNN_SERIAL.jpg`` → ``SERIAL`` (None for another name)."""
    stem = Path(name).stem
    head, _, serial = stem.partition("_")
    return serial if head.startswith("pos") and serial else None


# ---------------------------------------------------------------------------------------------- results
@dataclass
class CameraChecks:
    """One camera's measures and verdicts: ``failed`` maps a check kind to its message."""

    serial: str
    position: int
    measures: dict[str, Any]
    failed: dict[str, str] = field(default_factory=dict)
    not_judged: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class ShotChecks:
    """The checks of one stored shot."""

    shot_id: str
    cameras: dict[str, CameraChecks]
    seconds: float
    at: str
    thresholds: dict[str, Any]
    cpu_s: float = 0.0  # CPU seconds of the whole process meanwhile (the checks, mostly)

    @property
    def failures(self) -> list[dict[str, Any]]:
        """Every failure, by rig position: ``{"serial", "position", "check", "message"}``."""
        out = []
        for c in sorted(self.cameras.values(), key=lambda c: c.position):
            for kind in CHECK_KINDS:
                if kind in c.failed:
                    out.append({"serial": c.serial, "position": c.position, "check": kind, "message": c.failed[kind]})
        return out

    @property
    def ok(self) -> bool:
        return not self.failures

    @property
    def recalibrate(self) -> bool:
        return any(f["check"] == "drift" for f in self.failures)

    def summary(self) -> dict[str, Any]:
        """What the manifest, the event and the booth carry: verdicts and messages, not the measures."""
        fails = self.failures
        reason = "; ".join(f["message"] for f in fails[:3]) + (f"; and {len(fails) - 3} more" if len(fails) > 3 else "")
        return {"file": CHECKS_FILE, "at": self.at, "seconds": round(self.seconds, 3), "cpu_s": round(self.cpu_s, 3),
                "ok": not fails,
                "failures": fails, "recalibrate": self.recalibrate, "retake": bool(fails), "reason": reason}

    def to_json(self) -> dict[str, Any]:
        return {"format": _FORMAT, "version": 1, "shot": self.shot_id, **self.summary(), "thresholds": self.thresholds,
                "cameras": {s: c.to_json() for s, c in self.cameras.items()}}


# ---------------------------------------------------------------------------------------------- the checker
class ShotChecker:
    """Checks stored shoots of one rig (module docstring); keeps each camera's recent sharpness and drift reference.

    ``model``: the rig calibration (camera centres for neighbours, image sizes); ``reference_dir``: a folder of
    the calibration shoot's photos (``images/`` named as the rig names them), or None; ``store_shoots``: the
    store's ``shoots/`` folder, whose recent ``checks.json`` seed each camera's own history.
    """

    def __init__(self, model: ColmapModel, *, config: CheckConfig = CheckConfig(), reference_dir: Path | None = None,
                 store_shoots: Path | None = None, privacy: Privacy = PRIVATE, clock: Callable[[], float] = time.time) -> None:
        self.model = model
        self.config = config
        self.reference_dir = reference_dir
        self.privacy = privacy
        self._clock = clock
        self._lock = threading.Lock()
        self._sharpness: dict[str, deque[float]] = {}
        self._references: dict[str, _Reference] = {}
        self._centres: dict[str, np.ndarray] = {}
        for im in model.images.values():
            self._centres[im.name] = np.asarray(im.centre, dtype=np.float64)
        if store_shoots is not None:
            self._seed_history(store_shoots)

    def _seed_history(self, shoots: Path) -> None:
        try:
            folders = sorted((p for p in shoots.iterdir() if (p / CHECKS_FILE).is_file()), key=lambda p: p.name)
        except OSError:
            return
        for folder in folders[-self.config.history:]:
            try:
                data = json.loads((folder / CHECKS_FILE).read_text(encoding="utf-8"))
                for serial, c in data["cameras"].items():
                    if "focus" not in c.get("failed", {}) and isinstance(c["measures"].get("sharpness"), float):
                        self._remember(serial, float(c["measures"]["sharpness"]))
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                log.warning("checks: %s unreadable; not used as history", folder / CHECKS_FILE)

    def _remember(self, serial: str, sharpness: float) -> None:
        self._sharpness.setdefault(serial, deque(maxlen=self.config.history)).append(sharpness)

    def _reference(self, serial: str, name: str, image: np.ndarray) -> _Reference | None:
        """The camera's drift reference (made once); None on its first shot without a calibration photo (this
        photo becomes the reference then)."""
        import cv2

        with self._lock:
            ref = self._references.get(serial)
        if ref is not None:
            return ref
        from recon.imagefile import imread

        source, img = "first shot", None
        if self.reference_dir is not None and (self.reference_dir / name).is_file():
            try:
                img = imread(self.reference_dir / name, cv2.IMREAD_COLOR, size=(image.shape[1], image.shape[0]))
                source = "calibration"
            except ValueError:
                img = None
        use = img if img is not None else image
        h, w = use.shape[:2]
        pts, desc = _orb(cv2.cvtColor(cv2.resize(use, (w // 2, h // 2), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2GRAY))
        ref = _Reference(source, pts, desc)
        with self._lock:
            self._references.setdefault(serial, ref)
        return ref if img is not None else None

    def prepare(self) -> int:
        """Make every calibrated camera's drift reference from the calibration photos now (the daemon does it as it
        starts, so a shot's checks only measure); returns how many were made."""
        import cv2

        from recon.imagefile import imread

        if self.reference_dir is None:
            return 0
        made = 0
        for im in self.model.images.values():
            serial = _serial_of(im.name)
            if serial is None or serial in self._references or not (self.reference_dir / im.name).is_file():
                continue
            cal = self.model.cameras.get(im.camera_id)
            try:
                img = imread(self.reference_dir / im.name, cv2.IMREAD_COLOR,
                             size=None if cal is None else (int(cal.width), int(cal.height)))
            except ValueError:
                continue
            if img is not None:
                self._reference(serial, im.name, img)
                made += 1
        return made

    def _neighbours(self, name: str, names: Iterable[str]) -> list[str]:
        c = self._centres.get(name)
        others = [n for n in names if n != name and n in self._centres]
        if c is None:
            return others
        others.sort(key=lambda n: float(np.linalg.norm(self._centres[n] - c)))
        # comparable: seeing the head from nearly the same side (the angle at the head centre, the world origin)
        cos_max = math.cos(math.radians(self.config.neighbour_max_deg))

        def cos(n: str) -> float:
            a, b = c, self._centres[n]
            return float(a @ b / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-9))

        return [n for n in others[: self.config.neighbours] if cos(n) >= cos_max]

    def check(self, shot_id: str, shoot_dir: Path, *, write: bool = True) -> ShotChecks:
        """Check every stored camera of the shoot in ``shoot_dir``; with ``write`` record the result beside it."""
        import cv2

        from recon.imagefile import imread
        from recon.parallel import one_cv2_thread_per_worker

        t0, cpu0 = time.monotonic(), _cpu_s()
        manifest = json.loads((shoot_dir / MANIFEST_NAME).read_text(encoding="utf-8"))
        cams = [c for c in manifest["cameras"] if c.get("status") == "ok"]
        sizes: dict[str, tuple[int, int] | None] = {}
        for c in cams:
            name = image_name(int(c["position"]), str(c["serial"]))
            try:
                im = self.model.image_by_name(name)
                cal = self.model.cameras[im.camera_id]
                sizes[c["serial"]] = (int(cal.width), int(cal.height))
            except KeyError:
                sizes[c["serial"]] = None

        def one(c: Mapping[str, Any]) -> tuple[str, dict[str, Any] | None, str | None]:
            serial, name = str(c["serial"]), image_name(int(c["position"]), str(c["serial"]))
            try:
                img = imread(shoot_dir / str(c["file"]), cv2.IMREAD_COLOR, size=sizes[serial])
                if img is None:
                    return serial, None, "its photo does not read"
                return serial, check_photo(img, reference=self._reference(serial, name, img), config=self.config), None
            except (OSError, ValueError, cv2.error) as exc:
                return serial, None, f"its photo could not be checked ({exc})"

        workers = max(1, min(self.config.workers or (os.cpu_count() or 1), len(cams)))
        with one_cv2_thread_per_worker(workers), ThreadPoolExecutor(max_workers=workers, thread_name_prefix="checks") as pool:
            measured = list(pool.map(lambda c: contextvars.copy_context().run(one, c), cams))
        by_serial = {c["serial"]: c for c in cams}
        names = {s: image_name(int(c["position"]), s) for s, c in by_serial.items()}
        measures = {s: m for s, m, _ in measured if m is not None}
        results: dict[str, CameraChecks] = {}
        with self._lock:
            for serial, m, why in measured:
                pos = int(by_serial[serial]["position"])
                if m is None:
                    results[serial] = CameraChecks(serial, pos, {}, not_judged=dict.fromkeys(CHECK_KINDS, why or ""))
                    continue
                near_names = set(self._neighbours(names[serial], names.values()))
                near = [s for s in by_serial if names[s] in near_names and s in measures]
                results[serial] = self._judge(serial, pos, m, [measures[s] for s in near])
            for serial, r in results.items():
                if "sharpness" in r.measures and "focus" not in r.failed and "focus" not in r.not_judged:
                    self._remember(serial, float(r.measures["sharpness"]))
        out = ShotChecks(shot_id, results, time.monotonic() - t0, _dt.datetime.fromtimestamp(self._clock(), _dt.UTC).isoformat(),
                         asdict(self.config), cpu_s=_cpu_s() - cpu0)
        if write:
            self.write(out, shoot_dir)
        for f in out.failures:
            log.warning("shot %s: %s", shot_id, f["message"])
        log.info("shot %s checked in %.2f s: %s", shot_id, out.seconds, "ok" if out.ok else f"{len(out.failures)} problem(s)")
        return out

    def _judge(self, serial: str, pos: int, m: dict[str, Any], near: list[dict[str, Any]]) -> CameraChecks:
        """Verdicts of one camera from its measures and its neighbours' (lock held)."""
        cfg = self.config
        r = CameraChecks(serial, pos, m)
        cam = f"camera {pos}"
        own = self._sharpness.get(serial)
        if own:
            ref, ref_src = float(np.median(list(own))), "its recent shots"
        elif near:
            ref, ref_src = float(np.median([n["sharpness"] for n in near])), "its neighbours"
        else:
            ref, ref_src = math.nan, ""
        m["focus_reference"] = None if math.isnan(ref) else round(ref, 4)
        if math.isnan(ref) or ref <= 0:
            r.not_judged["focus"] = "no reference sharpness (no earlier shot, no comparable neighbour)"
        else:
            m["focus_ratio"] = round(m["sharpness"] / ref, 3)
            if m["focus_ratio"] < cfg.focus_min:
                r.failed["focus"] = (f"{cam} is out of focus (the hair is {m['focus_ratio']:.0%} as sharp as in "
                                     f"{ref_src})")
        if near and m["brightness"] > 0:
            ref_b = float(np.median([n["brightness"] for n in near]))
            m["stops"] = round(math.log2(m["brightness"] / ref_b), 2) if ref_b > 0 else None
        if m["highlights"] > cfg.highlights_max:
            r.failed["exposure"] = f"{cam} is overexposed ({m['highlights']:.0%} of its hair blown white)"
        elif m["shadows"] > cfg.shadows_max:
            r.failed["exposure"] = f"{cam} is underexposed ({m['shadows']:.0%} of its hair crushed black)"
        cut = [k for k, v in m["edge_hair"].items() if v > cfg.edge_hair_max]
        if "exposure" in r.failed:  # clipped skin and backdrop read as hair texture: the mask says nothing then
            r.not_judged["coverage"] = "badly exposed: its hair mask cannot be trusted"
        elif cut:
            r.failed["coverage"] = f"{cam} cuts the hair off at its {' and '.join(cut)} edge{'s' if len(cut) > 1 else ''}"
        elif near:
            area = float(np.median([n["hair_fraction"] for n in near]))
            m["hair_ratio"] = round(m["hair_fraction"] / area, 3) if area > 0 else None
            if "focus" in r.failed:
                r.not_judged["coverage"] = "out of focus: its hair texture is gone with its focus"
            elif area > 0 and m["hair_fraction"] < cfg.hair_min * area:
                r.failed["coverage"] = f"{cam} sees no hair (its neighbours do)"
        if "drift_px" not in m:
            r.not_judged["drift"] = "no reference photo yet (this shot is its reference from now on)"
        elif m["drift_px"] is None:
            r.not_judged["drift"] = f"too few features matched its reference ({m['drift_matches']})"
        elif m["drift_px"] > cfg.drift_max_px:
            deg = self._degrees(serial, pos, m["drift_px"])
            m["drift_deg"] = deg
            r.failed["drift"] = (f"{cam} has moved since the calibration (its view is {m['drift_px']:.0f} px off"
                                 + (f", about {deg:.1f}°" if deg is not None else "") + "): recalibrate")
        return r

    def _degrees(self, serial: str, pos: int, px: float) -> float | None:
        try:
            im = self.model.image_by_name(image_name(pos, serial))
        except KeyError:
            return None
        f = float(np.mean(self.model.cameras[im.camera_id].focal))
        return round(math.degrees(math.atan2(px, f)), 2)

    def write(self, checks: ShotChecks, shoot_dir: Path) -> None:
        """``checks.json`` beside the manifest, then the manifest's ``capture.checks`` summary, each atomically."""
        atomic_write_json(shoot_dir / CHECKS_FILE, checks.to_json(), privacy=self.privacy)
        path = shoot_dir / MANIFEST_NAME
        manifest = json.loads(path.read_text(encoding="utf-8"))
        capture = manifest.get("capture") if isinstance(manifest.get("capture"), dict) else {}
        manifest["capture"] = {**capture, "checks": checks.summary()}
        atomic_write_json(path, manifest, privacy=self.privacy)
