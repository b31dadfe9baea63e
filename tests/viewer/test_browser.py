"""The viewer in a real browser (Debian's Chromium driven by Playwright).

Loads the small simulated trial, scrubs with the slider and the keyboard, nudges a bone and
sees its contour move on the canvas, registers from there and checks the file written,
picks a landmark in both views. Screenshots go to the session's ``viewer-screenshots``
pytest folder; ``FLUOROTRACK_DOCS_SCREENSHOT=PATH`` also writes the one for the docs.
"""

from __future__ import annotations

import os
import shutil

import cv2
import numpy as np
import pytest

from fluorotrack.io.picks import read_picks_csv
from fluorotrack.io.poses import read_poses_csv
from fluorotrack.viewer.server import RunningServer

pytestmark = pytest.mark.slow


@pytest.fixture
def page(browser, quick_session):
    with RunningServer(quick_session) as server:
        context = browser.new_context(viewport={"width": 1400, "height": 900})
        pg = context.new_page()
        errors: list[str] = []
        pg.on("pageerror", lambda exc: errors.append(str(exc)))
        pg.goto(server.url + "/")
        pg.wait_for_selector("body[data-ready='1']", timeout=60000)
        yield pg
        context.close()
        assert not errors, errors


def _canvas_pixels(page, camera: str) -> np.ndarray:
    png = page.locator(f"canvas[data-camera='{camera}']").screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def _colour_mask(image: np.ndarray, hex_colour: str) -> np.ndarray:
    b, g, r = (int(hex_colour[i : i + 2], 16) for i in (5, 3, 1))
    diff = np.abs(image.astype(int) - np.array([b, g, r])).sum(axis=2)
    return diff < 60


def _shown(page) -> int:
    return int(page.evaluate("document.body.dataset.shownFrame"))


def test_load_scrub_and_play(page, screenshot_dir):
    assert _shown(page) == 0
    assert page.locator("#frame-count").inner_text() == "6"
    assert page.locator("#bones tbody tr").count() == 4
    page.locator("#slider").fill("3")
    page.wait_for_function("document.body.dataset.shownFrame === '3'")
    assert "low-score" in page.locator("#bones tr[data-bone='L1'] .status").inner_text()
    page.keyboard.press("ArrowRight")
    page.wait_for_function("document.body.dataset.shownFrame === '4'")
    assert "no pose" in page.locator("#bones tr[data-bone='L2'] .status").inner_text()
    page.keyboard.press("Home")
    page.wait_for_function("document.body.dataset.shownFrame === '0'")
    flagged = page.evaluate("viewerState.series.flagged")
    assert flagged == [3, 4]
    page.keyboard.press(" ")
    page.wait_for_function("Number(document.body.dataset.shownFrame) >= 2", timeout=20000)
    page.keyboard.press(" ")
    ms = page.evaluate("viewerState.lastMs")
    assert ms is not None and ms > 0
    page.screenshot(path=str(screenshot_dir / "scrub.png"), full_page=True)


def test_toggle_a_bone_hides_its_contour(page):
    colour = page.evaluate("viewerState.meta.bones[2].colour")  # L1
    assert _colour_mask(_canvas_pixels(page, "cam1"), colour).sum() > 30
    page.locator("#bones tr[data-bone='L1'] input").uncheck()
    assert _colour_mask(_canvas_pixels(page, "cam1"), colour).sum() < 5


