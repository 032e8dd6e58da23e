"""The staged pipeline: dataset loading (shoots and plain folders), resuming, and a small end-to-end run."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.colmap_model import Camera, ColmapModel, Image, rotmat_to_qvec, write_model
from recon.dataset import DatasetError, load_dataset
from recon.orient2d import OrientConfig, load_orientation_map
from recon.pipeline import STAGES, PipelineConfig, PipelineError, run_pipeline, stage_config
from recon.segment import SegmentConfig
from recon.shoot import ShootWriter, image_name

W, H = 96, 72
TWO = ("segment", "orient")


def photo(seed: int, w: int = W, h: int = H) -> np.ndarray:
    """``(h, w, 3)`` uint8 BGR: a patch of fine oriented stripes (hair-like) on a smooth, slightly noisy backdrop."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.full((h, w), 150.0) + rng.normal(0, 1.5, (h, w))
    inside = ((xx - w / 2) / (0.3 * w)) ** 2 + ((yy - h / 2) / (0.35 * h)) ** 2 < 1
    a = np.deg2rad(30 + 10 * seed)
    stripes = 60 + 50 * np.cos(2 * np.pi * (-xx * np.sin(a) + yy * np.cos(a)) / 4.0)
    img[inside] = stripes[inside] + rng.normal(0, 3, inside.sum())
    return np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def model_for(names: list[str], *, w: int = W, h: int = H) -> ColmapModel:
    cams, ims = {}, {}
    for i, name in enumerate(names, start=1):
        a = np.deg2rad(15 * (i - 1))
        r = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
        cams[i] = Camera(i, "PINHOLE", w, h, [80.0, 80.0, w / 2, h / 2])
        ims[i] = Image(i, rotmat_to_qvec(r), -r @ np.array([1000 * np.sin(a), 0.0, -1000 * np.cos(a)]), i, name)
    return ColmapModel(cams, ims)


def plain_folder(root: Path, *, n: int = 3, calib: str = "calibration", ext: str = ".png", binary: bool = False) -> Path:
    (root / "images").mkdir(parents=True)
    names = [f"view{i:02d}{ext}" for i in range(n)]
    for i, name in enumerate(names):
        assert cv2.imwrite(str(root / "images" / name), photo(i))
    write_model(root / calib, model_for(names), ext=".bin" if binary else ".txt")
    return root


# ---------------------------------------------------------------------------------------------- datasets
@pytest.mark.parametrize(("calib", "ext", "binary"), [("calibration", ".png", False), ("sparse/0", ".png", True),
                                                      ("sparse/0", ".jpg", False)])
def test_plain_folder_layouts_load_the_same_views(tmp_path: Path, calib: str, ext: str, binary: bool) -> None:
    root = plain_folder(tmp_path / "ds", calib=calib, ext=ext, binary=binary)
    ds = load_dataset(root)
    assert ds.kind == "folder" and ds.dataset_id == "ds" and ds.shoot is None
    assert [v.name for v in ds.views] == [f"view{i:02d}{ext}" for i in range(3)]
    assert ds.calibration_dir == root / calib
    v = ds.views[1]
    assert (v.camera.width, v.camera.height) == (W, H) and v.image.name == v.name and v.plate_path is None
    np.testing.assert_allclose(v.image.centre, [1000 * np.sin(np.deg2rad(15)), 0, -1000 * np.cos(np.deg2rad(15))], atol=1e-9)


