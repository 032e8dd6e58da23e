"""The self-grade (recon.quality): a result that explains the photos scores high, a shifted or turned one lower."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hairfit.strands import StrandSet
from recon.quality import BANDS, QualityView, band_of, grade

K = np.array([[800.0, 0.0, 160.0], [0.0, 800.0, 120.0], [0.0, 0.0, 1.0]])
R = np.eye(3)
T = np.array([0.0, 0.0, 500.0])  # the camera 500 mm in front of the world origin, looking along +z


def _strands(dx: float = 0.0, tilt_deg: float = 0.0) -> StrandSet:
    """40 straight 60 mm strands hanging in the plane z = 0, 1.5 mm apart, moved ``dx`` mm, turned ``tilt_deg``."""
    a = np.radians(tilt_deg)
    d = np.array([np.sin(a), 1.0 * np.cos(a), 0.0])
    pts = []
    for k in range(40):
        root = np.array([-30.0 + 1.5 * k + dx, -30.0, 0.0])
        pts.append(root + np.linspace(0, 60, 31)[:, None] * d)
    return StrandSet.from_counts(np.concatenate(pts), [31] * 40)


def _photo_of(strands: StrandSet) -> QualityView:
    """What a camera sees of ``strands``, drawn independently of recon.quality: the hair mask (each strand's
    projection drawn 3 px wide, then filled between neighbours) and its direction everywhere on it."""
    mask = np.zeros((240, 320), np.uint8)
    angle = np.zeros((240, 320), np.float32)
    pts = np.asarray(strands.points, float)
    off = strands.offsets
    for i in range(len(off) - 1):
        p = pts[off[i]:off[i + 1]] @ R.T + T
        uv = (p @ K.T)[:, :2] / p[:, 2:]
        cv2.polylines(mask, [np.round(uv - 0.5).astype(np.int32)], False, 255, 3)
        d = uv[-1] - uv[0]
        line = np.zeros_like(mask)
        cv2.polylines(line, [np.round(uv - 0.5).astype(np.int32)], False, 255, 3)
        angle[line > 0] = np.mod(np.arctan2(d[1], d[0]), np.pi)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((7, 7), np.uint8))
    return QualityView("v", K, R, T, mask > 0, angle, (mask > 0).astype(np.float32))


def test_a_perfect_reprojection_scores_high() -> None:
    truth = _strands()
    q = grade(truth, [_photo_of(truth)])
    assert q["mask_iou"] > 0.85 and q["orientation"] > 0.98 and q["depth"] is None
    assert q["total"] == q["views"]["v"]["score"] and q["band"] == "good"


@pytest.mark.parametrize(("dx", "tilt"), [(8.0, 0.0), (20.0, 0.0), (0.0, 40.0)])
def test_a_shifted_or_turned_result_scores_lower(dx: float, tilt: float) -> None:
    photo = _photo_of(_strands())
    perfect = grade(_strands(), [photo])
    off = grade(_strands(dx, tilt), [photo])
    assert off["total"] < perfect["total"] - 0.02  # the mask counts a quarter: a shift lowers the total less than a turn
    if tilt:
        assert off["orientation"] < 0.8  # the directions disagree where the strands still cover the hair
    else:
        assert off["mask_iou"] < perfect["mask_iou"] - 0.1 and off["orientation"] > 0.95


def test_depth_agreement_reads_the_stereo() -> None:
    truth = _strands()
    photo = _photo_of(truth)
    photo.depth = np.where(photo.mask, 500.0, 0.0).astype(np.float32)  # the plane z = 0 is 500 mm from the camera
    assert grade(truth, [photo])["depth"] > 0.95
    photo.depth = np.where(photo.mask, 510.0, 0.0).astype(np.float32)
    assert grade(truth, [photo])["depth"] < 0.05


def test_bands_are_ordered() -> None:
    edges = [lo for lo, _ in BANDS]
    assert edges == sorted(edges, reverse=True)
    assert band_of(1.0) == "good" and band_of(edges[-1]) == BANDS[-1][1] and band_of(edges[-1] - 1e-6) == "retake"


@pytest.mark.slow
def test_a_pipeline_folder_grades_its_true_hair_above_a_shifted_one(tmp_path_factory, tmp_path, capsys) -> None:
    """grade_dataset and ``hairbooth eval --shoot``: the shoot's own truth strands, graded against its truth masks
    and orientations laid out as the pipeline's views, beat the same strands moved 10 mm, with no truth given."""
    import shutil

    from hairfit.formats import read_strands, write_strands
    from recon.quality import grade_dataset
    from recon.shoot import encode_orientation, load_shoot
    from tests.capture.test_checks import render_check_shoot
    from ui.cli import main

    root = tmp_path / "shoot"
    shutil.copytree(render_check_shoot(tmp_path_factory), root)
    shoot = load_shoot(root, verify_checksums=False)
    views = root / "recon" / "views"
    views.mkdir(parents=True)
    for cam in shoot.cameras:
        stem = cam.name.rsplit(".", 1)[0]
        mask = shoot.read_mask(cam)
        angle, valid = shoot.read_orientation(cam)
        cv2.imwrite(str(views / f"{stem}.mask.png"), (mask > 0).astype(np.uint8) * 255)
        cv2.imwrite(str(views / f"{stem}.orient.png"), encode_orientation(angle, valid))
        cv2.imwrite(str(views / f"{stem}.orient.conf.png"), valid.astype(np.uint16) * 65535)
    truth = read_strands(root / "truth" / "strands.hair")
    (root / "hair").mkdir()
    write_strands(root / "hair" / "hair.hair", truth)
    good = grade_dataset(root)
    moved = grade_dataset(root, StrandSet(np.asarray(truth.points) + np.float32([10, 0, 0]), truth.offsets))
    assert good["total"] > moved["total"] + 0.05 and len(good["views"]) == 10
    assert main(["eval", "--shoot", str(root)]) == 0
    assert f"quality {good['total']:.3f} ({good['band']})" in capsys.readouterr().out
