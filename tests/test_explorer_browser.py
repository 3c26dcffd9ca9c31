"""Explorer end to end in headless Chromium (Playwright + Debian's chromium, WebGL on
SwiftShader): the page draws the heatmap cloud, a click on the object selects a contact
point, the Push button moves the object, the session replays with zero deviation, and a
screenshot of the explorer (``docs/explorer.png``) is taken.

The viser server runs in this process (port 0); assertions read the server-side
controller. Skipped when chromium or playwright is missing. Regenerate the README's
screenshot by running, with ``PREAFFORD_SCREENSHOT=docs/explorer.png`` in the environment::

    python -m pytest tests/test_explorer_browser.py -k screenshot

(it uses ``$PREAFFORD_MODEL`` if set, else the shipped default model when there is one,
else freshly initialised modules).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from explorer import browser
from explorer.app import CHOSEN_GRASP_COLOR, ExplorerApp, make_server
from explorer.controller import Controller, pick_point
from preafford.learning.networks import Module, ModuleConfig
from preafford.policy import DEFAULT_MODEL, PreAffordPolicy
from preafford.record import heatmap_colors, replay

playwright_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")

pytestmark = pytest.mark.skipif(
    browser.chromium_path() is None,
    reason="no chromium on PATH (Debian: apt-get install -y chromium; never playwright install)",
)

#: Heatmap pixels the first frame must show (the object covers thousands at 1280x800).
MIN_HEATMAP_PIXELS = 200
#: Pixels of the highlighted grasp glyph (5 mm lines, ~8 cm across, at ~0.5 m).
MIN_CHOSEN_GRASP_PIXELS = 20
#: Line segments are lit: (255, 40, 200) was read back as 220-246 / 43-58 / 194-204.
LIT_TOLERANCE = 40
#: Clicks avoid the software-rendering notice (top left) and the control panel (right).
SAFE_X = (340, 860)
SAFE_Y = (170, 780)
#: A click lands within this distance (m) of the point it was aimed at.
CLICK_TOLERANCE = 0.01
PUSH_LENGTH = 0.08
#: Arrows and glyphs need ~3 s of shader compilation on SwiftShader before they show.
SHADER_WARMUP_S = 4.0
#: Time (s) a re-render takes to land on SwiftShader.
RENDER_WAIT_S = 1.5
#: The screenshot hides notifications (the software-rendering notice, step reports).
HIDE_NOTICES = ".mantine-Notifications-root { display: none !important; }"


def explorer_policy() -> PreAffordPolicy:
    """$PREAFFORD_MODEL, else the shipped default, else freshly initialised modules."""
    if os.environ.get("PREAFFORD_MODEL"):
        return PreAffordPolicy.load(os.environ["PREAFFORD_MODEL"])
    if DEFAULT_MODEL.is_dir():
        return PreAffordPolicy.load()
    torch.manual_seed(0)
    return PreAffordPolicy(
        Module(ModuleConfig(action="push")), Module(ModuleConfig(action="grasp"))
    )


@pytest.fixture(autouse=True)
def _quiet_rerun(monkeypatch):
    monkeypatch.setenv("CI", "1")
    monkeypatch.setenv("RERUN_ANALYTICS", "0")


@pytest.fixture(scope="module")
def explorer(tmp_path_factory):
    """(controller, app, page, client): one server and one browser tab for the module."""
    controller = Controller(
        explorer_policy(), "edge", "tablet", 0, recordings_dir=tmp_path_factory.mktemp("rec")
    )
    server = make_server("127.0.0.1", 0)
    ui = ExplorerApp(server, controller)
    pw = playwright_api.sync_playwright().start()
    chromium = browser.launch(pw)
    try:
        page = chromium.new_page(viewport=browser.VIEWPORT)
        page.goto(browser.page_url(server.get_port()))
        page.wait_for_selector(browser.CANVAS, timeout=browser.LOAD_TIMEOUT_S * 1000)
        client = browser.wait_until(
            lambda: next(
                (c for c in server.get_clients().values() if c.camera.image_width > 0), None
            )
        )
        yield controller, ui, page, client
    finally:
        chromium.close()
        pw.stop()
        server.stop()
        controller.close()


def heatmap_pixels(page, controller: Controller) -> int:
    view = controller.view()
    colors = heatmap_colors(view.maps.pregrasp[view.obs.is_object])
    return browser.count_colors(browser.read_canvas(page), colors, tolerance=2)


def test_page_draws_the_heatmap_point_cloud(explorer):
    controller, _, page, _ = explorer
    assert browser.wait_until(lambda: heatmap_pixels(page, controller) >= MIN_HEATMAP_PIXELS)


def test_the_grasp_the_policy_would_execute_is_drawn_highlighted(explorer):
    controller, ui, page, _ = explorer
    assert controller.view().chosen_grasp is not None
    magenta = np.array([CHOSEN_GRASP_COLOR])

    def shown() -> int:
        return browser.count_colors(browser.read_canvas(page), magenta, LIT_TOLERANCE)

    assert browser.wait_until(lambda: shown() >= MIN_CHOSEN_GRASP_PIXELS)
    # Hidden with the grasp glyphs (e.g. after a grasp), the colour is gone.
    ui.server.scene.add_line_segments(
        "/grasps_chosen", np.zeros((1, 2, 3), np.float32), (0, 0, 0), visible=False
    )
    assert browser.wait_until(lambda: shown() == 0)
    ui.draw(controller.view(), force=True)
    assert browser.wait_until(lambda: shown() >= MIN_CHOSEN_GRASP_PIXELS)


def aim_at_object(controller: Controller, client) -> tuple[int, tuple[float, float]]:
    """An object point the click ray through its own pixel picks, inside the safe area."""
    view = controller.view()
    obs = view.obs
    cam = client.camera
    origin = np.asarray(cam.position, float)
    idx = obs.object_indices
    pixels = np.array([browser.project(cam, obs.points[i]) for i in idx])
    inside = (
        (pixels[:, 0] > SAFE_X[0])
        & (pixels[:, 0] < SAFE_X[1])
        & (pixels[:, 1] > SAFE_Y[0])
        & (pixels[:, 1] < SAFE_Y[1])
    )
    assert inside.any(), "the object is not in the clickable part of the view"
    centre = np.median(pixels[inside], axis=0)
    order = np.argsort(np.linalg.norm(pixels - centre, axis=1))
    for k in order:
        if not inside[k]:
            continue
        target = obs.points[idx[k]].astype(float)
        picked = pick_point(obs.points, origin, target - origin)
        if picked is not None and obs.is_object[picked]:
            px = browser.project(cam, obs.points[picked])
            return picked, px
    raise AssertionError("no object point is visible from the browser's camera")


def test_click_on_the_object_selects_a_contact_point(explorer):
    controller, _, page, client = explorer
    expected, (x, y) = aim_at_object(controller, client)
    box = page.locator(browser.CANVAS).bounding_box()
    page.mouse.click(box["x"] + x, box["y"] + y)
    view = browser.wait_until(lambda: (v := controller.view()).selection and v)
    obs = view.obs
    assert obs.is_object[view.selection.index]
    assert math.dist(view.selection.point, obs.points[expected]) <= CLICK_TOLERANCE
    assert len(view.selection.proposals) == controller.policy.config.pregrasp_proposals


def test_push_button_moves_the_object(explorer):
    controller, ui, page, _ = explorer
    view = controller.view()
    obs = view.obs
    pts = obs.points[obs.object_indices].astype(float)
    trailing = int(obs.object_indices[np.argmin(pts[:, 0])])  # push along +x
    if view.selection is None or view.selection.index != trailing:
        ui.draw(controller.select_index(trailing))
    ui.draw(controller.set_push_vector(PUSH_LENGTH, 0.0))
    start = controller.view().state
    # force: SwiftShader under load renders so slowly that the "stable" check can take 10 s.
    page.get_by_role("button", name="Run push").click(force=True)
    view = browser.wait_until(lambda: (v := controller.view()).history and v)
    assert view.history[0].kind == "push" and view.history[0].source == "user"
    assert math.dist(view.state.position, start.position) > 0.01
    assert np.allclose(ui.object_frame.position, view.state.position)


def test_the_browser_session_replays_with_zero_deviation(explorer):
    controller, *_ = explorer
    path = controller.recording_path
    report = replay(path)
    assert len(report.steps) >= 1 and report.ok, report.format()
    assert report.max_position_deviation == 0.0 and report.max_rotation_deviation == 0.0


def test_screenshot(explorer, tmp_path):
    """The README's screenshot: the A1 heatmap with a contact point, its proposals, the
    push handle and the grasp glyphs."""
    controller, ui, page, _ = explorer
    view = controller.view()
    if view.obs is not None and not view.terminal:
        obj = view.obs.object_indices
        best = int(obj[np.argmax(view.maps.pregrasp[obj])])
        ui.draw(controller.select_index(best))
        towards = view.obs.points[obj].mean(0)[:2] - view.obs.points[best][:2]
        if np.linalg.norm(towards) > 1e-3:  # show a push through the centre
            vec = towards / np.linalg.norm(towards) * PUSH_LENGTH
            ui.draw(controller.set_push_vector(*vec))
    page.add_style_tag(content=HIDE_NOTICES)
    page.wait_for_timeout(SHADER_WARMUP_S * 1000)
    browser.nudge(page)
    page.wait_for_timeout(RENDER_WAIT_S * 1000)
    out = Path(os.environ.get("PREAFFORD_SCREENSHOT") or tmp_path / "explorer.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(out))
    assert out.stat().st_size > 20_000
