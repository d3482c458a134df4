"""``leapbot play`` on the toy policy in Debian's headless Chromium.

One server for the module (``leapbot play --save DIR --json`` in a subprocess, its own
``LEAPBOT_ARTIFACTS`` with the toy policy built once) and one page: type an instruction, press
Reset and read the episode's outcome from the page (and find it saved); move the perturbation
severity slider and see the camera image change.
"""

import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from tests import viewer_browser as browser

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,    # toy policy build + SwiftShader WebGL on a busy 2-core machine
    pytest.mark.skipif(not browser.chromium_available(),
                       reason=f"Debian's chromium is not installed at {browser.CHROMIUM}"),
]

WAIT = 150_000   # ms per browser wait
JS_IMAGES = """() => Array.from(document.querySelectorAll('img'))
    .filter(i => i.complete && i.naturalWidth >= 32).map(i => {
        const c = document.createElement('canvas');
        c.width = i.naturalWidth; c.height = i.naturalHeight;
        const g = c.getContext('2d'); g.drawImage(i, 0, 0);
        return Array.from(g.getImageData(0, 0, c.width, c.height).data); })"""


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """``(url, save dir, process)`` of ``leapbot play`` on the toy policy."""
    root = tmp_path_factory.mktemp("play")
    env = dict(os.environ, LEAPBOT_ARTIFACTS=str(root / "art"), LEAPBOT_SCALE="toy",
               LEAPBOT_PROGRESS="0", OMP_NUM_THREADS="1")
    subprocess.run([sys.executable, "-c", "from leapbot_lite.engine.pipeline import ensure; "
                    "ensure('policy', 'toy', progress=False)"], env=env, check=True,
                   capture_output=True, timeout=600)
    proc = subprocess.Popen([sys.executable, "-m", "leapbot_lite.cli", "play", "--scale", "toy",
                             "--save", str(root / "played"), "--json"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        info = json.loads(proc.stdout.readline())
        yield info["url"], root / "played", proc
    finally:
        browser.interrupt(proc)


@pytest.fixture(scope="module")
def page(served):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        ctx = browser.launch(pw, viewport=(1100, 900))
        pg = ctx.new_page()
        pg.goto(served[0])
        pg.wait_for_function("() => document.body.innerText.includes('Outcome:')",
                             timeout=WAIT)
        yield pg
        ctx.close()


def _input(page, label: str, kind: str = "input:not([type='hidden'])"):
    lab = page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")).first
    row = lab.locator("xpath=ancestor::div[contains(@class, 'Flex-root')][1]")
    return row.locator(kind).first


def _camera_pixels(page) -> list[np.ndarray]:
    return [np.asarray(px, np.float64) for px in page.evaluate(JS_IMAGES)]


def test_typed_instruction_plays_to_an_outcome(served, page):
    from leapbot_lite.data.episodes import read_manifest

    text = "put the apple in the blue bowl"
    box = _input(page, "instruction")
    box.fill(text)
    box.press("Enter")
    page.wait_for_timeout(500)
    page.get_by_role("button", name="Reset").click()
    page.wait_for_function(f"() => document.body.innerText.includes({json.dumps(text)})",
                           timeout=WAIT)
    page.wait_for_function("() => /Outcome: (success|failure)/.test(document.body.innerText)",
                           timeout=WAIT)
    browser.wait_for_nodes(page, ["/world/forearm_link", "/cameras/third", "/cameras/wrist",
                                  "/overlay/tcp", "/overlay/plan/d0000"], WAIT)   # chunk 0's path
    outcome = re.search(r"Outcome: (success|failure[^\n]*)", page.inner_text("body")).group(1)
    deadline = time.time() + 30
    while not (served[1] / "manifest.json").exists() and time.time() < deadline:
        time.sleep(0.2)
    entry = read_manifest(served[1])["episodes"][-1]
    assert entry["instruction"] == text
    assert outcome.startswith("success") == entry["success"], (outcome, entry)


def test_perturbation_slider_changes_the_camera_image(page):
    page.wait_for_function(f"() => ({JS_IMAGES})().length >= 2", timeout=WAIT)
    before = _camera_pixels(page)
    assert _input(page, "axis", "input").input_value() == "lighting"   # the default axis
    _input(page, "severity", "[role=slider]").press("End")        # severity 1
    deadline = time.time() + WAIT / 1000
    changed = 0.0
    while changed < 2.0 and time.time() < deadline:
        page.wait_for_timeout(500)
        after = _camera_pixels(page)
        if len(after) == len(before):
            changed = max(np.abs(a - b).mean() for a, b in zip(after, before))
    assert changed >= 2.0, changed                                # mean |diff| in uint8 levels
