"""The booth page and the technician console in a real browser (Playwright driving Debian's Chromium).

The daemon is the real one on the mock rig (``ui.wiring``: replay cameras serving a recorded 66-camera shoot
on the simulated gpiod trigger), served by uvicorn on a free localhost port in a thread, with
``ui.web.server.create_web_app``. Headless Chromium draws WebGL with SwiftShader.

**The pipeline is substituted.** The real one (images → cloud → strands → fitting → synthesis) takes minutes;
here the queue runs :func:`substitute_pipeline`, which reports progress through seven named stages and writes
a real small hairstyle — ``studio.styles.generate_style`` strands, written with
``hairfit.formats.write_strands`` into ``SHOOT/hair/hair.hair`` — so the booth's 3D view draws genuine strands.
What is under test is everything around it: the event stream, the pages, the sessions, the result endpoints.

Screenshots of both pages go to ``out/screenshots/`` under the repository root when ``HAIRBOOTH_SCREENSHOTS`` is
set (for a person to look at), else to the test's tmp_path.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

#: recon.pipeline.STAGES (the substitute pipeline reports the real pipeline's stage names)
STAGES = ("segment", "orient", "stereo", "cloud", "hairstyle", "export")


CHROMIUM = "/usr/bin/chromium"
ROOT = Path(__file__).resolve().parents[2]
BUNDLES = [ROOT / "ui" / "web" / "static" / "dist" / f"{n}.js" for n in ("booth", "console")]
CONSOLE_TOKEN, BOOTH_TOKEN = "console-token-for-the-browser-test", "booth-token-for-the-browser-test-" + "x" * 10
BATTERY_LOW, DROPPED = 12, 37

pytestmark = [pytest.mark.hwsim, pytest.mark.slow,
              pytest.mark.skipif(not Path(CHROMIUM).is_file(), reason=f"needs Debian's chromium at {CHROMIUM}")]

# every change of a step's or stage's state, the frame counter and the page phase, in order (the test reads it back)
TIMELINE_JS = """
window.__timeline = [];
new MutationObserver((muts) => {
  for (const m of muts) {
    const el = m.target.nodeType === 1 ? m.target : m.target.parentElement;
    if (!el) continue;
    if (m.type === 'attributes' && m.attributeName === 'data-state' && (el.dataset.step || el.dataset.stage)) {
      window.__timeline.push([el.dataset.step ? 'step' : 'stage', el.dataset.step || el.dataset.stage, el.dataset.state]);
    } else if (m.type === 'attributes' && m.attributeName === 'data-phase') {
      window.__timeline.push(['phase', el.dataset.phase]);
    } else if (m.type === 'childList' && el.id === 'frame-count') {
      window.__timeline.push(['frames', el.textContent]);
    }
  }
}).observe(document, { subtree: true, attributes: true, attributeFilter: ['data-state', 'data-phase'], childList: true });
"""


def substitute_pipeline(shoot_dir: Path, progress: Callable[..., None], **kw: Any) -> dict[str, Any]:
    """Stands in for ``recon.pipeline.run_shoot`` (minutes of work) in this browser test: progress through its
    :data:`STAGES`, then a real 600-strand ``wavy`` hairstyle from the synthetic studio into ``hair/hair.hair``,
    with a captured colour per strand (``hair/colour.npy``) and the studio's head (``hair/head.ply``)."""
    from hairfit.formats import write_strands
    from hairfit.mesh import write_mesh
    from studio.head import default_head
    from studio.styles import generate_style

    for stage in STAGES[:-1]:
        for f in (0.0, 0.5, 1.0):
            progress(stage, f, f"substitute pipeline: {stage}")
            time.sleep(0.08)
    progress("export", 0.0, "growing the test hairstyle")
    strands = generate_style("wavy", n_strands=600, seed=0)
    (shoot_dir / "hair").mkdir(exist_ok=True)
    write_strands(shoot_dir / "hair" / "hair.hair", strands)
    np.save(shoot_dir / "hair" / "colour.npy", np.tile(np.float32([[0.35, 0.12, 0.04]]), (strands.n_strands, 1)))
    write_mesh(shoot_dir / "hair" / "head.ply", default_head().mesh(resolution_mm=8.0))
    progress("export", 1.0)
    return {"stages": list(STAGES), "strands": strands.n_strands, "substitute": True}


