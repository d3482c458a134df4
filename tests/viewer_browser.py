"""Drive a viser page in Debian's headless Chromium (Playwright, WebGL on SwiftShader).

The viser client exposes its scene graph as ``window.__viserMutable.nodeRefFromName`` (name ->
three.js object), which is how a test sees the scene tree and node poses.
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run")

JS_NODE_NAMES = """() => {
    const m = window.__viserMutable;
    if (!m || !m.nodeRefFromName) return [];
    return Object.keys(m.nodeRefFromName).filter(k => m.nodeRefFromName[k] != null);
}"""
JS_HAS_NODES = """(names) => {
    const m = window.__viserMutable;
    return !!(m && m.nodeRefFromName) && names.every(n => m.nodeRefFromName[n] != null);
}"""
JS_NODE_POSE = """(name) => {
    const o = window.__viserMutable.nodeRefFromName[name];
    return o.position.toArray().concat(o.quaternion.toArray());
}"""
JS_POSE_CHANGED = """([name, pose]) => {
    const o = window.__viserMutable.nodeRefFromName[name];
    const now = o.position.toArray().concat(o.quaternion.toArray());
    return now.some((v, i) => Math.abs(v - pose[i]) > 1e-4);
}"""


def chromium_available() -> bool:
    return Path(CHROMIUM).is_file()


def launch(playwright, viewport=(900, 560)):
    """A fresh persistent Chromium context (own user-data dir) on the system browser."""
    user_dir = tempfile.mkdtemp(prefix="leapbot-chromium-")
    return playwright.chromium.launch_persistent_context(
        user_dir, executable_path=CHROMIUM, args=list(CHROMIUM_ARGS), headless=True,
        viewport={"width": viewport[0], "height": viewport[1]})


def wait_for_nodes(page, names, timeout_ms: int = 60_000) -> list[str]:
    """Wait until every scene node in ``names`` exists client-side; returns all node names."""
    page.wait_for_function(JS_HAS_NODES, arg=list(names), timeout=timeout_ms)
    return page.evaluate(JS_NODE_NAMES)


def node_pose(page, name: str) -> list[float]:
    """Client-side ``[x, y, z, qx, qy, qz, qw]`` of a scene node (three.js order)."""
    return page.evaluate(JS_NODE_POSE, name)


def wait_pose_changed(page, name: str, pose, timeout_ms: int = 60_000) -> list[float]:
    page.wait_for_function(JS_POSE_CHANGED, arg=[name, list(pose)], timeout=timeout_ms)
    return node_pose(page, name)


def dismiss_notifications(page) -> None:
    """Close viser's toasts (e.g. "Software WebGL rendering detected") before a screenshot."""
    for button in page.locator(".mantine-Notification-closeButton").all():
        try:
            button.click(timeout=20_000)
        except Exception:  # already gone, or too slow to respond: hide it below
            pass
    page.evaluate("""() => document.querySelectorAll('.mantine-Notification-root')
                         .forEach(e => { e.style.display = 'none'; })""")


def canvas_pixels(page, png: bytes) -> np.ndarray:
    """The pixels of the page's (largest) canvas in a full-page screenshot, ``(h, w, 3)``."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    boxes = [c.bounding_box() for c in page.locator("canvas").all()]
    boxes = [b for b in boxes if b and b["width"] > 10 and b["height"] > 10]
    if not boxes:
        return img[:0, :0]
    b = max(boxes, key=lambda b: b["width"] * b["height"])
    x0, y0 = max(int(b["x"]), 0), max(int(b["y"]), 0)
    return img[y0:y0 + int(b["height"]), x0:x0 + int(b["width"])]


def image_stats(pixels: np.ndarray) -> dict:
    """Pixel standard deviation and number of distinct colours (a blank canvas has ~0 / 1)."""
    flat = pixels.reshape(-1, 3)
    if len(flat) == 0:
        return {"std": 0.0, "colours": 0}
    return {"std": float(flat.astype(np.float64).std()),
            "colours": int(len(np.unique(flat[:: max(1, len(flat) // 50_000)], axis=0)))}


def _screenshot(url, out_png, viewport, ready) -> dict:
    """Open ``url``, wait for the robot, then ``ready(page)``; save a screenshot of the page to
    ``out_png`` and return the canvas pixel statistics (:func:`image_stats`)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        ctx = launch(pw, viewport)
        page = ctx.new_page()
        page.goto(url)
        wait_for_nodes(page, ["/world/forearm_link", "/cameras/wrist"], 180_000)
        ready(page)
        png = page.screenshot(timeout=180_000)
        stats = image_stats(canvas_pixels(page, png))
        ctx.close()
    Path(out_png).parent.mkdir(parents=True, exist_ok=True)
    Path(out_png).write_bytes(png)
    return stats


def screenshot_episode(out_png, step_fraction: float = 0.7, viewport=(1280, 760)) -> dict:
    """A scripted-expert episode served and moved to ``step_fraction`` of it, screenshot to
    ``out_png`` (``python -m tests.viewer_browser figures/viewer.png``)."""
    import time

    from leapbot_lite.sim import Expert, WorldConfig, make_env, rollout
    from leapbot_lite.viewer.bench import synthetic_plan
    from leapbot_lite.viewer.player import EpisodeViewer

    env = make_env(WorldConfig.preset("toy"))
    ep = rollout(env, Expert(env), seed=0)
    step = int(step_fraction * (len(ep["qpos"]) - 1))
    viewer = EpisodeViewer(ep, predicted_tcp=synthetic_plan(ep)).start()

    def ready(page) -> None:
        before = node_pose(page, "/world/forearm_link")
        viewer.set_step(step)
        wait_pose_changed(page, "/world/forearm_link", before, 180_000)
        dismiss_notifications(page)
        time.sleep(2.0)

    try:
        return _screenshot(viewer.url, out_png, viewport, ready)
    finally:
        viewer.stop()


def interrupt(proc, timeout_s: float = 30.0) -> None:
    """Stop a served ``leapbot play`` / ``view`` process as Ctrl-C does (it saves what it has),
    killing it if it has not exited after ``timeout_s``."""
    import signal
    import subprocess

    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()


def screenshot_play(out_png, pretrained: str = "small", seconds: float = 4.0,
                    viewport=(1280, 1180)) -> dict:
    """``leapbot play --pretrained NAME --autoplay`` played ``seconds`` in the browser,
    screenshot to ``out_png`` (``python -m tests.viewer_browser --play figures/play.png``).
    """
    import json
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "leapbot_lite.cli", "play", "--pretrained",
                             pretrained, "--autoplay", "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)

    def ready(page) -> None:
        page.wait_for_function("() => document.body.innerText.includes('Outcome:')",
                               timeout=180_000)
        time.sleep(seconds)
        dismiss_notifications(page)

    try:
        return _screenshot(json.loads(proc.stdout.readline())["url"], out_png, viewport, ready)
    finally:
        interrupt(proc)


if __name__ == "__main__":  # pragma: no cover
    import sys

    if sys.argv[1:2] == ["--play"]:
        print(screenshot_play(sys.argv[2] if len(sys.argv) > 2 else "figures/play.png"))
    else:
        print(screenshot_episode(sys.argv[1] if len(sys.argv) > 1 else "figures/viewer.png"))
