"""The console's rig map and its empty fault log in Chromium: the calibration's cameras placed around the subject,
coloured by state, a click showing the camera's card; an empty fault log says "no faults"."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.ui.test_web_browser import CHROMIUM, CONSOLE_TOKEN, _launch, _serve, substitute_pipeline
from ui.web.rigmap import camera_places

pytestmark = [pytest.mark.hwsim]


def test_camera_places_match_the_rig_by_serial_then_position() -> None:
    from studio.rig import make_rig

    rig = make_rig(seed=0, n_cameras=4)
    model = rig.colmap_model()
    cams = [{"position": c.position, "serial": c.serial} for c in rig.cameras]
    places = camera_places(model, cams)
    assert [p["position"] for p in places] == [1, 2, 3, 4]
    for p, c in zip(places, rig.cameras, strict=True):
        assert p["serial"] == c.serial and np.allclose(p["centre"], c.image.centre, atol=0.1)
    # without serials: by the position in the image name
    assert [p["position"] for p in camera_places(model, [{"position": c.position} for c in rig.cameras])] == [1, 2, 3, 4]


@pytest.fixture
def served_map(tmp_path: Path) -> Iterator[dict[str, Any]]:
    yield from _serve(tmp_path, substitute_pipeline, n_cameras=4, faults=[])


@pytest.mark.slow
@pytest.mark.skipif(not Path(CHROMIUM).is_file(), reason=f"needs Debian's chromium at {CHROMIUM}")
def test_the_rig_map_places_and_colours_the_cameras_and_an_empty_fault_log_says_so(served_map: dict[str, Any]) -> None:
    from playwright.sync_api import expect, sync_playwright

    base = served_map["base"]
    with sync_playwright() as p:
        browser = _launch(p)
        try:
            errors: list[str] = []
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(base + "/console")
            page.get_by_test_id("login-password").fill(CONSOLE_TOKEN)
            page.get_by_test_id("login-submit").click()
            expect(page.get_by_test_id("rig-map")).to_have_attribute("data-cameras", "4")
            for pos in range(1, 5):
                expect(page.get_by_test_id(f"rig-map-camera-{pos}")).to_have_attribute("data-state", "ready")
            page.get_by_test_id("rig-map-camera-3").locator("circle").click()
            expect(page.get_by_test_id("rig-map-pick")).to_contain_text("camera 3 (")
            expect(page.get_by_test_id("camera-3")).to_have_class("cam picked")
            # the cameras stand around the subject: the dots spread on both sides of the centre of the map
            xs = page.get_by_test_id("rig-map-top").locator("circle[r='7']").evaluate_all(
                "cs => cs.map((c) => Number(c.getAttribute('cx')))")
            assert len(xs) == 4 and min(xs) < 150 < max(xs), xs
            page.get_by_test_id("tab-trigger").click()
            expect(page.get_by_test_id("fault-log")).to_have_text("no faults")
            assert errors == [], errors
        finally:
            browser.close()