def _photo(cam: Any) -> bytes:
    """A cheap stand-in photo (864×1296): a mannequin head projected through the camera, face marks where it sees them."""
    from studio.rig import IMAGE_HEIGHT, IMAGE_WIDTH

    img = np.full((IMAGE_HEIGHT, IMAGE_WIDTH, 3), (196, 200, 204), np.uint8)
    pts = np.array([[0.0, 0, 0], [0, -180, -10], [-35, 15, 82], [35, 15, 82], [0, -18, 96], [0, -55, 80]])
    px, depth = cam.image.project(cam.camera, pts)
    fx = float(cam.camera.params[0])
    head_r = int(fx * 100 / depth[0])
    c = tuple(int(v) for v in px[0])
    cv2.ellipse(img, tuple(int(v) for v in px[1]), (int(fx * 190 / depth[1]), int(fx * 90 / depth[1])), 0, 0, 360,
                (150, 110, 70), -1)
    cv2.circle(img, c, head_r, (120, 150, 200), -1)
    if cam.image.centre[2] > 0:  # the face is at +z: seen from the front half only
        for k, r in ((2, 8), (3, 8), (4, 6)):
            cv2.circle(img, tuple(int(v) for v in px[k]), int(fx * r / depth[k]), (40, 40, 40), -1)
        mouth = (int(fx * 20 / depth[5]), int(fx * 6 / depth[5]))
        cv2.ellipse(img, tuple(int(v) for v in px[5]), mouth, 0, 0, 180, (40, 40, 120), 3)
    cv2.putText(img, f"camera {cam.position}", (30, 90), cv2.FONT_HERSHEY_SIMPLEX, 2.2, (30, 30, 30), 5, cv2.LINE_AA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return buf.tobytes()


def recorded_shoot(folder: Path, n_cameras: int = 66) -> tuple[Path, Any]:
    """A recorded shoot of ``n_cameras`` (recon.shoot layout) with the virtual rig's calibration; returns (folder, rig)."""
    from recon.shoot import ShootWriter
    from studio.rig import make_rig

    rig = make_rig(seed=0, n_cameras=n_cameras)
    w = ShootWriter(folder, shoot_id="browser-recorded", rig_id=rig.rig_id, calibration_ref=f"{rig.rig_id}:colmap",
                    trigger_time=dt.datetime(2026, 1, 1, 9, 0, tzinfo=dt.UTC))
    w.write_calibration(rig.colmap_model())
    for cam in rig.cameras:
        w.add_image(position=cam.position, serial=cam.serial, data=_photo(cam))
    w.finish()
    return folder, rig


def frontal_name(rig: Any) -> str:
    """Independently of ui.web: the camera whose sight line to the head points most along -z."""
    aim = np.array([0.0, -30.0, 10.0])
    z = [((aim - c.centre) / np.linalg.norm(aim - c.centre))[2] for c in rig.cameras]
    return rig.cameras[int(np.argmin(z))].name


@pytest.fixture
def served(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """The mock booth (camera 12 with a low battery) behind uvicorn on a free port; everything stopped after."""
    yield from _serve(tmp_path, substitute_pipeline, n_cameras=66, faults=[f"battery-low:{BATTERY_LOW}"])


def _serve(tmp_path: Path, pipeline: Callable[..., dict[str, Any]], *, n_cameras: int, faults: list[str],
           booth_shots_per_minute: int | None = None, max_queued_jobs: int | None = None) -> Iterator[dict[str, Any]]:
    """A mock booth of ``n_cameras`` replay cameras running ``pipeline``, behind uvicorn on a free port (a generator:
    the fixtures yield from it, and everything is stopped after); ``booth_shots_per_minute`` and
    ``max_queued_jobs`` replace the config's."""
    import uvicorn

    from ui.web.server import create_web_app
    from ui.wiring import build_daemon, mock_config

    missing = [str(b) for b in BUNDLES if not b.is_file()]
    assert not missing, f"page bundles not built: {missing} (run `make .make/web`)"
    shoot, rig = recorded_shoot(tmp_path / "recorded", n_cameras)
    cfg = mock_config(shoot, tmp_path / "store", booth_token=BOOTH_TOKEN, console_token=CONSOLE_TOKEN)
    if booth_shots_per_minute is not None:
        cfg = cfg.model_copy(update={"api": cfg.api.model_copy(update={"booth_shots_per_minute": booth_shots_per_minute})})
    if max_queued_jobs is not None:
        cfg = cfg.model_copy(update={"pipeline": cfg.pipeline.model_copy(update={"max_queued_jobs": max_queued_jobs})})
    daemon = build_daemon(cfg, faults=faults, pipeline=pipeline)
    daemon.start()
    server = uvicorn.Server(uvicorn.Config(create_web_app(daemon, cfg, keepalive_s=5.0), host="127.0.0.1", port=0,
                                           log_level="warning", lifespan="off", timeout_graceful_shutdown=2))
    thread = threading.Thread(target=server.run, name="test-uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 15
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "uvicorn did not start"
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    shots = ROOT / "out" / "screenshots" if os.environ.get("HAIRBOOTH_SCREENSHOTS") else tmp_path / "screenshots"
    shots.mkdir(parents=True, exist_ok=True)
    try:
        yield {"base": f"http://127.0.0.1:{port}", "daemon": daemon, "config": cfg, "rig": rig, "shots": shots}
    finally:
        daemon.events.close()  # ends the event streams, or uvicorn waits for them
        server.should_exit = True
        thread.join(15)
        daemon.stop()
    assert not thread.is_alive()


def _launch(p: Any) -> Any:
    return p.chromium.launch(executable_path=CHROMIUM, args=[
        "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run"])


def _hair_pixels(png: bytes) -> tuple[float, np.ndarray]:
    """Share of strand-coloured pixels (brown: red well above blue; the background is white and the mannequin
    head blue-grey), and the decoded BGR image."""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)
    b, r = img[..., 0], img[..., 2]
    return float(((r - b > 25) & (r < 250)).mean()), img


def _images_loaded(area: Any, timeout_s: float = 20.0) -> None:
    """Wait until every <img> in ``area`` has loaded (the thumbnails are made on request)."""
    deadline = time.monotonic() + timeout_s
    while not area.locator("img").evaluate_all("imgs => imgs.every((i) => i.complete && i.naturalWidth > 0)"):
        assert time.monotonic() < deadline, "thumbnails did not load"
        time.sleep(0.1)


def _pair(page: Any, base: str, code: str = BOOTH_TOKEN) -> None:
    """Pair the kiosk's browser as a technician does once: the "not paired" page, the code (or the booth token)."""
    from playwright.sync_api import expect

    page.goto(base + "/")
    expect(page.get_by_test_id("not-paired")).to_be_visible()
    page.get_by_test_id("pair-code").fill(code)
    page.get_by_test_id("pair-submit").click()
    expect(page.get_by_test_id("booth")).to_have_attribute("data-phase", "idle")


def _steps(timeline: list[list[Any]], kind: str, name: str) -> list[str]:
    return [t[2] for t in timeline if t[0] == kind and t[1] == name]


def test_booth_shot_to_3d_result_console_with_faults_and_refused_requests(served: dict[str, Any]) -> None:
    from playwright.sync_api import expect, sync_playwright

    base, daemon, shots = served["base"], served["daemon"], served["shots"]
    want_ref = frontal_name(served["rig"])
    with sync_playwright() as p:
        browser = _launch(p)
        try:
            # ---------------------------------------------------------------- booth: press, follow, see the strands
            booth = browser.new_page(viewport={"width": 1280, "height": 900})
            booth.add_init_script(TIMELINE_JS)
            errors: list[str] = []
            booth.on("pageerror", lambda e: errors.append(str(e)))
            _pair(booth, base)
            booth.get_by_test_id("shoot-button").click()
            expect(booth.get_by_test_id("step-pipeline")).to_have_attribute("data-state", "active", timeout=30_000)
            booth.screenshot(path=str(shots / "booth-progress.png"))
            expect(booth.get_by_test_id("booth")).to_have_attribute("data-result", "shown", timeout=40_000)
            expect(booth.get_by_test_id("hair-view")).to_have_attribute("data-strands", "600")
            expect(booth.get_by_test_id("hair-view")).to_have_attribute("data-drawn", re.compile(r"[1-9]\d*"))
            timeline = booth.evaluate("window.__timeline")
            for name in ("fired", "frames", "verify", "stored", "pipeline"):
                seen = _steps(timeline, "step", name)
                assert seen and seen[0] == "active" and seen[-1] == "done", (name, seen)
            stage_order = [t[1] for t in timeline if t[0] == "stage" and t[2] == "active"]
            assert list(dict.fromkeys(stage_order)) == list(STAGES), stage_order
            assert all(_steps(timeline, "stage", s)[-1] == "done" for s in STAGES)
            counts = [int(t[1].split(" / ")[0]) for t in timeline if t[0] == "frames" and t[1] != "0 / 0"]
            assert counts == sorted(counts) and counts[-1] == 66 and len(counts) > 10, counts
            assert [t[1] for t in timeline if t[0] == "phase"][-1] == "result"
            # the reference photo is the frontal camera's, and it loaded
            ref = booth.get_by_test_id("reference-photo")
            assert ref.get_attribute("src").endswith(f"/files/images/{want_ref}")
            assert booth.evaluate("document.querySelector('#reference').naturalWidth") == 864
            # the 3D view drew strands: pixels, not just a canvas
            view = booth.get_by_test_id("hair-view")
            hair, img = _hair_pixels(view.screenshot())
            assert 0.02 < hair < 0.8, hair
            assert view.get_attribute("data-head") == "mesh"  # the fitted head, not a sphere
            assert view.get_attribute("data-colour") == "captured"  # the strands in the subject's colour
            booth.screenshot(path=str(shots / "booth-result.png"))
            # orbit with the mouse: the view turns
            box = view.bounding_box()
            drawn = int(view.get_attribute("data-drawn"))
            booth.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            booth.mouse.down()
            booth.mouse.move(box["x"] + box["width"] / 2 + 220, box["y"] + box["height"] / 2, steps=8)
            booth.mouse.up()
            deadline = time.monotonic() + 10  # (no wait_for_function: the page's CSP forbids evaluating strings)
            while int(view.get_attribute("data-drawn")) < drawn + 3:
                assert time.monotonic() < deadline, "the view did not redraw while orbiting"
                booth.wait_for_timeout(50)
            booth.wait_for_timeout(400)
            hair_after, after = _hair_pixels(view.screenshot())
            assert np.abs(after - img).mean() > 2.0 and hair_after > 0.02
            sid = booth.get_by_test_id("booth").get_attribute("data-shot")
            booth.get_by_test_id("keep-button").click()
            expect(booth.get_by_test_id("done-title")).to_be_visible()
            rec = json.loads((daemon.store.shoots_dir / sid / "booth.json").read_text())
            assert rec["keep"] is True and rec["by"] == "booth"
            # the booth role is refused the console's calls, from the browser itself
            status = booth.evaluate("""async () => (await fetch('/api/trigger-test', {method: 'POST',
                headers: {'X-CSRF-Token': decodeURIComponent(document.cookie.match(/hb_csrf=([^;]+)/)[1]),
                          'Content-Type': 'application/json'}, body: '{"all": true}'})).status""")
            assert status == 403

            # ---------------------------------------------------------------- no login: refused
            anon = browser.new_page()
            anon.goto(base + "/console")
            expect(anon.get_by_test_id("login-form")).to_be_visible()
            got = anon.evaluate("""async () => [(await fetch('/web/rig')).status,
                (await fetch('/api/trigger-test', {method: 'POST', headers: {'Content-Type': 'application/json',
                 'X-CSRF-Token': decodeURIComponent(document.cookie.match(/hb_csrf=([^;]+)/)[1])},
                 body: '{"all": true}'})).status]""")
            assert got == [401, 401]
            anon.get_by_test_id("login-password").fill("not the token")
            anon.get_by_test_id("login-submit").click()
            expect(anon.get_by_test_id("login-error")).to_have_text("Wrong password or console token.")

            # ---------------------------------------------------------------- console: login, grid with the fault
            console = browser.new_page(viewport={"width": 1400, "height": 1000})
            console.on("pageerror", lambda e: errors.append(f"console: {e}"))
            console.goto(base + "/console")
            console.get_by_test_id("login-password").fill(CONSOLE_TOKEN)
            console.get_by_test_id("login-submit").click()
            grid = console.get_by_test_id("camera-grid")
            expect(grid.locator(".cam")).to_have_count(66)
            low = console.get_by_test_id(f"camera-{BATTERY_LOW}")
            expect(low).to_have_attribute("data-state", "error")
            expect(low.get_by_test_id("camera-error")).to_have_text("battery 5 %")
            expect(console.get_by_test_id("camera-1")).to_have_attribute("data-state", "ready")
            thumb = console.get_by_test_id("camera-1").locator("img")
            expect(thumb).to_have_attribute("src", re.compile(r"/thumbs/images/pos01_"))
            positions = grid.locator(".cam .pos").all_inner_texts()
            assert positions == [str(k) for k in range(1, 67)]
            console.get_by_test_id("tab-trigger").click()
            console.get_by_test_id("fire-one").click()
            expect(console.get_by_test_id("trigger-result")).to_contain_text("fired 1 channel(s)")
            expect(console.get_by_test_id("trigger-result")).to_contain_text("measured at the cameras (feedback)")
            expect(console.get_by_test_id("fault-log")).to_contain_text("battery 5 %")
            expect(console.get_by_test_id("wire-log")).to_have_text("(this trigger backend keeps no wire log)")
            console.get_by_test_id("tab-calibration").click()
            expect(console.get_by_test_id("calibration-table").locator("tbody tr")).to_have_count(66)
            expect(console.get_by_test_id("calibration-status")).to_contain_text("66 of 66 cameras registered")

            # ---------------------------------------------------------------- a camera drops: plain words, a way on
            next(iter(daemon.devices.cameras.values())).rig.inject(f"drop:{DROPPED}")
            booth.get_by_test_id("next-button").click()
            booth.get_by_test_id("shoot-button").click()
            expect(booth.get_by_test_id("problem-text")).to_have_text(
                f"Camera {DROPPED} did not deliver — please stay seated, retaking.", timeout=20_000)
            expect(booth.get_by_test_id("retake-countdown")).to_contain_text("Retaking in")
            booth.screenshot(path=str(shots / "booth-problem.png"))
            first_partial = booth.get_by_test_id("booth").get_attribute("data-shot")
            # nobody touches the page: it retakes by itself, the camera fails again, and now the person chooses
            expect(booth.get_by_test_id("problem-text")).to_have_text(
                f"Camera {DROPPED} did not deliver again. You can continue with these photos, retake, or ask the technician.",
                timeout=30_000)
            assert booth.get_by_test_id("booth").get_attribute("data-shot") != first_partial
            expect(booth.get_by_test_id("retake-countdown")).to_have_text("")
            booth.get_by_test_id("continue-button").click()
            expect(booth.get_by_test_id("booth")).to_have_attribute("data-result", "shown", timeout=40_000)
            expect(booth.get_by_test_id("result-note")).to_contain_text("(1 camera(s) missing)")
            abandoned = json.loads((daemon.store.shoots_dir / first_partial / "booth.json").read_text())
            assert abandoned["keep"] is False  # the automatic retake recorded the first partial shoot as a retake

            console.get_by_test_id("tab-cameras").click()
            console.get_by_test_id("refresh-rig").click()
            expect(console.get_by_test_id(f"camera-{DROPPED}")).to_have_attribute("data-state", "error")
            _images_loaded(grid)
            console.screenshot(path=str(shots / "console-cameras.png"), full_page=True)
            console.get_by_test_id("tab-shots").click()
            rows = console.get_by_test_id("shot-list").locator("tbody tr")
            expect(rows).to_have_count(3)
            expect(rows.first).to_contain_text(str(DROPPED))  # the newest shoot names its missing camera
            rows.first.click()
            expect(console.get_by_test_id("shot-summary")).to_contain_text("65 / 66 cameras")
            expect(console.get_by_test_id("download-hair")).to_be_visible()
            expect(console.get_by_test_id("shot-hair-view")).to_have_attribute("data-strands", "600")
            expect(console.get_by_test_id("shot-images").locator("img")).to_have_count(65)
            console.get_by_test_id("rerun-stage").select_option("hairstyle")
            console.get_by_test_id("rerun-pipeline").click()
            expect(console.get_by_test_id("rerun-result")).to_contain_text("queued (from hairstyle)")
            _images_loaded(console.get_by_test_id("shot-images"))
            console.screenshot(path=str(shots / "console-shoot.png"), full_page=True)
            assert errors == [], errors
        finally:
            browser.close()
    print(f"screenshots in {shots}")


class SteadyPipeline:
    """A reconstruction that never ends by itself: progress through ``segment`` every 50 ms until ``release`` is set
    (or 60 s pass). A cancelled job stops at its next report; ``release`` lets a job that is still running end."""

    def __init__(self) -> None:
        self.release = threading.Event()

    def __call__(self, shoot_dir: Path, progress: Callable[..., None], **kw: Any) -> dict[str, Any]:
        for i in range(1200):
            progress("segment", i / 1200, "steady test pipeline")
            if self.release.wait(0.05):
                break
        return {"stages": ["segment"], "steady": True}


@pytest.fixture
def served_steady(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """A small mock booth (8 cameras, no faults) whose pipeline runs until it is cancelled."""
    pipe = SteadyPipeline()
    serving = _serve(tmp_path, pipe, n_cameras=8, faults=[])
    booth = next(serving)
    try:
        yield {**booth, "pipeline": pipe}
    finally:
        pipe.release.set()  # the retake's job may still be running: let it end before the daemon stops
        for _ in serving:  # the rest of _serve: stops the server and the daemon
            pass


def test_a_job_cancelled_from_the_console_is_said_plainly_on_the_booth(served_steady: dict[str, Any]) -> None:
    """The console cancels the running job of the booth's shot: the console's job list and shot list say
    ``cancelled``, and the booth page says so in plain words and offers the button for a new photo."""
    from playwright.sync_api import expect, sync_playwright

    base, daemon = served_steady["base"], served_steady["daemon"]
    with sync_playwright() as p:
        browser = _launch(p)
        try:
            errors: list[str] = []
            booth = browser.new_page(viewport={"width": 1280, "height": 900})
            booth.on("pageerror", lambda e: errors.append(str(e)))
            _pair(booth, base)
            booth.get_by_test_id("shoot-button").click()
            expect(booth.get_by_test_id("step-pipeline")).to_have_attribute("data-state", "active", timeout=20_000)
            sid = booth.get_by_test_id("booth").get_attribute("data-shot")
            console = browser.new_page(viewport={"width": 1400, "height": 1000})
            console.on("pageerror", lambda e: errors.append(f"console: {e}"))
            console.goto(base + "/console")
            console.get_by_test_id("login-password").fill(CONSOLE_TOKEN)
            console.get_by_test_id("login-submit").click()
            # the tabs work once the console's script has run (it fills the camera grid); a click before is lost
            expect(console.get_by_test_id("camera-1")).to_have_attribute("data-state", "ready")
            console.get_by_test_id("tab-shots").click()
            row = console.get_by_test_id(f"shot-{sid}")
            expect(row.get_by_test_id("shot-kind")).to_have_text("hair")
            row.click()
            expect(console.get_by_test_id("cancel-pipeline")).to_be_visible()
            console.get_by_test_id("cancel-pipeline").click()
            expect(console.get_by_test_id("rerun-result")).to_contain_text("job 1")
            # the booth: plain words and the button again
            expect(booth.get_by_test_id("problem-text")).to_have_text(
                "Building your hair was stopped by the technician. Your photos are kept. "
                "Please press the button to take a new photo.", timeout=10_000)
            expect(booth.get_by_test_id("retake-button")).to_have_text("Take a new photo")
            expect(booth.get_by_test_id("booth")).to_have_attribute("data-pipeline", "cancelled")
            expect(booth.get_by_test_id("step-pipeline")).to_have_attribute("data-state", "failed")
            assert daemon.queue.latest_for(sid).state == "cancelled"
            # the console: its job list and the shot list say cancelled, the cancel button is gone
            expect(console.get_by_test_id("job-1")).to_have_attribute("data-state", "cancelled", timeout=10_000)
            expect(console.get_by_test_id("job-1")).to_contain_text("cancelled from the console")
            expect(row.get_by_test_id("shot-pipeline")).to_contain_text("cancelled")
            expect(console.get_by_test_id("cancel-pipeline")).to_be_hidden()
            expect(console.get_by_test_id("pipeline-health")).to_contain_text("1 cancelled")
            # the button starts a new shot
            booth.get_by_test_id("retake-button").click()
            expect(booth.get_by_test_id("booth")).not_to_have_attribute("data-shot", sid, timeout=10_000)
            expect(booth.get_by_test_id("booth")).not_to_have_attribute("data-pipeline", "cancelled")
            assert errors == [], errors
        finally:
            browser.close()


@pytest.fixture
def served_small(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """A small mock booth (4 cameras, no faults) with the substitute pipeline."""
    yield from _serve(tmp_path, substitute_pipeline, n_cameras=4, faults=[])


def test_the_console_lists_a_damaged_shoot_as_damaged_with_why_and_offers_no_rerun(served_small: dict[str, Any]) -> None:
    from playwright.sync_api import expect, sync_playwright

    base, daemon = served_small["base"], served_small["daemon"]
    good, bad = (daemon.shoot_and_wait(30).shot_id for _ in range(2))
    for sid in (good, bad):
        daemon.wait_checks(sid, 60)  # a stored shoot joins the pipeline queue after its checks
    assert daemon.queue.wait_idle(30)
    (daemon.store.shoots_dir / bad / "manifest.json").write_text('{"cameras": "x"}')
    with sync_playwright() as p:
        browser = _launch(p)
        try:
            errors: list[str] = []
            console = browser.new_page(viewport={"width": 1400, "height": 1000})
            console.on("pageerror", lambda e: errors.append(str(e)))
            console.goto(base + "/console")
            console.get_by_test_id("login-password").fill(CONSOLE_TOKEN)
            console.get_by_test_id("login-submit").click()
            expect(console.get_by_test_id("camera-1")).to_have_attribute("data-state", "ready")
            console.get_by_test_id("tab-shots").click()
            row = console.get_by_test_id(f"shot-{bad}")
            expect(row).to_have_attribute("data-damaged", "true")
            expect(row.get_by_test_id("shot-damaged")).to_have_text("damaged")
            expect(row.get_by_test_id("shot-status")).to_contain_text("manifest.json: format must be 'hairbooth-shoot'")
            expect(console.get_by_test_id(f"shot-{good}").get_by_test_id("shot-status")).to_have_text("complete")
            expect(console.get_by_test_id(f"shot-{good}").get_by_test_id("shot-damaged")).to_have_count(0)
            row.click()
            expect(console.get_by_test_id("shot-summary")).to_contain_text("damaged: manifest.json:")
            expect(console.get_by_test_id("rerun-pipeline")).to_be_disabled()
            console.get_by_test_id(f"shot-{good}").click()
            expect(console.get_by_test_id("rerun-pipeline")).to_be_enabled()
            assert errors == [], errors
        finally:
            browser.close()


@pytest.fixture
def served_limited(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """A small mock booth (4 cameras) whose pipeline runs until released, with a pipeline queue capped at one waiting
    job and at most three booth shots a minute."""
    pipe = SteadyPipeline()
    serving = _serve(tmp_path, pipe, n_cameras=4, faults=[], booth_shots_per_minute=3, max_queued_jobs=1)
    booth = next(serving)
    try:
        yield {**booth, "pipeline": pipe}
    finally:
        pipe.release.set()
        for _ in serving:
            pass


def test_the_kiosk_is_paired_with_a_code_then_says_processing_is_behind_and_how_long_to_wait(
        served_limited: dict[str, Any]) -> None:
    """Not paired -> the technician's code from the console -> the booth works; the queue over its cap says that
    processing is behind and the photos are kept; a fourth photo within the minute says how long to wait;
    unpaired from the console, the kiosk shows "not paired" again."""
    from playwright.sync_api import expect, sync_playwright

    base, daemon = served_limited["base"], served_limited["daemon"]
    with sync_playwright() as p:
        browser = _launch(p)
        try:
            errors: list[str] = []
            booth = browser.new_page(viewport={"width": 1280, "height": 900})
            booth.on("pageerror", lambda e: errors.append(str(e)))
            booth.goto(base + "/booth")
            expect(booth.get_by_test_id("not-paired")).to_contain_text("This booth is not paired")
            expect(booth.get_by_test_id("shoot-button")).to_have_count(0)
            console = browser.new_page(viewport={"width": 1400, "height": 1000})
            console.on("pageerror", lambda e: errors.append(f"console: {e}"))
            console.goto(base + "/console")
            console.get_by_test_id("login-password").fill(CONSOLE_TOKEN)
            console.get_by_test_id("login-submit").click()
            expect(console.get_by_test_id("camera-1")).to_have_attribute("data-state", "ready")
            console.get_by_test_id("tab-booths").click()
            expect(console.get_by_test_id("paired-booths")).to_contain_text("no booth is paired")
            console.get_by_test_id("pair-booth-button").click()
            expect(console.get_by_test_id("pairing-code")).to_have_text(re.compile(r"^[A-Z2-9]{4}-[A-Z2-9]{4}$"))
            expect(console.get_by_test_id("pairing-expiry")).to_contain_text("it works once")
            code = console.get_by_test_id("pairing-code").inner_text()
            booth.get_by_test_id("pair-code").fill("WRONG-CODE")
            booth.get_by_test_id("pair-submit").click()
            expect(booth.get_by_test_id("pair-error")).to_contain_text("wrong or has expired")
            _pair(booth, base, code)
            console.get_by_test_id("tab-booths").click()
            expect(console.get_by_test_id("paired-booths").locator("tbody tr")).to_have_count(1)
            expect(console.get_by_test_id("paired-booths")).to_contain_text("pairing code")

            # shot 1 runs in the pipeline, shot 2 waits in the queue (its cap), shot 3 is kept for later
            for _ in range(2):
                booth.get_by_test_id("shoot-button").click()
                expect(booth.get_by_test_id("step-pipeline")).to_have_attribute("data-state", "active", timeout=20_000)
                booth.get_by_test_id("progress-back-button").click()
                expect(booth.get_by_test_id("booth")).to_have_attribute("data-phase", "idle")
            expect(booth.get_by_test_id("rig-note")).to_have_text(
                "Processing is behind: new photos are kept and their hair is built later.", timeout=10_000)
            booth.get_by_test_id("shoot-button").click()
            expect(booth.get_by_test_id("problem-text")).to_have_text(
                "Processing is behind: your photos are kept, and your hair will be built later. "
                "Please ask the technician for it.", timeout=20_000)
            expect(booth.get_by_test_id("booth")).to_have_attribute("data-pipeline", "deferred")
            third = booth.get_by_test_id("booth").get_attribute("data-shot")
            assert third in daemon.deferred() and (daemon.store.shoots_dir / third / "manifest.json").is_file()

            # a fourth photo within the minute: how long to wait, counting down, and no button until then
            booth.get_by_test_id("back-button").click()
            booth.get_by_test_id("shoot-button").click()
            text = booth.get_by_test_id("problem-text")
            expect(text).to_have_text(
                re.compile(r"^That was a lot of photos in a short time\. Please wait \d+ s, then try again\.$"))
            expect(booth.get_by_test_id("booth")).to_have_attribute("data-problem", "rate-limited")
            expect(booth.get_by_test_id("retake-button")).to_be_disabled()
            first = int(re.search(r"wait (\d+) s", text.inner_text()).group(1))
            assert 1 <= first <= 60
            expect(text).not_to_have_text(f"That was a lot of photos in a short time. Please wait {first} s, then try again.",
                                          timeout=5_000)  # it counts down
            assert len(daemon.shots()) == 3

            # unpaired from the console: the kiosk's next call finds it out, and it says "not paired" again
            console.get_by_test_id("paired-booths").locator("[data-unpair]").click()
            expect(console.get_by_test_id("paired-booths")).to_contain_text("no booth is paired")
            booth.get_by_test_id("back-button").click()
            booth.get_by_test_id("shoot-button").click()
            expect(booth.get_by_test_id("not-paired")).to_be_visible(timeout=10_000)
            assert len(daemon.shots()) == 3
            assert errors == [], errors
        finally:
            browser.close()
