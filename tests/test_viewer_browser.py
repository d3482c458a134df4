"""The viewer in Debian's headless Chromium: live server and recorded HTML page.

Both pages must list the robot's bodies in the client's scene tree, follow a move of the
timeline (the GUI step input live, the playback time input offline), and render a non-blank
canvas (pixel spread of a screenshot). Set ``LEAPBOT_VIEWER_FIGURE=path.png`` to keep the live
screenshot (that is how ``figures/viewer.png`` is made).
"""

import os
import shutil
import time

import pytest

from tests import viewer_browser as browser

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,    # SwiftShader WebGL on a busy 2-core machine: ~30-100 s per page
    pytest.mark.skipif(not browser.chromium_available(),
                       reason=f"Debian's chromium is not installed at {browser.CHROMIUM} "
                              f"(apt-get install chromium)"),
]

ROBOT = ["/world/base", "/world/shoulder_link", "/world/upper_arm_link", "/world/forearm_link",
         "/world/wrist_1_link", "/world/wrist_2_link", "/world/wrist_3_link", "/world/gripper",
         "/world/finger_left_body", "/world/finger_right_body"]
MOVING = "/world/forearm_link"
WAIT = 150_000   # ms per browser wait (generous: software rendering on a shared CPU)


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    """A 30-step expert episode of the real world (with its predicted-path stand-in)."""
    from tests.viewer_fixtures import write_world_episode

    path = tmp_path_factory.mktemp("browser") / "episode_000000.npz"
    return path, write_world_episode(path, steps=30)


@pytest.fixture(scope="module")
def chromium():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        ctx = browser.launch(pw)
        yield ctx
        ctx.close()


def _assert_not_blank(page, png):
    stats = browser.image_stats(browser.canvas_pixels(page, png))
    assert stats["std"] > 8 and stats["colours"] > 50, stats


def test_live_viewer_in_chromium(episode, chromium, tmp_path):
    from leapbot_lite.viewer.bench import synthetic_plan
    from leapbot_lite.viewer.player import EpisodeViewer

    path, ep = episode
    viewer = EpisodeViewer(path, predicted_tcp=synthetic_plan(ep)).start()
    page = chromium.new_page()
    try:
        page.goto(viewer.url)
        names = browser.wait_for_nodes(page, ROBOT + ["/cameras/third", "/cameras/wrist"], WAIT)
        assert set(ROBOT) <= set(names)
        panel = page.inner_text("body")
        assert "Connected" in panel or "leapbot viewer" in panel
        assert ep["meta"]["instruction"] in panel              # instruction and outcome shown
        before = browser.node_pose(page, MOVING)
        label = page.locator("label", has_text="step").first
        row = label.locator("xpath=ancestor::div[contains(@class, 'Flex-root')][1]")
        box = row.locator("input:not([type='hidden'])").first
        box.fill("20")
        box.press("Enter")
        deadline = time.time() + 60
        while viewer.player.step != 20 and time.time() < deadline:
            time.sleep(0.05)
        assert viewer.player.step == 20                         # the server followed the GUI
        browser.wait_pose_changed(page, MOVING, before, WAIT)         # and the browser the server
        browser.dismiss_notifications(page)
        page.wait_for_timeout(1500)
        png = page.screenshot(timeout=WAIT)
        _assert_not_blank(page, png)
        (tmp_path / "viewer.png").write_bytes(png)
        if os.environ.get("LEAPBOT_VIEWER_FIGURE"):
            shutil.copy(tmp_path / "viewer.png", os.environ["LEAPBOT_VIEWER_FIGURE"])
    finally:
        page.close()
        viewer.stop()


def test_recorded_html_in_chromium(episode, chromium, tmp_path):
    from leapbot_lite.viewer.record import record_episode

    path, _ = episode
    html = record_episode(path, tmp_path / "episode.html")
    page = chromium.new_page()
    try:
        page.goto(html.resolve().as_uri())                       # file://, no server
        names = browser.wait_for_nodes(page, ROBOT + ["/cameras/wrist"], WAIT)
        assert set(ROBOT) <= set(names)
        page.keyboard.press("Space")                            # pause the playback
        time_box = page.locator(".mantine-NumberInput-input").first
        time_box.fill("0")
        time_box.press("Enter")
        page.wait_for_timeout(1000)
        before = browser.node_pose(page, MOVING)
        time_box.fill("2.5")                                    # move the timeline to 2.5 s
        time_box.press("Enter")
        browser.wait_pose_changed(page, MOVING, before, WAIT)
        slider = page.locator("[role=slider]").first
        assert float(slider.get_attribute("aria-valuenow")) == pytest.approx(2.5, abs=0.05)
        browser.dismiss_notifications(page)
        png = page.screenshot(timeout=WAIT)
        _assert_not_blank(page, png)
    finally:
        page.close()
