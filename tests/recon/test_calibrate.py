"""Rig calibration: the similarity and layout maths, the synthetic target, calibration files, and pycolmap end to end."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.calibrate import (
    CALIBRATION_FILE,
    CalibrationConfig,
    CalibrationError,
    CameraLayout,
    calibrate_shoot,
    calibration_id,
    drop_images,
    install_calibration,
    load_calibration,
    neighbour_pairs,
    read_layout,
    reprojection_errors,
    robust_similarity,
    transform_model,
    umeyama,
    write_layout,
)
from recon.colmap_model import Camera, ColmapModel, Image, Point3D, qvec_to_rotmat, read_model, write_model
from recon.errors import ReconError, ShootError
from recon.shoot import ShootWriter, load_shoot
from studio.calib_target import CalibTarget, TargetScene, pixel_rays, render_target, write_calibration_shoot
from studio.rig import VirtualRig, make_rig


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return qvec_to_rotmat(q / np.linalg.norm(q))


# ---------------------------------------------------------------------------------------------- similarity
def test_umeyama_recovers_an_exact_similarity(rng) -> None:
    src = rng.normal(size=(20, 3)) * 3.0
    r, s, t = random_rotation(rng), 340.0, np.array([10.0, -30.0, 5.0])
    s_est, r_est, t_est = umeyama(src, s * src @ r.T + t)
    assert s_est == pytest.approx(s, rel=1e-12)
    np.testing.assert_allclose(r_est, r, atol=1e-12)
    np.testing.assert_allclose(t_est, t, atol=1e-9)
    with pytest.raises(CalibrationError):
        umeyama(src[:2], src[:2])


def test_robust_similarity_leaves_out_a_moved_camera(rng) -> None:
    src = rng.normal(size=(30, 3))
    r, s, t = random_rotation(rng), 1200.0, np.array([0.0, -30.0, 10.0])
    dst = s * src @ r.T + t + rng.normal(scale=0.5, size=(30, 3))
    dst[7] += [80.0, 0.0, 0.0]  # knocked out of place
    s_est, r_est, _, inlier = robust_similarity(src, dst, tolerance=10.0)
    assert not inlier[7] and inlier.sum() == 29
    assert s_est == pytest.approx(s, rel=2e-3)
    angle = np.degrees(np.arccos(np.clip((np.trace(r_est @ r.T) - 1) / 2, -1, 1)))
    assert angle < 0.1


def _model_with_points(rig: VirtualRig, rng: np.random.Generator, n: int = 200) -> ColmapModel:
    """The rig's model with points near the head observed exactly by every camera that sees them."""
    model = rig.colmap_model()
    xyz = rng.uniform(-120, 120, size=(n, 3))
    obs: dict[int, list] = {iid: [] for iid in model.images}
    points = {}
    for pid, p in enumerate(xyz, start=1):
        track_i, track_k = [], []
        for iid, im in model.images.items():
            px, depth = model.project(im, p[None])
            cam = model.camera_of(im)
            if depth[0] > 0 and 0 <= px[0, 0] < cam.width and 0 <= px[0, 1] < cam.height:
                track_i.append(iid)
                track_k.append(len(obs[iid]))
                obs[iid].append((px[0], pid))
        points[pid] = Point3D(pid, p, (128, 128, 128), 0.0, track_i, track_k)
    images = {}
    for iid, im in model.images.items():
        xys = np.array([o[0] for o in obs[iid]]).reshape(-1, 2)
        ids = np.array([o[1] for o in obs[iid]], dtype=np.int64)
        images[iid] = Image(iid, im.qvec, im.tvec, im.camera_id, im.name, xys, ids)
    return ColmapModel(model.cameras, images, points)


def test_reprojection_errors_and_transform_model(rng) -> None:
    rig = make_rig(seed=3, n_cameras=8)
    model = _model_with_points(rig, rng)
    errs = reprojection_errors(model)
    assert set(errs) == set(model.names()) and all(e.size > 50 and e.max() < 1e-6 for e in errs.values())
    # one keypoint moved by 3-4 px shows up as exactly that error
    im = next(iter(model.images.values()))
    im.xys[0] += [3.0, 4.0]
    assert reprojection_errors(model)[im.name].max() == pytest.approx(5.0, abs=1e-6)
    im.xys[0] -= [3.0, 4.0]
    # a similarity moves cameras and points together: the projections (and errors) stay, centres move
    r, s, t = random_rotation(rng), 0.0025, np.array([1.0, 2.0, 3.0])
    moved = transform_model(model, s, r, t)
    assert all(e.max() < 1e-6 for e in reprojection_errors(moved).values())
    for iid, im in model.images.items():
        np.testing.assert_allclose(moved.images[iid].centre, s * r @ im.centre + t, atol=1e-9)
    # dropping a camera takes its observations out of the tracks and keeps the model consistent
    gone = model.images[2].name
    fewer = drop_images(model, [gone])
    assert gone not in fewer.names() and 2 not in fewer.cameras and fewer.check() == []
    assert all(2 not in p.image_ids and p.image_ids.size >= 2 for p in fewer.points3D.values())
    kept = {pid for im in fewer.images.values() for pid in im.point3D_ids[im.point3D_ids >= 0]}
    assert kept == set(fewer.points3D)


