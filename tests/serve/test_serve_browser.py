"""The page in a real headless Chromium (Debian's chromium + chromium-driver, driven by
selenium): it draws the program, redraws when a number is typed, marks a malformed
line at its line and column while the last good mesh stays, and shows a photo
result's crop and raw voxels.  Skipped where the browser or its driver is absent."""
from __future__ import annotations

import io
import shutil
import time

import numpy as np
import pytest
from serve_helpers import running, write_photo_folder

import img2prog
from img2prog.serve import load_session

webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e '.[test]')")

BROWSER = next((p for p in map(shutil.which, ["chromium", "chromium-browser", "google-chrome"]) if p), None)
DRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(BROWSER is None or DRIVER is None,
                                reason="no chromium / chromedriver here (apt-get install chromium chromium-driver)")

# A container has no GPU and no sandbox; SwiftShader gives WebGL in software.
FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--window-size=1280,800", "--disable-extensions", "--no-first-run"]
WAIT_S = 30


def chromium(*extra: str):
    """A headless Chromium through Debian's chromedriver (no driver or browser download)."""
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = BROWSER
    for flag in [*FLAGS, *extra]:
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(executable_path=DRIVER), options=opts)


@pytest.fixture(scope="module")
def browser():
    drv = chromium()
    yield drv
    drv.quit()


def state(drv) -> dict:
    return drv.execute_script("return window.img2prog ? JSON.parse(JSON.stringify(window.img2prog.state)) : null")


def wait_for(drv, test, what: str) -> dict:
    """The page's state once ``test(state)`` holds and the page has settled (the text's last
    edit answered, none waiting); fails after WAIT_S."""
    end = time.monotonic() + WAIT_S
    while time.monotonic() < end:
        s = state(drv)
        if s is not None and s["settled"] and test(s):
            return s
        time.sleep(0.05)
    raise AssertionError(f"the page never showed {what}; its state: {state(drv)}")


def select(drv, needle: str, occurrence: int = 0) -> None:
    """Put the editor's selection on ``needle`` (its ``occurrence``-th), so typing replaces it."""
    drv.execute_script("""
        const ta = document.getElementById('text'), [needle, n] = arguments;
        let at = -1;
        for (let k = 0; k <= n; k++) at = ta.value.indexOf(needle, at + 1);
        ta.focus(); ta.setSelectionRange(at, at + needle.length);""", needle, occurrence)


def drawn_pixels(drv) -> np.ndarray:
    """The main view as the screen shows it (RGB)."""
    from PIL import Image

    png = drv.find_element("id", "view").screenshot_as_png
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def shape_fraction(pic: np.ndarray) -> float:
    """Share of pixels far from the background (the floor grid's thin lines stay near it)."""
    return float((np.abs(pic - pic[2, 2]).sum(axis=2) > 90).mean())


def severe_logs(drv) -> list[str]:
    """The console's errors, less the 422 answers to malformed text (the browser logs each)."""
    return [e["message"] for e in drv.get_log("browser") if e["level"] == "SEVERE"
            and "favicon" not in e["message"] and "status of 422" not in e["message"]]


