"""Viewer in headless Chromium (Playwright + Debian's /usr/bin/chromium): rendering, sliders, offline export."""

from __future__ import annotations

import io
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from viewer_fixtures import write_batch_dir, write_run_dir  # noqa: E402

from jaxadmm.viewer import export_html, serve  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 1100, "height": 700}
SCENE_WIDTH = 740  # the GUI panel (with its red/blue convergence plot) lies to the right of this
BOTTOM = 100  # the axes gizmo (live) and the blue playback bar (offline) lie in the bottom rows
SHOT_DIR = Path(os.environ.get("JAXADMM_VIEWER_SHOTS", tempfile.gettempdir()))


def _skip_reason() -> str | None:
    if not Path(CHROMIUM).exists():
        return f"{CHROMIUM} not found (run .ci/install_browser.sh)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install playwright==1.66.0)"
    return None


pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(_skip_reason() is not None, reason=_skip_reason() or ""),
]


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return write_run_dir(tmp_path_factory.mktemp("browser") / "run")


def open_page(browser, url: str, viewport: dict = VIEWPORT):
    page = browser.new_page(viewport=viewport)
    page.set_default_timeout(
        90_000
    )  # software WebGL on a busy 2-core runner can take tens of seconds a frame
    page.goto(url)
    page.add_style_tag(content=".mantine-Notifications-root{display:none !important}")
    return page


def screenshot(page) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(np.int16)


def scene_area(img: np.ndarray) -> np.ndarray:
    return img[:-BOTTOM, :SCENE_WIDTH]


def team_pixels(img: np.ndarray) -> dict[str, int]:
    """Pixels of the scene area close to the saturated team colours red, blue, green."""
    r, g, b = np.moveaxis(scene_area(img), -1, 0)
    return {
        "red": int(((r > 170) & (g < 90) & (b < 90)).sum()),
        "blue": int(((b > 170) & (r < 100) & (g < 130)).sum()),
        "green": int(((g > 120) & (r < 110) & (b < 110)).sum()),
    }


def changed_pixels(a: np.ndarray, b: np.ndarray) -> int:
    return int((np.abs(scene_area(a) - scene_area(b)).sum(-1) > 40).sum())


def poll(page, predicate, timeout: float = 60.0) -> np.ndarray:
    """Screenshots until ``predicate(img)`` holds; fails after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        img = screenshot(page)
        if predicate(img):
            return img
        assert time.monotonic() < deadline, f"timed out; team pixels {team_pixels(img)}"
        time.sleep(0.25)


def wait_until(cond, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.05)


def rendered(img: np.ndarray) -> bool:
    return all(v > 40 for v in team_pixels(img).values())


def save(page, name: str) -> None:
    SHOT_DIR.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOT_DIR / name))


def test_scene_renders_and_sliders_drive_it(browser, run_dir):
    app = serve(run_dir, port=0, block=False)
    try:
        app.time_slider.value = 2.0
        page = open_page(browser, f"http://127.0.0.1:{app.get_port()}/")
        first = poll(page, rendered)
        save(page, "viewer_run.png")

        page.get_by_role("slider").first.focus()
        page.keyboard.press("End")
        wait_until(lambda: app.time_slider.value == app.time_slider.max)
        moved = poll(page, lambda img: changed_pixels(first, img) > 2000)

        iterate_slider = page.get_by_role("slider").nth(2)
        assert iterate_slider.get_attribute("aria-valuemax") == "5"
        iterate_slider.focus()
        page.keyboard.press("Home")
        wait_until(lambda: app.iterate == 0)
        poll(page, lambda img: changed_pixels(moved, img) > 2000)
        page.close()
    finally:
        app.stop()


def test_batch_grid_renders(browser, tmp_path):
    app = serve(write_batch_dir(tmp_path / "batch", m=6), port=0, block=False)
    try:
        app.grid_toggle.value = True
        app.time_slider.value = 2.0
        page = open_page(browser, f"http://127.0.0.1:{app.get_port()}/")
        poll(page, rendered)
        save(page, "viewer_batch.png")
        page.close()
    finally:
        app.stop()


def test_exported_html_plays_offline(browser, run_dir, tmp_path):
    out = export_html(run_dir, tmp_path / "run.html")
    page = open_page(
        browser, out.as_uri(), viewport={"width": 720, "height": 480}
    )  # no GUI panel offline
    first = poll(page, rendered)
    poll(page, lambda img: changed_pixels(first, img) > 1000, timeout=20.0)
    page.close()
