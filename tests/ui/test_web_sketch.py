"""The console's sketch tool in Chromium: strokes drawn over two reference photos, saved and lifted onto the
shoot's cloud, a re-fit, and the accept that alone replaces the shoot's hairstyle.

The mock booth of ``test_web_browser`` (4 replay cameras) with two substitutes: the pipeline writes a real
small ponytail and its sampled cloud (``recon/cloud.ply``), and the re-fit lifts the saved strokes for real
(:func:`ui.web.sketch.lift_for_shoot`) and writes the ponytail plus the lifted strokes as strands, so the
accepted hairstyle is recognisably the re-fit's.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.ui.test_web_browser import CHROMIUM, CONSOLE_TOKEN, STAGES, _launch, _serve

pytestmark = [pytest.mark.hwsim, pytest.mark.slow,
              pytest.mark.skipif(not Path(CHROMIUM).is_file(), reason=f"needs Debian's chromium at {CHROMIUM}")]

TRUTH_STRANDS = 600


def _truth() -> Any:
    from studio.styles import generate_style

    return generate_style("ponytail", n_strands=TRUTH_STRANDS, seed=1)


def ponytail_pipeline(shoot_dir: Path, progress: Callable[..., None], **kw: Any) -> dict[str, Any]:
    """The pipeline's stand-in: a 600-strand ponytail in ``hair/hair.hair`` and its cloud in ``recon/cloud.ply``."""
    from hairfit.cloud import write_cloud
    from hairfit.formats import write_strands
    from studio.cloud_sampler import sample_cloud
    from studio.head import default_head

    for stage in STAGES:
        progress(stage, 0.5, f"substitute pipeline: {stage}")
    truth = _truth()
    (shoot_dir / "recon").mkdir(exist_ok=True)
    write_cloud(shoot_dir / "recon" / "cloud.ply", sample_cloud(truth, default_head(), n_points=30_000, outliers=0.0,
                                                                 rng=1).cloud)
    (shoot_dir / "hair").mkdir(exist_ok=True)
    write_strands(shoot_dir / "hair" / "hair.hair", truth)
    progress("export", 1.0)
    return {"stages": list(STAGES), "substitute": True}


def quick_refit(shoot_dir: Path, strokes_path: Path, out_dir: Path, progress: Callable[[str, float], None]) -> dict:
    """The re-fit's stand-in: the saved strokes lifted for real, written with the ponytail as the candidate."""
    import json

    from hairfit.formats import write_strands
    from hairfit.strands import StrandSet
    from ui.web.sketch import lift_for_shoot

    _, lines = lift_for_shoot(shoot_dir, json.loads(strokes_path.read_text()))
    for stage in ("fitting", "synthesis"):
        progress(stage, 0.5)
        time.sleep(0.3)
    out_dir.mkdir(parents=True, exist_ok=True)
    truth = _truth()
    write_strands(out_dir / "hair.hair", StrandSet.from_list([truth.strand(i) for i in range(truth.n_strands)] + lines))
    return {"strokes": len(lines)}


@pytest.fixture
def served_sketch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, Any]]:
    import ui.web.sketch

    monkeypatch.setattr(ui.web.sketch, "refit_shoot", quick_refit)
    yield from _serve(tmp_path, ponytail_pipeline, n_cameras=4, faults=[])


def _draw(page: Any, figure: Any, rig: Any, strand: np.ndarray) -> None:
    """Drag the mouse along ``strand`` (world mm) as the figure's camera sees it."""
    name = figure.get_attribute("data-view")
    cam = next(c for c in rig.cameras if c.name == name)
    px, depth = cam.image.project(cam.camera, strand)
    ok = np.isfinite(px).all(axis=1) & (depth > 0)
    px = px[ok]
    canvas = figure.locator("canvas")
    box = canvas.bounding_box()
    w, h = canvas.evaluate("c => [c.width, c.height]")
    pts = [(box["x"] + u / w * box["width"], box["y"] + v / h * box["height"]) for u, v in px[::3]]
    page.mouse.move(*pts[0])
    page.mouse.down()
    for p in pts[1:]:
        page.mouse.move(*p, steps=2)
    page.mouse.up()