def test_plain_folder_tolerates_strays_and_scales_downsized_images(tmp_path: Path) -> None:
    root = plain_folder(tmp_path / "ds")
    assert cv2.imwrite(str(root / "images" / "stray.png"), photo(9))  # not in the model
    (root / "images" / "view02.png").unlink()  # in the model, no file
    half = cv2.resize(photo(0), (W // 2, H // 2))
    assert cv2.imwrite(str(root / "images" / "view00.png"), half)
    ds = load_dataset(root)
    assert [v.name for v in ds.views] == ["view00.png", "view01.png"]
    assert ds.missing == ["image stray.png has no calibration", "calibration image view02.png has no file"]
    cam = ds.views[0].camera
    assert (cam.width, cam.height) == (W // 2, H // 2) and cam.focal == (40.0, 40.0) and cam.principal_point == (W / 4, H / 4)


def test_plain_folder_errors_are_one_line(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"no images \(expected PNG or JPEG files in .*images\)"):
        load_dataset(tmp_path / "empty")
    root = plain_folder(tmp_path / "nocal")
    shutil.rmtree(root / "calibration")
    with pytest.raises(DatasetError, match=r"no calibration \(expected a COLMAP model in calibration/ or sparse/0/"):
        load_dataset(root)
    root = plain_folder(tmp_path / "bad")
    assert cv2.imwrite(str(root / "images" / "view01.png"), photo(1, w=W + 10))
    with pytest.raises(DatasetError) as err:
        load_dataset(root)
    text = str(err.value)
    assert "\n" not in text and f"image view01.png is {W + 10}x{H} but calibration camera 2 is {W}x{H}" in text
    with pytest.raises(DatasetError, match="is not a folder"):
        load_dataset(tmp_path / "absent")


def partial_shoot(root: Path) -> Path:
    """A shoot of three cameras of which the middle one failed (status ``partial``)."""
    w = ShootWriter(root, shoot_id="partial-1", rig_id="rig-t", calibration_ref="c", trigger_time="2026-12-13T10:00:00+00:00")
    names = []
    for i, (pos, serial) in enumerate(((3, "SNA"), (4, "SNB"), (5, "SNC"))):
        names.append(image_name(pos, serial))
        if pos == 4:
            w.add_failed(position=pos, serial=serial, error="timeout")
            continue
        ok, buf = cv2.imencode(".jpg", photo(i), [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert ok
        w.add_image(position=pos, serial=serial, data=buf.tobytes())
    w.write_calibration(model_for(names))
    assert w.finish().status == "partial"
    return root


def test_partial_shoot_gives_the_views_that_fired(tmp_path: Path) -> None:
    ds = load_dataset(partial_shoot(tmp_path / "shoot"))
    assert ds.kind == "shoot" and ds.dataset_id == "partial-1"
    assert [v.name for v in ds.views] == ["pos03_SNA.jpg", "pos05_SNC.jpg"]
    assert [v.position for v in ds.views] == [3, 5] and ds.missing == ["camera pos 4 (SNB): timeout"]
    report = run_pipeline(ds.root, stages=TWO, config=PipelineConfig(workers=2))
    assert report["views"] == 2 and report["left_out"] == ["camera pos 4 (SNB): timeout"]
    assert sorted(p.name for p in (ds.root / "recon" / "views").iterdir()) == [
        "pos03_SNA.mask.png", "pos03_SNA.orient.conf.png", "pos03_SNA.orient.png",
        "pos05_SNC.mask.png", "pos05_SNC.orient.conf.png", "pos05_SNC.orient.png"]


# ---------------------------------------------------------------------------------------------- resuming
def statuses(report: dict) -> dict[str, str]:
    return {k: v["status"] for k, v in report["stages"].items()}


def test_stages_resume_and_rerun_when_their_inputs_or_config_change(tmp_path: Path) -> None:
    root = plain_folder(tmp_path / "ds")
    cfg = PipelineConfig(workers=2)
    seen: list[tuple[str, float, str]] = []
    first = run_pipeline(root, stages=TWO, config=cfg, progress=lambda s, f, m="": seen.append((s, f, m)))
    assert statuses(first) == {"segment": "ran", "orient": "ran"}
    assert first["stages"]["segment"]["info"]["hair_pixels"]["view01.png"] > 500
    assert {s for s, _, _ in seen} == {"segment", "orient"} and seen[-1][1] == 1.0
    for stage in TWO:  # each stage's fraction only grows, up to 1
        fr = [f for s, f, _ in seen if s == stage]
        assert fr == sorted(fr) and fr[-1] == 1.0, (stage, fr)
    omap = load_orientation_map(root / "recon" / "views" / "view00.orient.png")
    assert omap.shape == (H, W) and omap.valid.sum() > 500
    report = json.loads((root / "recon" / "report.json").read_text())
    assert set(report["stages"]) == set(TWO) and report["stages"]["orient"]["seconds"] > 0
    # nothing changed: nothing reruns
    assert statuses(run_pipeline(root, stages=TWO, config=cfg)) == {"segment": "skipped", "orient": "skipped"}
    # a later stage's config: only that stage
    cfg2 = replace(cfg, orient=OrientConfig(iterations=1))
    assert statuses(run_pipeline(root, stages=TWO, config=cfg2)) == {"segment": "skipped", "orient": "ran"}
    # an earlier stage's config: that stage, and the later one because its input (the masks) changed
    cfg3 = replace(cfg2, segment=SegmentConfig(min_texture=3.0))
    assert statuses(run_pipeline(root, stages=TWO, config=cfg3)) == {"segment": "ran", "orient": "ran"}
    # forcing one stage redoes it; identical masks leave the next one alone
    assert statuses(run_pipeline(root, stages=TWO, config=cfg3, force=("segment",))) == {"segment": "forced",
                                                                                          "orient": "skipped"}
    # a changed photo, or a deleted output, reruns what depends on it
    assert cv2.imwrite(str(root / "images" / "view02.png"), photo(7))
    assert statuses(run_pipeline(root, stages=TWO, config=cfg3)) == {"segment": "ran", "orient": "ran"}
    (root / "recon" / "views" / "view01.orient.conf.png").unlink()
    assert statuses(run_pipeline(root, stages=TWO, config=cfg3)) == {"segment": "skipped", "orient": "ran"}


def test_a_stage_record_nested_too_deep_reruns_its_stage(tmp_path: Path) -> None:
    root = plain_folder(tmp_path / "ds")
    cfg = PipelineConfig(workers=2)
    assert statuses(run_pipeline(root, stages=TWO, config=cfg)) == {"segment": "ran", "orient": "ran"}
    (root / "recon" / "stages" / "orient.json").write_text("[" * 100_000 + "]" * 100_000)
    assert statuses(run_pipeline(root, stages=TWO, config=cfg)) == {"segment": "skipped", "orient": "ran"}


class _Stop(Exception):
    pass


def test_a_progress_report_that_raises_stops_the_stage_without_the_remaining_views(tmp_path: Path) -> None:
    # the capture daemon cancels a job by raising from its progress callback: the views not started yet are
    # dropped, nothing of the interrupted stage is recorded, and the next run does the stage again
    root = plain_folder(tmp_path / "ds", n=8)
    reports: list[str] = []

    def progress(stage: str, fraction: float, message: str = "") -> None:
        if message.startswith("view"):
            reports.append(message)
            raise _Stop("cancelled")

    with pytest.raises(_Stop):
        run_pipeline(root, stages=TWO, config=PipelineConfig(workers=1), progress=progress)
    masks = sorted(p.name for p in (root / "recon" / "views").glob("*.mask.png"))
    assert reports == ["view00.png"] and len(masks) < 8, masks
    assert not (root / "recon" / "stages" / "segment.json").exists()
    again = run_pipeline(root, stages=TWO, config=PipelineConfig(workers=1))
    assert statuses(again) == {"segment": "ran", "orient": "ran"}


def test_pipeline_refuses_what_it_cannot_do(tmp_path: Path) -> None:
    root = plain_folder(tmp_path / "ds")
    with pytest.raises(PipelineError, match="unknown stage 'mesh'"):
        run_pipeline(root, stages=("segment", "mesh"))
    with pytest.raises(PipelineError, match="unknown stage 'fitting'"):
        run_pipeline(root, stages=TWO, force=("fitting",))
    with pytest.raises(PipelineError, match="lacks 3 input file"):
        run_pipeline(root, stages=("orient",))
    with pytest.raises(PipelineError, match="has no ground-truth mask"):
        run_pipeline(root, stages=("segment",), config=PipelineConfig(masks="truth"))
    with pytest.raises(PipelineError):
        PipelineConfig(usd=".abc")
    assert [stage_config(PipelineConfig(), s) != {} for s in STAGES] == [True] * len(STAGES)
    # the stereo stage keys on the depth-map settings only; fusion belongs to the cloud stage
    assert "fusion" not in stage_config(PipelineConfig(), "stereo")["mvs"]


def test_the_hairstyle_stage_keys_on_its_nested_setting_groups() -> None:
    """A setting deep in a group (``hairstyle.synthesis.roots.spread``) is part of the hairstyle stage's
    record, under its group's name, and of no other stage's."""
    from hairfit.synthesis import RootConfig

    base = PipelineConfig()
    hs = base.hairstyle
    moved = replace(base, hairstyle=replace(hs, synthesis=replace(hs.synthesis, roots=RootConfig(spread=0.0))))
    record = stage_config(base, "hairstyle")["hairstyle"]
    assert record["synthesis"]["roots"]["spread"] == 60.0 and record["fit"]["threshold"] == 10.0
    json.dumps(record)  # JSON-ready, groups as objects
    assert [stage_config(base, s) != stage_config(moved, s) for s in STAGES] == [s == "hairstyle" for s in STAGES]


# ---------------------------------------------------------------------------------------------- end to end
def synthetic_shoot(out: Path, *, max_angle_deg: float = 40.0, failed: int | None = None) -> Path:
    """A rendered shoot (short straight hair) from the rig's cameras within ``max_angle_deg`` of the front.

    ``failed``: the rig position of a camera that then counts as not having fired (its files removed, the
    manifest's camera ``failed`` and the shoot ``partial``), as the capture daemon records it.
    """
    from studio.head import default_head
    from studio.rig import VirtualRig, make_rig
    from studio.shoot import write_synthetic_shoot
    from studio.styles import generate_style

    full = make_rig(seed=0)
    aim = np.array([0.0, -30.0, 10.0])
    front = [c for c in full.cameras
             if np.degrees(np.arccos((c.centre - aim)[2] / np.linalg.norm(c.centre - aim))) < max_angle_deg]
    strands = generate_style("short_straight", n_strands=4000, seed=0)
    write_synthetic_shoot(out, strands, default_head().mesh(resolution_mm=6.0), seed=0,
                          rig=VirtualRig(full.rig_id, tuple(front)), shoot_id="synthetic-front")
    if failed is not None:
        manifest = json.loads((out / "manifest.json").read_text())
        cam = next(c for c in manifest["cameras"] if c["position"] == failed)
        name = Path(cam["file"]).name
        for p in (out / "images" / name, out / "plates" / name, out / "truth" / "masks" / name.replace(".jpg", ".png"),
                  out / "truth" / "orientation" / name.replace(".jpg", ".png")):
            p.unlink()
        cam.update(status="failed", bytes=None, sha256=None, error="synthetic: no image")
        manifest["status"] = "partial"
        (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


def test_run_shoot_is_the_daemon_entry(tmp_path: Path) -> None:
    """The capture queue calls ``run_shoot(shoot_dir, progress, force=...)``; bad stage names fail before any work."""
    from recon.pipeline import run_shoot

    root = partial_shoot(tmp_path / "shoot")
    seen: list[tuple[str, float, str]] = []
    with pytest.raises(PipelineError, match="unknown stage 'everything'"):
        run_shoot(root, lambda s, f, m="": seen.append((s, f, m)), force=("everything",))
    assert not (root / "recon").exists() and seen == []


def test_export_writes_grooms_with_colour_from_the_photos(tmp_path: Path) -> None:
    """The export stage on hand-made hairstyle outputs: colours sampled, USD and Alembic grooms on the scalp."""
    from hairfit.formats import read_strands, write_strands
    from hairfit.head import scalp_mesh
    from hairfit.mesh import write_mesh
    from hairfit.strands import StrandSet
    from recon.mvs import DepthMap
    from recon.mvs_files import write_depth_map

    root = plain_folder(tmp_path / "ds")
    run_pipeline(root, stages=("segment",), config=PipelineConfig(workers=1))
    ds = load_dataset(root)
    hair_dir = root / "hair"
    hair_dir.mkdir()
    t = np.linspace(0.0, 30.0, 8)
    pts = [np.stack([np.full_like(t, x), 10.0 - t, np.zeros_like(t)], axis=1) for x in np.linspace(-20, 20, 30)]
    write_strands(hair_dir / "hair.hair", StrandSet.from_list(pts))
    write_strands(hair_dir / "cover.hair", StrandSet.from_list(pts[::3]))
    write_mesh(hair_dir / "scalp.ply", scalp_mesh(np.array([0.0, -40.0, 0.0]), 50.0))
    for v in ds.views:  # a flat hair surface at the strands' depth, as the stereo stage would leave it
        px, z = v.image.project(v.camera, np.concatenate(pts))
        depth = np.zeros((v.camera.height, v.camera.width), np.float32)
        ok = np.isfinite(px).all(axis=1)
        c = np.clip(px[ok, 0].astype(int), 0, v.camera.width - 1)
        r = np.clip(px[ok, 1].astype(int), 0, v.camera.height - 1)
        depth[r, c] = z[ok]
        zeros = np.zeros_like(depth)
        write_depth_map(root / "recon" / "views" / f"{v.stem}.depth.npz",
                        DepthMap(v.name, depth, zeros, np.zeros((*depth.shape, 3), np.float32), v.camera, v.image))
    report = run_pipeline(root, stages=("export",), config=PipelineConfig(workers=1))
    info = report["stages"]["export"]["info"]
    assert {"hair.usdc", "hair.abc", "colour.npy", "colour.json"} <= set(info["files"])
    colour = info["hair_colour"]
    assert colour["strands_seen"] > 0.5 and colour["srgb_hex"].startswith("#")
    rgb = np.load(hair_dir / "colour.npy")
    assert rgb.shape == (30, 3) and np.isfinite(rgb).all()
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(hair_dir / "hair.usdc"))
    assert stage.GetPrimAtPath("/Groom/Scalp").IsA(UsdGeom.Mesh)
    st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Groom/Strands")).GetPrimvar("st")
    assert len(st.Get()) == 30
    assert read_strands(hair_dir / "hair.abc").n_strands == 30
    # nothing changed: the export is up to date
    assert statuses(run_pipeline(root, stages=("export",), config=PipelineConfig(workers=1))) == {"export": "skipped"}
