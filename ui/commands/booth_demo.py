"""``hairbooth demo --out DIR``: the main job — one button press in a mock booth, to a finished hairstyle.

1. A synthetic subject photographed by the virtual rig (``hairbooth synth shoot``): ``DIR/subject/``, the
   recorded shoot the mock booth replays (rendered once per style/seed/cameras/strands, then reused).
2. The capture daemon on the mock rig: the real daemon, trigger adapter and camera worker code, with replay
   cameras serving the recorded frames behind a simulated trigger (shutter lag, per-bus transfer).
3. The button: one shot — fire, collect, verify, store in ``DIR/store/`` — queued for the pipeline.
4. The pipeline in the daemon's worker (segment → orient → stereo → cloud → hairstyle → export), its progress
   printed as it goes; then the hairstyle is evaluated against the subject's ground truth.

The hairstyle folder (``.hair``, ``.usdc``, ``.data``, ``.ply``, preview) is printed as the LAST line; the
exit status is 1 when the shot stored nothing or the pipeline failed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ui.commands import Outcome, add_json_option, follow_job
from ui.progress import ProgressDisplay

#: What identifies a rendered subject: a folder rendered with other values is rendered again.
_SUBJECT_KEYS = ("style", "seed", "cameras", "subject_strands")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("demo", help="the main job: a mock booth shot of a synthetic subject -> pipeline -> hairstyle",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    p.add_argument("--style", default="wavy", help="the subject's hairstyle (hairbooth synth styles)")
    p.add_argument("--seed", type=int, default=0, help="seed of the subject, the rig and the pipeline (default 0)")
    p.add_argument("--cameras", type=int, default=66, help="cameras of the virtual rig (default 66)")
    p.add_argument("--subject-strands", type=int, default=30_000, help="strands of the subject's true hair")
    p.add_argument("--fault", action="append", default=[], metavar="KIND:CAMERA",
                   help="inject a rig fault, e.g. drop:37 (repeatable; the pipeline runs on the cameras that delivered)")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds to wait for the pipeline (default 3600)")
    add_json_option(p, "the hair folder, the evaluation and the timings")
    p.set_defaults(func=run)


def _subject(out: Path, args: argparse.Namespace) -> Path:
    """The recorded shoot of the synthetic subject, rendered unless an identical one is already there."""
    from studio.head import default_head
    from studio.shoot import write_synthetic_shoot
    from studio.styles import generate_style

    folder = out / "subject"
    want = {"style": args.style, "seed": args.seed, "cameras": args.cameras, "subject_strands": args.subject_strands}
    stamp = out / "subject.json"
    if (folder / "manifest.json").is_file() and stamp.is_file():
        try:
            have = json.loads(stamp.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            have = {}
        if all(have.get(k) == want[k] for k in _SUBJECT_KEYS):
            print(f"[1/4] subject: reusing {folder} ({args.cameras} views of {args.style!r})", flush=True)
            return folder
    print(f"[1/4] subject: {args.style!r}, {args.subject_strands} strands, photographed by {args.cameras} cameras", flush=True)
    t0 = time.perf_counter()
    strands = generate_style(args.style, n_strands=args.subject_strands, seed=args.seed)
    stamp.unlink(missing_ok=True)  # a half-rendered folder is never taken for a finished one
    write_synthetic_shoot(folder, strands, default_head().mesh(resolution_mm=6.0), seed=args.seed, n_cameras=args.cameras,
                          exist_ok=True, shoot_id=f"synthetic-{args.style}-seed{args.seed}")
    stamp.write_text(json.dumps(want) + "\n", encoding="utf-8")
    print(f"      rendered in {time.perf_counter() - t0:.0f} s", flush=True)
    return folder


def run(args: argparse.Namespace) -> int | Outcome:
    from capture.errors import CaptureError
    from hairfit.formats import read_strands
    from hairfit.metrics import evaluate, format_report
    from ui.wiring import build_daemon, mock_config

    if args.cameras < 4:
        raise CaptureError(f"--cameras must be at least 4 for stereo, got {args.cameras}")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    subject = _subject(out, args)

    print(f"[2/4] mock booth: {args.cameras} replay cameras on a simulated trigger, store {out / 'store'}", flush=True)
    cfg = mock_config(subject, out / "store")
    daemon = build_daemon(cfg, faults=args.fault, pipeline_worker=True)
    hair_dir: Path | None = None
    try:
        daemon.start()
        for rec in daemon.devices.health(refresh=False):
            if not rec.ok:
                print(f"      rig: {rec.device}: {rec.cause or rec.state}", file=sys.stderr)
        print("[3/4] the button: fire, collect, verify, store", flush=True)
        result = daemon.shoot_and_wait(float(cfg.timeouts.shot_s) + 60.0)
        print(f"      shot {result.shot_id}: {result.state.value} ({result.status or 'nothing stored'})"
              f"{f'; {len(result.missing)} camera(s) missing' if result.missing else ''}", flush=True)
        for serial, why in result.missing.items():
            print(f"      camera {cfg.camera_by_serial(serial).position} ({serial}): {why}", flush=True)
        if not result.stored or result.shoot_dir is None:
            return 1
        checks = daemon.wait_checks(result.shot_id, 60.0)  # the shoot is queued once its checks have run
        for f in (checks or {}).get("failures", []):
            print(f"      checks: {f['message']}", flush=True)
        print("[4/4] pipeline: segment, orient, stereo, cloud, hairstyle, export", flush=True)
        with ProgressDisplay() as show:
            job = follow_job(daemon.queue, result.shot_id, args.timeout, show)
        if job is None or job.state != "done":
            state = "not started" if job is None else job.state
            detail = (job.error if job is not None and job.error else f"still running after {args.timeout:g} s")
            print(f"pipeline {state}: {detail}", file=sys.stderr)
            return 1
        hair_dir = Path(result.shoot_dir) / "hair"
        report = job.report or {}
    finally:
        daemon.stop()

    truth = subject / "truth" / "strands.hair"
    hair = hair_dir / "hair.hair"
    metrics = evaluate(read_strands(hair), read_strands(truth))
    (hair_dir / "evaluation.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    print(format_report(metrics))
    stages = report.get("stages") if isinstance(report, dict) else None
    if isinstance(stages, dict):
        times = ", ".join(f"{name} {s.get('seconds', 0):.0f} s" for name, s in stages.items() if isinstance(s, dict))
        print(f"pipeline stages: {times}")
    total_s = time.perf_counter() - t_start
    print(f"whole job {total_s:.0f} s; evaluation against the truth in {hair_dir / 'evaluation.json'}")
    print(hair_dir)
    return Outcome({"shot": result.shot_id, "hair_dir": str(hair_dir), "hair": str(hair), "evaluation": metrics,
                    "pipeline": report, "total_s": round(total_s, 2)})