def test_nudge_moves_the_contour_then_register_from_here(page, quick_session, screenshot_dir):
    result = quick_session.result.path
    page.keyboard.press("Digit3")  # select L1
    page.wait_for_function("viewerState.selected === 'L1'")
    page.keyboard.press("Home")
    page.wait_for_function("document.body.dataset.shownFrame === '0'")
    page.locator("#step-mm").fill("3")
    colour = page.evaluate("viewerState.meta.bones[2].colour")
    before = np.argwhere(_colour_mask(_canvas_pixels(page, "cam1"), colour)).mean(axis=0)
    old = page.evaluate("Array.from(viewerState.fs.contours.cam1.L1.slice(0, 4))")
    page.locator("#nudges button[data-axis='tz'][data-sign='1']").click()
    page.wait_for_function(f"viewerState.fs.contours.cam1.L1[0] !== {old[0]}"
                           f" || viewerState.fs.contours.cam1.L1[1] !== {old[1]}")
    after = np.argwhere(_colour_mask(_canvas_pixels(page, "cam1"), colour)).mean(axis=0)
    assert np.linalg.norm(after - before) > 1.0  # screen px: the drawn contour moved
    rows = {(r.frame, r.bone): r for r in read_poses_csv(result)}
    assert rows[(0, "L1")].extra["status"] == "corrected"
    nudged = rows[(0, "L1")].tf_world_bone
    page.screenshot(path=str(screenshot_dir / "nudged.png"), full_page=True)
    page.locator("#register").click()
    page.wait_for_function("document.body.dataset.jobDone === '1'", timeout=600000)
    assert page.evaluate("document.body.dataset.jobState") == "done"
    rows = {(r.frame, r.bone): r for r in read_poses_csv(result)}
    assert rows[(0, "L1")].extra["status"] in ("ok", "unconverged")
    assert not np.allclose(rows[(0, "L1")].tf_world_bone, nudged)
    text = (result.parent / "poses.replaced.csv").read_text()
    assert ",nudge," in text and text.count(",register,") == 4
    page.screenshot(path=str(screenshot_dir / "registered.png"), full_page=True)
    docs = os.environ.get("FLUOROTRACK_DOCS_SCREENSHOT")
    if docs:
        shutil.copy(screenshot_dir / "registered.png", docs)


def test_pick_a_landmark_in_both_views(page, quick_session):
    page.keyboard.press("Digit2")  # T12
    page.wait_for_function("viewerState.selected === 'T12'")
    page.locator("#pick-mode").check()
    page.locator("#landmark").select_option("+z")
    for cam, (fx, fy) in (("cam1", (0.4, 0.5)), ("cam2", (0.6, 0.45))):
        canvas = page.locator(f"canvas[data-camera='{cam}']")
        box = canvas.bounding_box()
        canvas.click(position={"x": box["width"] * fx, "y": box["height"] * fy})
    page.wait_for_function("viewerState.picks.length === 2")
    picks = read_picks_csv(quick_session.picks_path)
    assert {p.camera for p in picks} == {"cam1", "cam2"}
    assert all(p.bone == "T12" and p.landmark == "+z" and p.frame == 0 for p in picks)
    cam1 = next(p for p in picks if p.camera == "cam1")
    assert cam1.uv[0] == pytest.approx(0.4 * 336 - 0.5, abs=1.5)
    assert cam1.uv[1] == pytest.approx(0.5 * 276 - 0.5, abs=1.5)
    np.testing.assert_allclose(cam1.model_point, quick_session.landmark_candidates("T12")["+z"])
    assert page.locator("#picks li").count() == 2


def test_track_backward_from_the_first_frame(page, quick_session):
    page.keyboard.press("Home")
    page.wait_for_function("document.body.dataset.shownFrame === '0'")
    page.locator("#track-back").click()  # frame 0 backward: one frame, registered again
    page.wait_for_function("document.body.dataset.jobDone === '1'", timeout=600000)
    assert page.evaluate("document.body.dataset.jobState") == "done"
    assert "track backward from frame 0: done" in page.locator("#job").inner_text()
    rows = {(r.frame, r.bone): r for r in read_poses_csv(quick_session.result.path)}
    tracked = [b for b in quick_session.bones if rows[(0, b)].extra.get("predictor") == "initial"]
    assert tracked, "no row of frame 0 came from the tracking run"
    assert rows[(1, "T11")].extra.get("predictor", "") == ""  # frame 1 untouched
