"""``hairbooth calibrate SHOOT_DIR --out CALIB_DIR``: the rig's intrinsics and poses from a calibration shoot.

SHOOT_DIR holds photos of a textured target (``images/``; usually ``manifest.json`` and the camera layout
``layout.toml`` with each camera's surveyed ``centre_mm``). COLMAP (pycolmap, in-process) extracts and matches
SIFT features and maps the cameras, one camera model per physical camera; the layout's camera centres then
give mm, the head-centred origin and +y up. CALIB_DIR receives the COLMAP text model (cameras.txt,
images.txt, points3D.txt) and ``calibration.json`` (the calibration id, reprojection errors overall and per
camera, unregistered cameras, the layout fit). Later shoots of the rig reference it: the capture daemon
copies it into each shoot's ``calibration/`` (``recon.calibrate.install_calibration``) and writes the printed
id into the manifest's ``calibration.ref``.

``--synthetic N`` first writes a synthetic calibration shoot (a textured cube in a textured booth, seen by N
cameras of the virtual rig; ``studio.calib_target``) into SHOOT_DIR.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ui.commands import Outcome, add_json_option
from ui.progress import ProgressDisplay


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate the rig from a calibration shoot (COLMAP via pycolmap)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("shoot_dir", type=Path, help="calibration shoot (images/, manifest.json, layout.toml)")
    p.add_argument("--out", type=Path, required=True, help="calibration folder to write (COLMAP text model + calibration.json)")
    p.add_argument("--layout", type=Path, default=None,
                   help="TOML with the surveyed camera centres (centre_mm per camera; default SHOOT_DIR/layout.toml)")
    p.add_argument("--camera-model", default="OPENCV", help="COLMAP camera model of every camera (default OPENCV)")
    p.add_argument("--features", type=int, default=None, help="SIFT features per image (default 3000)")
    p.add_argument("--focal-px", type=float, default=None,
                   help="nominal focal length in pixels (default: the layout's focal_px, else EXIF, else a guess)")
    p.add_argument("--exhaustive", action="store_true", help="match every image pair (default: layout neighbours)")
    p.add_argument("--threads", type=int, default=-1, help="pycolmap threads (default: all cores)")
    p.add_argument("--synthetic", type=int, metavar="N_CAMERAS", default=None,
                   help="first write a synthetic calibration shoot of the virtual rig with N cameras into SHOOT_DIR")
    p.add_argument("--seed", type=int, default=0, help="seed of --synthetic and of COLMAP's RANSAC (default 0)")
    add_json_option(p, "calibration.json")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> Outcome:
    from recon.calibrate import CalibrationConfig, calibrate_shoot

    kw = {} if args.features is None else {"max_features": args.features}
    config = CalibrationConfig(camera_model=args.camera_model, pairing="exhaustive" if args.exhaustive else "layout",
                               focal_px=args.focal_px,
                               num_threads=args.threads, seed=args.seed, **kw)
    with ProgressDisplay() as show:
        if args.synthetic is not None:
            from studio.calib_target import write_calibration_shoot

            show("synthetic", 0.0, f"rendering the target for {args.synthetic} cameras")
            write_calibration_shoot(args.shoot_dir, seed=args.seed, n_cameras=args.synthetic)
            show("synthetic", 1.0)
        result = calibrate_shoot(args.shoot_dir, args.out, layout=args.layout, config=config, progress=show)
    rep = result.report
    if args.json:
        return Outcome(rep)
    frame = rep["frame"]
    print(f"calibration {result.calibration_id}: {len(result.registered)} of {rep['images']} cameras registered, "
          f"{rep['points']} points, mean reprojection error {result.mean_px:.3f} px")
    if frame["scaled"]:
        print(f"metric frame from {frame['layout']}: {frame['cameras_used']} cameras, residual rms "
              f"{frame['residual_mm']['rms']:.2f} mm, max {frame['residual_mm']['max']:.2f} mm")
        if frame["rejected"]:
            what = "dropped" if frame["rejected_dropped"] else "kept"
            print(f"registered far from their surveyed place ({what}): {', '.join(frame['rejected'])}")
    else:
        print("no camera layout: the model is in COLMAP's arbitrary frame and units (not mm)")
    print("per camera (mean reprojection error, observations):")
    for name, e in rep["reprojection_error_px"]["per_camera"].items():
        print(f"  {name:<24} {e['mean_px']:.3f} px  {e['observations']:6d}")
    if result.unregistered:
        print(f"not registered ({len(result.unregistered)}): {', '.join(result.unregistered)}")
    print(args.out)
    return Outcome(rep)