def test_sketch_refit_accept_replaces_the_result_only_when_accepted(served_sketch: dict[str, Any]) -> None:
    from playwright.sync_api import expect, sync_playwright

    from hairfit.formats import read_strands

    base, daemon, rig = served_sketch["base"], served_sketch["daemon"], served_sketch["rig"]
    shot = daemon.shoot_and_wait(30).shot_id
    daemon.wait_checks(shot, 60)  # a stored shoot joins the pipeline queue after its checks
    assert daemon.queue.wait_idle(60)
    folder = daemon.store.shoots_dir / shot
    before = (folder / "hair" / "hair.hair").read_bytes()
    truth = _truth()
    # strands of the ponytail's tail, where the cameras see the hair: the longest ones
    tails = [truth.strand(int(i)).astype(np.float64) for i in np.argsort(-truth.lengths())[:2]]
    with sync_playwright() as p:
        browser = _launch(p)
        try:
            errors: list[str] = []
            page = browser.new_page(viewport={"width": 1500, "height": 1200})
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(base + "/console")
            page.get_by_test_id("login-password").fill(CONSOLE_TOKEN)
            page.get_by_test_id("login-submit").click()
            page.get_by_test_id("tab-shots").click()
            page.get_by_test_id(f"shot-{shot}").click()
            tool = page.get_by_test_id("shot-sketch")
            expect(tool).to_be_visible()
            views = [page.get_by_test_id(f"sketch-view-{i}") for i in range(2)]
            for v in views:
                expect(v.locator("img")).to_be_visible()
            # nothing to save yet: said plainly
            page.get_by_test_id("sketch-save").click()
            expect(page.get_by_test_id("sketch-status")).to_contain_text("draw at least one stroke")
            for v, strand in zip(views, tails, strict=True):
                v.scroll_into_view_if_needed()
                _draw(page, v, rig, strand)
                expect(v).to_have_attribute("data-strokes", "1")
            page.get_by_test_id("sketch-save").click()
            expect(page.get_by_test_id("sketch-status")).to_contain_text("2 stroke(s) lifted to 3D")
            expect(page.get_by_test_id("sketch-3d")).to_have_attribute("data-lifted", "2")
            assert (folder / "sketch" / "strokes.json").is_file()
            page.get_by_test_id("sketch-refit").click()
            expect(page.get_by_test_id("sketch-accept")).to_be_visible(timeout=30_000)
            expect(page.get_by_test_id("sketch-candidate")).to_have_attribute("data-strands", str(TRUTH_STRANDS + 2))
            # re-fitted but not accepted: the shoot's hairstyle is the one it had
            assert (folder / "hair" / "hair.hair").read_bytes() == before
            page.screenshot(path=str(served_sketch["shots"] / "console-sketch.png"), full_page=True)
            page.get_by_test_id("sketch-accept").click()
            expect(tool).to_have_attribute("data-accepted", "true")
            expect(page.get_by_test_id("sketch-status")).to_contain_text("accepted")
            assert read_strands(folder / "hair" / "hair.hair").n_strands == TRUTH_STRANDS + 2
            assert (folder / "sketch" / "previous" / "hair.hair").read_bytes() == before
            # the daemon's later runs of the shoot keep the accepted sketch
            assert (folder / "sketch" / "accepted.strokes.json").read_bytes() == (folder / "sketch" / "strokes.json").read_bytes()
            # the lifted strokes lie on the hair they were drawn over (its visible surface), about as long as drawn
            from scipy.spatial import cKDTree

            lifted = read_strands(folder / "hair" / "hair.hair")
            hair = cKDTree(truth.points.astype(np.float64))
            for k, strand in enumerate(tails):
                line = lifted.strand(TRUTH_STRANDS + k).astype(np.float64)
                assert np.median(hair.query(line)[0]) < 3.0, k
                drawn = float(np.linalg.norm(np.diff(strand, axis=0), axis=1).sum())
                assert 0.5 * drawn < lifted.lengths()[TRUTH_STRANDS + k] < 2.0 * drawn, k
            expect(page.get_by_test_id("sketch-accept")).to_be_hidden()
            assert errors == [], errors
        finally:
            browser.close()