# ---------------------------------------------------------------------------------------------- layout, pairs, ids
def rig_layout(rig: VirtualRig) -> CameraLayout:
    return CameraLayout(rig.rig_id, {c.name: c.centre for c in rig.cameras})


def test_layout_files_round_trip_and_rig_configs_with_centres_serve(tmp_path: Path) -> None:
    rig = make_rig(seed=1, n_cameras=12)
    layout = read_layout(write_layout(tmp_path / "layout.toml", replace(rig_layout(rig), focal_px=1741.5)))
    assert layout.rig_id == rig.rig_id and set(layout.centres) == {c.name for c in rig.cameras}
    assert layout.focal_px == 1741.5
    for c in rig.cameras:
        np.testing.assert_allclose(layout.centres[c.name], c.centre, atol=1e-3)
    # a rig configuration (a [cameras] table, [[camera]] entries by position and serial) that carries centres
    text = rig.toml() + "".join(f"\n[[camera]]\nposition = {90 + i}\nserial = \"SNX{i}\"\ncentre_mm = [{i}, 0, 1000]\n"
                                for i in range(3))
    (tmp_path / "rig.toml").write_text(text)
    assert sorted(read_layout(tmp_path / "rig.toml").centres) == ["pos90_SNX0.jpg", "pos91_SNX1.jpg", "pos92_SNX2.jpg"]
    (tmp_path / "bad.toml").write_text('rig_id = "r"\n[[cameras]]\nimage = "a.jpg"\ncentre_mm = [1, 2]\n')
    with pytest.raises(CalibrationError, match=r"cameras\[0\]\.centre_mm must be three numbers"):
        read_layout(tmp_path / "bad.toml")
    (tmp_path / "few.toml").write_text('[[camera]]\nposition = 1\nserial = "SN1"\ncentre_mm = [1, 2, 3]\n')
    with pytest.raises(CalibrationError, match="at least 3 cameras"):
        read_layout(tmp_path / "few.toml")
    for depth in (70, 100_000):  # nested beyond the bound, or beyond what the parser's recursion allows
        (tmp_path / "deep.toml").write_text('[[camera]]\nimage = "a.jpg"\ncentre_mm = ' + "[" * depth + "]" * depth + "\n")
        with pytest.raises(CalibrationError, match=r"deep\.toml: nested deeper than 64 levels"):
            read_layout(tmp_path / "deep.toml")


def test_neighbour_pairs_follow_the_viewing_directions() -> None:
    rig = make_rig(seed=0)
    layout = rig_layout(rig)
    names = [c.name for c in rig.cameras]
    every = neighbour_pairs(names, None, max_angle_deg=60.0)
    near = neighbour_pairs(names, layout, max_angle_deg=60.0)
    assert len(every) == 66 * 65 // 2 and 200 < len(near) < len(every) // 2
    centre = np.zeros(3)
    for a, b in near:
        da, db = layout.centres[a] - centre, layout.centres[b] - centre
        assert np.degrees(np.arccos(da @ db / np.linalg.norm(da) / np.linalg.norm(db))) < 60.0
    # a camera the layout does not place is tried against every other one
    extra = neighbour_pairs([*names[:5], "stranger.jpg"], layout, max_angle_deg=30.0)
    assert sum("stranger.jpg" in p for p in extra) == 5


def test_calibration_id_names_the_rig_and_the_model() -> None:
    model = make_rig(seed=0, n_cameras=6).colmap_model()
    cid = calibration_id(model, "booth-a")
    assert cid.startswith("booth-a@") and len(cid) == len("booth-a@") + 12
    assert calibration_id(model, "booth-a") == cid
    moved = transform_model(model, 1.0, np.eye(3), np.array([0.0, 0.0, 1.0]))
    assert calibration_id(moved, "booth-a") != cid


def test_config_is_validated() -> None:
    for bad in ({"camera_model": "FISHEYE9"}, {"max_features": 10}, {"pairing": "random"}, {"neighbour_angle_deg": 0},
                {"focal_px": -1.0}, {"min_registered": 1}):
        with pytest.raises(CalibrationError):
            CalibrationConfig(**bad)