def test_edits_redraw_and_errors_show_at_their_place(browser):
    chair = img2prog.format(img2prog.sample("chair", 1, seed=0)[0])
    leg = "Draw(Leg, Cuboid, P=(-12, -7, -7), G=(8, 2, 2))"
    assert leg in chair  # the template this test edits
    with running(load_session(None)) as url:
        browser.get(url)
        first = wait_for(browser, lambda s: s["version"] >= 1, "a first mesh")
        assert first["error"] is None and first["vertices"] > 0
        assert first["bounds"][0][0] == 4  # the legs start at a0 = 16 - 12
        assert browser.find_element("id", "text").get_attribute("value").startswith(chair)
        if first["webgl"]:
            before = drawn_pixels(browser)
            assert first["frames"] > 0 and shape_fraction(before) > 0.02, "WebGL drew nothing"

        # longer legs, typed: the legs now start at a0 = 0 and are 12 tall
        select(browser, "-12")
        browser.switch_to.active_element.send_keys("-16")
        select(browser, "G=(8,")
        browser.switch_to.active_element.send_keys("G=(12,")
        longer = wait_for(browser, lambda s: s["bounds"][0][0] == 0 and s["voxels"] == first["voxels"] + 4 * 4 * 4,
                          "the longer legs (4 legs of 2 x 2, 4 voxels longer)")
        assert longer["version"] > first["version"] and longer["voxelBounds"][0][0] == 0 and longer["error"] is None
        if first["webgl"]:
            assert np.abs(drawn_pixels(browser) - before).sum(axis=2).astype(bool).mean() > 0.002, "not redrawn"

        # a malformed line at the end: marked at its line and column, the mesh stays
        text = browser.find_element("id", "text").get_attribute("value")
        line_no = len(text.split("\n"))  # the text ends with a newline: type on the empty last line
        bad = "Draw(Leg, Cuboid, P=(1, 2, x), G=(1, 1, 1))"
        col = bad.index("x") + 1
        browser.execute_script("const ta = document.getElementById('text'); ta.focus();"
                               "ta.setSelectionRange(ta.value.length, ta.value.length);")
        browser.switch_to.active_element.send_keys(bad)
        broken = wait_for(browser, lambda s: s["error"] and s["error"]["col"] == col and
                          browser.find_element("id", "text").get_attribute("value").endswith(bad), "the error")
        assert broken["error"]["line"] == line_no and "expected an integer" in broken["error"]["message"]
        assert broken["version"] == longer["version"] and broken["vertices"] == longer["vertices"]
        assert f"line {line_no}, col {col}" in browser.find_element("id", "status").text
        assert browser.find_element("css selector", "#gutter .err").text == str(line_no)
        assert browser.find_element("css selector", "#backdrop .err-col").text == "x"

        # fixed: drawn again with one part more
        select(browser, "x")
        browser.switch_to.active_element.send_keys("3")
        fixed = wait_for(browser, lambda s: s["error"] is None and s["version"] > broken["version"], "the fix")
        assert fixed["primitives"] == longer["primitives"] + 1
        print(f"\nlast edit: keystroke to redraw {fixed['editToDrawMs']:.0f} ms (debounce 100 ms), round trip "
              f"{fixed['roundTripMs']:.1f} ms (server {fixed['serverMs']:.1f} ms); WebGL: {fixed['webgl']}")

        # another template from the picker: its text, drawn
        from selenium.webdriver.support.ui import Select

        Select(browser.find_element("id", "pick")).select_by_visible_text("template table")
        table = wait_for(browser, lambda s: s["program"] == "template table" and s["version"] > fixed["version"],
                         "the table")
        assert table["error"] is None and browser.find_element("id", "text").get_attribute("value") == \
            img2prog.format(img2prog.sample("table", 1, seed=0)[0]) + "\n"

        resources = browser.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
        assert resources and all(r.startswith(url) for r in resources), resources  # nothing from the network
        assert not severe_logs(browser)


def test_a_photo_result_shows_its_crop_and_raw_voxels(browser, tmp_path):
    raw = write_photo_folder(tmp_path / "photo")
    with running(load_session(tmp_path / "photo")) as url:
        browser.get(url)
        s = wait_for(browser, lambda s: s["version"] >= 1 and s["raw"] is not None, "the photo's views")
        idx = np.argwhere(raw)
        assert s["raw"]["voxels"] == int(raw.sum())
        assert s["raw"]["bounds"] == [idx.min(axis=0).tolist(), (idx.max(axis=0) + 1).tolist()]
        photo = browser.find_element("id", "photo")
        assert photo.is_displayed() and browser.execute_script("return arguments[0].naturalWidth", photo) == 256
        assert browser.find_element("id", "raw-panel").is_displayed()
        assert "completed" in browser.find_element("id", "main-caption").text
        assert not severe_logs(browser)


def test_without_webgl_the_page_still_follows_the_text():
    drv = chromium("--disable-3d-apis")  # no WebGL at all: the state must still follow the text
    try:
        with running(load_session(None)) as url:
            drv.get(url)
            first = wait_for(drv, lambda s: s["version"] >= 1, "a first mesh")
            assert first["webgl"] is False and first["frames"] == 0 and first["vertices"] > 0
            assert "WebGL is not available" in drv.find_element("css selector", "#view .no-webgl").text
            select(drv, "-12")
            drv.switch_to.active_element.send_keys("-16")
            wait_for(drv, lambda s: s["bounds"][0][0] == 0 and s["version"] > first["version"], "the longer legs")
    finally:
        drv.quit()
