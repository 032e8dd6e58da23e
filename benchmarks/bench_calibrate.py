"""Benchmark: calibrate the full 66-camera virtual rig from photos of the calibration target (pycolmap, CPU).

Renders the synthetic calibration shoot (textured cube in a textured booth, ``studio.calib_target``;
not timed against the budget), runs ``recon.calibrate.calibrate_shoot`` and prints the time of each stage
(features, matching, mapping, refinement, alignment), the registered cameras, the mean reprojection error,
and the pose errors against the rig's truth: directly in the metric frame the layout gave, and after the best
similarity (Umeyama) — the test tolerance is 0.5° and 2 mm. Prints figures only (no assertions).

    .venv/bin/python benchmarks/bench_calibrate.py [--cameras 66] [--features 3000] [--keep DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from recon.calibrate import CalibrationConfig, calibrate_shoot, umeyama
from recon.colmap_model import read_model
from studio.calib_target import write_calibration_shoot

#: issue target for the pose accuracy (after similarity alignment)
MAX_ROTATION_DEG = 0.5
MAX_POSITION_MM = 2.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=66)
    ap.add_argument("--features", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=None, help="write the shoot and calibration here (kept)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-calib-") as tmp:
        root = args.keep or Path(tmp)
        t = time.perf_counter()
        shoot = write_calibration_shoot(root / "shoot", seed=args.seed, n_cameras=args.cameras, exist_ok=True)
        print(f"calibration shoot: {args.cameras} views rendered in {time.perf_counter() - t:.1f} s (not counted)")

        t = time.perf_counter()
        result = calibrate_shoot(shoot, root / "calib", config=CalibrationConfig(max_features=args.features, seed=args.seed))
        total = time.perf_counter() - t
        rep = result.report
        stages = ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in rep["timings_s"].items())
        print(f"calibration: {total:.1f} s ({stages}); {rep['pairs_matched']} pairs matched, {rep['points']} points")
        print(f"registered {len(result.registered)} of {rep['images']} cameras; unregistered: {result.unregistered or 'none'}; "
              f"rejected by the layout: {rep['frame'].get('rejected') or 'none'}")
        per_cam = np.array(list(result.per_camera_px.values()))
        print(f"reprojection error: mean {result.mean_px:.3f} px, worst camera {per_cam.max():.3f} px")

        model = read_model(root / "calib")
        truth = read_model(shoot / "truth" / "calibration")
        names = [n for n in result.registered if n in truth.names()]
        est = [model.image_by_name(n) for n in names]
        tru = [truth.image_by_name(n) for n in names]
        direct = [float(np.linalg.norm(e.centre - x.centre)) for e, x in zip(est, tru, strict=True)]
        s, r, t_ = umeyama(np.stack([e.centre for e in est]), np.stack([x.centre for x in tru]))
        pos = np.array([np.linalg.norm(s * r @ e.centre + t_ - x.centre) for e, x in zip(est, tru, strict=True)])
        rot = np.array([np.degrees(np.arccos(np.clip((np.trace(e.rotation @ r.T @ x.rotation.T) - 1) / 2, -1, 1)))
                        for e, x in zip(est, tru, strict=True)])
        focal = np.array([abs(model.camera_of(e).focal[0] - truth.camera_of(x).focal[0]) for e, x in zip(est, tru, strict=True)])
        print(f"metric frame from the layout: camera centres within {np.mean(direct):.2f} mm mean, {np.max(direct):.2f} mm max "
              f"(layout survey noise 1 mm per axis); scale {s:.5f} of the truth")
        print(f"after similarity: position error mean {pos.mean():.2f} mm, max {pos.max():.2f} mm "
              f"({pos.max() / MAX_POSITION_MM:.2f} of the {MAX_POSITION_MM} mm tolerance); rotation error mean "
              f"{rot.mean():.3f} deg, max {rot.max():.3f} deg ({rot.max() / MAX_ROTATION_DEG:.2f} of {MAX_ROTATION_DEG} deg)")
        print(f"focal length error: mean {focal.mean():.2f} px, max {focal.max():.2f} px (of ~1740 px)")


if __name__ == "__main__":
    main()