# ---------------------------------------------------------------------------------------------- shoots reference a calibration
def _shoot(root: Path, rig: VirtualRig, *, ref: str, size: tuple[int, int] | None = None) -> Path:
    w = ShootWriter(root, shoot_id="s1", rig_id=rig.rig_id, calibration_ref=ref, trigger_time="2026-12-13T10:00:00+00:00")
    for c in rig.cameras:
        wh = size or (c.camera.width, c.camera.height)
        _ok, buf = cv2.imencode(".jpg", np.full((wh[1], wh[0], 3), 90, np.uint8))
        w.add_image(position=c.position, serial=c.serial, data=buf.tobytes())
    w.finish()
    return root


def _calibration_dir(tmp_path: Path, rig: VirtualRig) -> Path:
    d = tmp_path / "calib"
    write_model(d, rig.colmap_model())
    cid = calibration_id(rig.colmap_model(), rig.rig_id)
    (d / CALIBRATION_FILE).write_text(json.dumps({"calibration_id": cid, "rig_id": rig.rig_id}))
    return d


def test_installed_calibration_must_match_the_manifest_ref(tmp_path: Path) -> None:
    rig = make_rig(seed=0, n_cameras=3)
    calib = _calibration_dir(tmp_path, rig)
    ref, model, record = load_calibration(calib)
    assert record["rig_id"] == rig.rig_id and len(model.images) == 3
    good = _shoot(tmp_path / "good", rig, ref=ref)
    assert install_calibration(calib, good / "calibration") == ref
    assert load_shoot(good).manifest.calibration_ref == ref
    stale = _shoot(tmp_path / "stale", rig, ref="booth@000000000000")
    install_calibration(calib, stale / "calibration")
    with pytest.raises(ShootError) as err:
        load_shoot(stale)
    assert err.value.problems == [f"calibration is {ref!r} but the manifest's calibration ref is 'booth@000000000000'"]


def test_binary_calibration_is_accepted_and_every_mismatch_listed_once(tmp_path: Path) -> None:
    rig = make_rig(seed=0, n_cameras=4)
    root = _shoot(tmp_path / "bin", rig, ref="any")
    write_model(root / "calibration", rig.colmap_model(), ext=".bin")
    assert len(load_shoot(root).cameras) == 4
    # now: images half the size, one calibration image renamed, one camera of an unsupported model
    bad = _shoot(tmp_path / "bad", rig, ref="any", size=(432, 648))
    model = rig.colmap_model()
    first = model.images[1]
    model.images[1] = Image(1, first.qvec, first.tvec, 1, "pos01_SNRENAMED.jpg")
    model.cameras[2] = Camera(2, "OPENCV_FISHEYE", 864, 1296, np.zeros(8) + 1.0)
    write_model(bad / "calibration", model, ext=".bin")
    with pytest.raises(ShootError) as err:
        load_shoot(bad)
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"shoot {bad}: ")
    assert f"calibration has no image named {rig.cameras[0].name}" in text
    assert "calibration image pos01_SNRENAMED.jpg is not a camera of the manifest" in text
    assert "calibration camera 2 is OPENCV_FISHEYE" in text
    for c in rig.cameras[1:]:
        assert (f"image images/{c.name} is 432x648 px: neither the calibration's 864x1296 nor a whole multiple of it "
                f"(calibration camera {c.position})") in text


def test_calibrate_shoot_needs_images(tmp_path: Path) -> None:
    (tmp_path / "empty" / "images").mkdir(parents=True)
    with pytest.raises(ReconError, match="no PNG or JPEG images"):
        calibrate_shoot(tmp_path / "empty", tmp_path / "out")
    with pytest.raises(ShootError, match="images is missing"):
        calibrate_shoot(tmp_path / "nothing", tmp_path / "out")


# ---------------------------------------------------------------------------------------------- the synthetic target
def test_target_rays_go_through_the_pixel_centres_even_with_distortion() -> None:
    rig = make_rig(seed=2, n_cameras=1)
    im = rig.cameras[0].image
    cam = Camera(1, "OPENCV", 40, 30, [60.0, 61.0, 19.7, 15.2, -0.12, 0.03, 0.002, -0.001])
    origin, dirs = pixel_rays(cam, Image(1, im.qvec, im.tvec, 1, "a.jpg"))
    assert dirs.shape == (1200, 3) and dirs.dtype == np.float32
    px, depth = Image(1, im.qvec, im.tvec, 1, "a.jpg").project(cam, origin + 900.0 * dirs.astype(np.float64))
    cols, rows = np.meshgrid(np.arange(40) + 0.5, np.arange(30) + 0.5)
    np.testing.assert_allclose(px, np.stack([cols.ravel(), rows.ravel()], axis=1), atol=2e-3)
    assert (depth > 0).all()


