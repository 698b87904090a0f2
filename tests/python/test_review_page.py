"""`stream --report`'s review page in a real browser: headless Chromium from Debian's `chromium`
package, driven by Selenium through Debian's `chromium-driver` (both installed by
scripts/setup.sh; nothing is downloaded).

- The page of a real clip (the Udacity test video, `stream --stride 1`, the road models): no
  console error, nothing fetched from the network, the timeline drawn (its image loaded, natural
  size as the page says), a click on a track in the table shows its key frames (loaded
  images, the track's box marked), a click on a timeline row selects that row's track; a
  screenshot is saved to the test's tmp folder.
- A 10-minute drive with 400 tracks (`synth-drive`, the hidden helper that builds the same page
  from a made-up drive without video or models): the page stays under PAGE_LIMIT bytes, loads,
  and its load time is printed (not asserted: timings go in docs/stream.md).
- A drive with no track: the page says so.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "importance-cli"
ORT_LIB = ROOT / ".ort" / "lib" / "libonnxruntime.so"
# Relative to the repository root, where the binary runs: the page (and the screenshot in
# docs/stream.md) names the clip as a user would have typed it.
CLIP = Path("fixtures") / "real" / "udacity-vehicle-detection" / "test_video.mp4"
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
    return subprocess.run([str(BINARY), *args], capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)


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


def test_the_review_page_of_a_real_clip(browser: webdriver.Chrome, tmp_path: Path) -> None:
    page, tracks_json = tmp_path / "report.html", tmp_path / "tracks.json"
    done = run("stream", str(CLIP), "--models", "road", "--stride", "1", "--out", str(tmp_path / "r.jsonl"),
               "--report", str(page), "--tracks-out", str(tracks_json))  # fmt: skip
    assert done.returncode == 0, done.stderr
    data = page_data(page)
    tracks = data["tracks"]
    framed = [t for t in tracks if t["frames"]]
    assert tracks and framed, "the real clip has tracks, and ones with key frames"
    # The key frames are the video's pictures (not a blank canvas): the frame above the strip varies.
    for uri in data["images"].values():
        picture = Image.open(io.BytesIO(base64.b64decode(uri.split(",", 1)[1]))).convert("L")
        frame = picture.crop((0, 0, picture.width, picture.height - 26))
        dark = sum(frame.histogram()[:8]) / (frame.width * frame.height)
        assert dark < 0.5, f"a key frame without the video's picture ({dark:.0%} black)"
    assert [t["id"] for t in tracks] == data["layout"]["rows"], "the table is in the timeline's order"

    nav = open_page(browser, page)
    print(f"real clip page: {page.stat().st_size} bytes, load {nav['load']:.0f} ms")
    assert [u for u in fetched_urls(browser) if not u.startswith("data:")] == []
    # The timeline is drawn: loaded, at the size the page gives it.
    [[complete, width, height]] = images_loaded(browser, "img#timeline")
    assert complete and (width, height) == (data["layout"]["width"], data["layout"]["height"])
    assert browser.find_element(By.ID, "frames").is_displayed() is False
    rows = browser.find_elements(By.CSS_SELECTOR, "tr.track")
    assert len(rows) == len(tracks)

    # A click on the first track with key frames shows them.
    target = framed[0]
    browser.find_element(By.CSS_SELECTOR, f'tr.track[data-track="{target["id"]}"]').click()
    WebDriverWait(browser, 30).until(lambda d: d.find_elements(By.CSS_SELECTOR, "#frames .key-frame img"))
    WebDriverWait(browser, 30).until(lambda d: all(c for c, _, _ in images_loaded(d, "#frames .key-frame img")))
    shots = images_loaded(browser, "#frames .key-frame img")
    assert len(shots) == len(target["frames"]) and all(w > 0 and h > 0 for _, w, h in shots)
    assert browser.find_element(By.ID, "frames").is_displayed()
    assert f"Track {target['id']} " in browser.find_element(By.CSS_SELECTOR, "#frames h2").text
    marks = browser.find_elements(By.CSS_SELECTOR, "#frames .key-frame .mark")
    assert len(marks) == len(shots) and all(m.size["width"] > 0 and m.size["height"] > 0 for m in marks)
    selected = browser.find_elements(By.CSS_SELECTOR, "tr.track.selected")
    assert [r.get_attribute("data-track") for r in selected] == [str(target["id"])]
    browser.save_screenshot(str(tmp_path / "report.png"))

    # A click on the timeline's last row selects that row's track.
    timeline = browser.find_element(By.ID, "timeline")
    layout = data["layout"]
    row = len(layout["rows"]) - 1
    scale = timeline.size["height"] / layout["height"]
    y = (layout["top"] + (row + 0.5) * layout["row_height"]) * scale - timeline.size["height"] / 2
    webdriver.ActionChains(browser).move_to_element_with_offset(timeline, 0, int(y)).click().perform()
    selected = browser.find_elements(By.CSS_SELECTOR, "tr.track.selected")
    assert [r.get_attribute("data-track") for r in selected] == [str(layout["rows"][row])]
    assert console_errors(browser) == []

    # tracks.json summarises the same tracks.
    summary = json.loads(tracks_json.read_text())
    assert sorted(t["track_id"] for t in summary["tracks"]) == sorted(t["id"] for t in tracks)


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
