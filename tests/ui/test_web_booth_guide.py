"""The booth guides the person in the chair (src/boothguide.js): a 3-2-1 countdown before the cameras fire, the
pipeline's stages in plain words only (never a file name, whatever the pipeline's messages say), a bar weighted
by the stages' times with the time left, and the result's hair turning beside the photo; plus the captured hair
colour of the result (:func:`ui.web.results.hair_colour`)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from ui.web.results import hair_colour


def test_the_captured_hair_colour_is_the_median_under_the_mask(tmp_path: Path) -> None:
    (tmp_path / "images").mkdir()
    (tmp_path / "recon" / "views").mkdir(parents=True)
    img = np.full((60, 80, 3), (200, 200, 200), np.uint8)
    img[:30] = (30, 60, 120)  # BGR: a brown
    cv2.imwrite(str(tmp_path / "images" / "cam1.png"), img)
    assert hair_colour(tmp_path, "images/cam1.png") is None  # no mask yet
    mask = np.zeros((30, 40), np.uint8)  # half size: resized to the photo
    mask[:15] = 255
    cv2.imwrite(str(tmp_path / "recon" / "views" / "cam1.mask.png"), mask)
    assert hair_colour(tmp_path, "images/cam1.png") == [120, 60, 30]
    mask[:] = 0
    cv2.imwrite(str(tmp_path / "recon" / "views" / "cam1.mask.png"), mask)
    assert hair_colour(tmp_path, "images/cam1.png") is None  # no hair under the mask


def slow_pipeline(shoot_dir: Path, progress: Callable[..., None], **kw: Any) -> dict[str, Any]:
    """A stand-in pipeline whose messages name files (as the real one's per-view progress does)."""
    from hairfit.formats import write_strands
    from studio.styles import generate_style
    from tests.ui.test_web_browser import STAGES

    for stage in STAGES:
        for f in (0.0, 0.5):
            progress(stage, f, f"{stage}: pos0{int(2 * f) + 1}_SN912548.jpg")
            time.sleep(0.4)
    strands = generate_style("wavy", n_strands=600, seed=0)
    (shoot_dir / "hair").mkdir(exist_ok=True)
    write_strands(shoot_dir / "hair" / "hair.hair", strands)
    return {"stages": list(STAGES)}


@pytest.fixture
def served_guide(tmp_path: Path) -> Iterator[dict[str, Any]]:
    from tests.ui.test_web_browser import _serve

    yield from _serve(tmp_path, slow_pipeline, n_cameras=4, faults=[])


@pytest.mark.hwsim
@pytest.mark.slow
def test_countdown_plain_stages_time_left_and_a_turning_result(served_guide: dict[str, Any]) -> None:
    from playwright.sync_api import expect, sync_playwright

    from tests.ui.test_web_browser import CHROMIUM, TIMELINE_JS, _launch, _pair

    if not Path(CHROMIUM).is_file():
        pytest.skip(f"needs Debian's chromium at {CHROMIUM}")
    base = served_guide["base"]
    with sync_playwright() as p:
        browser = _launch(p)
        try:
            errors: list[str] = []
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.add_init_script("""
window.__seen = { counts: [], notes: [], left: [], stages: [] };
new MutationObserver(() => {
  const c = document.getElementById('countdown-number');
  if (c && c.dataset.count && window.__seen.counts.at(-1) !== c.dataset.count) window.__seen.counts.push(c.dataset.count);
  for (const [id, key] of [['progress-note', 'notes'], ['time-left', 'left'], ['stage', 'stages']]) {
    const el = document.getElementById(id);
    if (el && el.textContent && window.__seen[key].at(-1) !== el.textContent) window.__seen[key].push(el.textContent);
  }
}).observe(document, { subtree: true, attributes: true, childList: true, characterData: true });
""" + TIMELINE_JS)
            _pair(page, base)
            page.get_by_test_id("shoot-button").click()
            expect(page.get_by_test_id("booth")).to_have_attribute("data-result", "shown", timeout=60_000)
            seen = page.evaluate("window.__seen")
            phases = [t[1] for t in page.evaluate("window.__timeline") if t[0] == "phase"]
            assert phases.index("get-ready") < phases.index("progress"), phases
            assert seen["counts"][:3] == ["3", "2", "1"], seen["counts"]
            words = " ".join(seen["notes"] + seen["stages"])
            assert ".jpg" not in words and "_SN" not in words, words
            assert "Growing every strand" in words
            assert any("left" in t or "almost done" in t for t in seen["left"]), seen["left"]
            expect(page.get_by_test_id("hair-view")).to_have_attribute("data-turning", "true")
            expect(page.get_by_test_id("reference-photo")).to_be_visible()
            expect(page.get_by_test_id("keep-button")).to_be_visible()
            expect(page.get_by_test_id("retake-result-button")).to_be_visible()
            assert errors == [], errors
        finally:
            browser.close()