def test_target_photos_are_deterministic_and_textured() -> None:
    target = CalibTarget(cube_texel=2.0, room_texel=8.0)
    rig = make_rig(seed=0, n_cameras=2)
    cam = rig.cameras[0]
    small = Camera(1, "PINHOLE", 108, 162, cam.camera.params / np.array([8, 8, 8, 8]))
    image = Image(1, cam.image.qvec, cam.image.tvec, 1, cam.name)
    a = render_target(TargetScene(target, seed=5), small, image, rng=np.random.default_rng(0))
    b = render_target(TargetScene(target, seed=5), small, image, rng=np.random.default_rng(0))
    c = render_target(TargetScene(target, seed=6), small, image, rng=np.random.default_rng(0))
    assert a.shape == (162, 108, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    grey = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(float)
    assert grey.std() > 25  # rich texture everywhere, for SIFT
    # the rig looks at the cube
    px, _ = image.project(small, np.array([target.cube_centre]))
    assert 0 < px[0, 0] < 108 and 0 < px[0, 1] < 162


# ---------------------------------------------------------------------------------------------- pycolmap end to end
def _rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a @ b.T) - 1) / 2, -1.0, 1.0))))


@pytest.mark.slow
def test_calibration_recovers_the_front_of_the_rig(tmp_path: Path) -> None:
    """The 13 rig cameras within 45 degrees of the front, plus one from behind (it shares no view, so stays out)."""
    full = make_rig(seed=0)
    aim = np.array([0.0, -30.0, 10.0])

    def angle_from_front(c) -> float:
        d = c.centre - aim
        return float(np.degrees(np.arccos(d[2] / np.linalg.norm(d))))
    front = [c for c in full.cameras if angle_from_front(c) < 45.0]
    back = max(full.cameras, key=angle_from_front)
    rig = VirtualRig(full.rig_id, tuple(sorted([*front, back], key=lambda c: c.position)))
    assert 12 <= len(front) <= 14
    shoot = write_calibration_shoot(tmp_path / "shoot", seed=0, rig=rig)
    stages: list[str] = []
    # one pycolmap thread: the mapper is then deterministic in its seed (with several, thread timing on a loaded
    # machine once registered the cameras in a wrong frame)
    result = calibrate_shoot(shoot, tmp_path / "calib", config=CalibrationConfig(max_features=2000, num_threads=1),
                             progress=lambda stage, frac, message="": stages.append(stage) if stage not in stages else None)
    assert stages == ["features", "matching", "mapping", "refinement", "alignment"]
    assert result.unregistered == [back.name]
    assert sorted(result.registered) == sorted(c.name for c in front)
    assert result.mean_px < 0.5 and all(v < 0.8 for v in result.per_camera_px.values())

    model = read_model(tmp_path / "calib")
    assert len(model.images) == len(front) and all(c.model == "OPENCV" for c in model.cameras.values())
    truth = read_model(shoot / "truth" / "calibration")
    est = [model.image_by_name(c.name) for c in front]
    tru = [truth.image_by_name(c.name) for c in front]
    # metric frame straight from the layout: mm, head-centred, +y up, without any further alignment
    direct = np.linalg.norm(np.stack([e.centre - t.centre for e, t in zip(est, tru, strict=True)]), axis=1)
    assert direct.max() < 5.0
    # poses after the best similarity (Umeyama): within 0.5 degrees and 2 mm of the truth
    s, r, t = umeyama(np.stack([e.centre for e in est]), np.stack([x.centre for x in tru]))
    pos = [np.linalg.norm(s * r @ e.centre + t - x.centre) for e, x in zip(est, tru, strict=True)]
    rot = [_rotation_error_deg(e.rotation @ r.T, x.rotation) for e, x in zip(est, tru, strict=True)]
    assert max(pos) < 2.0, pos
    assert max(rot) < 0.5, rot
    rec = json.loads((tmp_path / "calib" / CALIBRATION_FILE).read_text())
    assert rec["calibration_id"] == result.calibration_id and rec["unregistered"] == [back.name]
    assert rec["frame"]["scaled"] and rec["frame"]["rejected"] == []
    assert set(rec["reprojection_error_px"]["per_camera"]) == {c.name for c in front}


def test_a_calibration_record_nested_too_deep_is_a_calibration_error(tmp_path: Path) -> None:
    calib = _calibration_dir(tmp_path, make_rig(seed=0, n_cameras=3))
    for depth in (70, 100_000):
        (calib / CALIBRATION_FILE).write_text("[" * depth + "]" * depth)
        with pytest.raises(CalibrationError, match=r"calibration\.json: nested deeper than 64 levels"):
            load_calibration(calib)
