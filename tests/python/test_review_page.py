"""`stream --report`'s review page in a real browser: headless Chromium from Debian's `chromium`
package, driven by Selenium through Debian's `chromium-driver` (both installed by
scripts/setup.sh; nothing is downloaded).

- The page of a real clip (`stream --stride 1 --report` on the Udacity test video) joins this
  file when `stream`'s per-track flags are wired, with issue 34's `track_id` (pending).
- A 10-minute drive with 400 tracks (`synth-drive`, the hidden helper that builds the same page
  from a made-up drive without video or models): the page stays under PAGE_LIMIT bytes, loads,
  and its load time is printed (not asserted: timings go in docs/stream.md).
- A drive with no track: the page says so.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "importance-cli"
ORT_LIB = ROOT / ".ort" / "lib" / "libonnxruntime.so"
CLIP = ROOT / "fixtures" / "real" / "udacity-vehicle-detection" / "test_video.mp4"
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
# The stated bound of a 10-minute drive's page (docs/stream.md).
PAGE_LIMIT = 5 * 1024 * 1024

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.options import Options  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402


def run(*args: str) -> subprocess.CompletedProcess[str]:
    if not BINARY.exists():
        pytest.skip("target/release/importance-cli is not built")
    env = os.environ | {"ORT_DYLIB_PATH": str(ORT_LIB)}
    return subprocess.run([str(BINARY), *args], capture_output=True, text=True, env=env, timeout=300)


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[webdriver.Chrome]:
    assert CHROMIUM.exists() and CHROMEDRIVER.exists(), "scripts/setup.sh installs chromium and chromium-driver"
    options = Options()
    options.binary_location = str(CHROMIUM)
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-dev-shm-usage", "--window-size=1280,1600",
                f"--user-data-dir={tmp_path / 'chromium-profile'}"):  # fmt: skip
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    # A hang guard, not a timing: the load times are printed and recorded in docs/stream.md.
    driver.set_page_load_timeout(120)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(tmp_path / "chromium-profile", ignore_errors=True)


def open_page(driver: webdriver.Chrome, page: Path) -> dict[str, float]:
    driver.get(page.as_uri())
    WebDriverWait(driver, 60).until(lambda d: d.execute_script("return document.readyState") == "complete")
    nav = driver.execute_script(
        "const n = performance.getEntriesByType('navigation')[0];"
        "return {dom: n.domContentLoadedEventEnd, load: n.loadEventEnd};"
    )
    return nav


def console_errors(driver: webdriver.Chrome) -> list[dict[str, object]]:
    return [entry for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]


def fetched_urls(driver: webdriver.Chrome) -> list[str]:
    """What the page loaded besides itself: data: URIs only, for a self-contained page."""
    return driver.execute_script("return performance.getEntriesByType('resource').map(r => r.name)")


def page_data(page: Path) -> dict[str, object]:
    text = page.read_text()
    found = re.search(r'<script type="application/json" id="review-data">(.*?)</script>', text, re.S)
    assert found, "the page carries its data"
    return json.loads(found.group(1).replace("<\\/", "</"))


def images_loaded(driver: webdriver.Chrome, css: str) -> list[list[int]]:
    return driver.execute_script(
        "return [...document.querySelectorAll(arguments[0])]"
        ".map(i => [i.complete ? 1 : 0, i.naturalWidth, i.naturalHeight]);",
        css,
    )


def test_a_ten_minute_drive_keeps_a_small_page(browser: webdriver.Chrome, tmp_path: Path) -> None:
    page = tmp_path / "long.html"
    done = run("synth-drive", "--minutes", "10", "--tracks", "400", "--stride", "10", "--report", str(page))
    assert done.returncode == 0, done.stderr
    size = page.stat().st_size
    data = page_data(page)
    assert len(data["tracks"]) == 400
    framed = [t for t in data["tracks"] if t["frames"]]
    assert 0 < len(framed) <= 30 and all(len(t["frames"]) <= 3 for t in framed)
    assert size < PAGE_LIMIT, f"{size} bytes"
    nav = open_page(browser, page)
    print(f"10-minute drive, 400 tracks: {size} bytes, load {nav['load']:.0f} ms")
    [[complete, width, _]] = images_loaded(browser, "img#timeline")
    assert complete and width > 0
    assert len(browser.find_elements(By.CSS_SELECTOR, "tr.track")) == 400
    browser.find_element(By.CSS_SELECTOR, f'tr.track[data-track="{framed[-1]["id"]}"]').click()
    WebDriverWait(browser, 30).until(lambda d: d.find_elements(By.CSS_SELECTOR, "#frames .key-frame img"))
    assert console_errors(browser) == []


def test_a_drive_without_tracks_says_so(browser: webdriver.Chrome, tmp_path: Path) -> None:
    page = tmp_path / "empty.html"
    done = run("synth-drive", "--minutes", "0.5", "--tracks", "0", "--report", str(page))
    assert done.returncode == 0, done.stderr
    open_page(browser, page)
    assert "No track in this drive" in browser.find_element(By.ID, "no-tracks").text
    assert browser.find_elements(By.ID, "timeline") == []
    assert console_errors(browser) == []
