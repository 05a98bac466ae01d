"""The clip viewer (issue 13) in Debian's headless chromium against the app on loopback: login,
filters, the frame with the skeleton, the timeline, gating by key; plus its HTTP endpoints."""

from __future__ import annotations

import time

import httpx
import pytest
from live_server import LiveServer
from selenium.common.exceptions import StaleElementReferenceException
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select, WebDriverWait

from api.clip_ids import encode_clip_id
from api.keys import KeyStore
from api.main import create_app
from api.settings import ApiSettings
from bench.viewer_browser import COUNT_SKELETON_JS, log_in, start_chromium
from bench.viewer_data import build_viewer_warehouse
from openego_assets.licenses import LICENSES

WAIT_S = 30


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("viewer")
    truth = build_viewer_warehouse(data_dir)
    store = KeyStore.for_data_dir(data_dir)
    keys = {
        "all": store.create("all", ["hocap", "egodex", "hot3d"], LICENSES)[0],
        "no_hocap": store.create("no-hocap", ["egodex", "hot3d"], LICENSES)[0],
    }
    app = create_app(ApiSettings(data_dir=data_dir, rate_per_s=0, query_deadline_s=20))
    with LiveServer(app) as s:
        yield {"url": s.url, "keys": keys, "truth": truth}


@pytest.fixture(scope="module")
def browser():
    driver = start_chromium()
    try:
        yield driver
    finally:
        driver.quit()


def _wait(driver, cond, what: str):
    # The page re-renders lists while a condition looks at them: a stale element is "not yet".
    wait = WebDriverWait(driver, WAIT_S, ignored_exceptions=[StaleElementReferenceException])
    return wait.until(lambda d: cond(d), message=what)


def _listed(driver) -> list[tuple[str, str]]:
    """(clip id, source) of the listed clips, read in one script (no element can go stale)."""
    rows = driver.execute_script(
        "return [...document.querySelectorAll('#clips li[data-clip-id]')]"
        ".map(li => [li.dataset.clipId, li.dataset.source])"
    )
    return [tuple(r) for r in rows]


def _all_listed(driver) -> list[tuple[str, str]]:
    """Every page of the current query (clicks More until it is gone)."""
    for _ in range(50):
        more = driver.find_element(By.ID, "more")
        if not more.is_displayed():
            break
        n = len(_listed(driver))
        more.click()
        _wait(driver, lambda d, n=n: len(_listed(d)) > n, "the next page")
    return _listed(driver)


def _hocap_clip(srv) -> str:
    prim = srv["truth"]["hocap/demo_0000"].primitives[0]
    return encode_clip_id(prim.primitive_id)


def test_page_is_local_files_under_a_strict_csp(srv):
    r = httpx.get(f"{srv['url']}/viewer", timeout=10)
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    csp = r.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "script-src 'self'" in csp and "unsafe-inline" not in csp
    for name in ("viewer.js", "viewer.css"):
        f = httpx.get(f"{srv['url']}/viewer/{name}", timeout=10)
        assert f.status_code == 200 and "http://" not in f.text and "https://" not in f.text
    assert "https://" not in r.text and "http://" not in r.text
    assert httpx.get(f"{srv['url']}/viewer/../main.py", timeout=10).status_code == 404
    assert httpx.get(f"{srv['url']}/viewer/secret.txt", timeout=10).status_code == 404


def test_endpoints_are_gated_like_the_joints(srv):
    clip = _hocap_clip(srv)
    full = {"X-API-Key": srv["keys"]["all"]}
    limited = {"X-API-Key": srv["keys"]["no_hocap"]}
    unknown = encode_clip_id("hocap/demo_0000#does-not-exist")
    for path in ("view", "frames/0.jpg", "frames/0.png", "trajectories.png"):
        url = f"{srv['url']}/v1/clips/{clip}/{path}"
        ok = httpx.get(url, headers=full, timeout=30)
        assert ok.status_code == 200, (path, ok.text)
        hidden = httpx.get(url, headers=limited, timeout=30)
        missing = httpx.get(f"{srv['url']}/v1/clips/{unknown}/{path}", headers=limited, timeout=30)
        # A hidden source's clip answers exactly like a clip that does not exist.
        assert hidden.status_code == missing.status_code == 404 and hidden.content == missing.content
        assert httpx.get(url, timeout=10).status_code == 401
        assert httpx.get(url, headers={"X-API-Key": "oek_bogus"}, timeout=10).status_code == 401
    v = httpx.get(f"{srv['url']}/v1/clips/{clip}/view", headers=full, timeout=30).json()
    assert v["recording"]["has_video"] and v["recording"]["camera"] == "pinhole"
    assert [t["current"] for t in v["timeline"]].count(True) == 1
    scores = v["timeline"][0]["scores"]
    assert scores["actor_agreement"] == 0.5 and scores["coverage"] == 1.0 and scores["onset_drift_s"] == 0.0
    # A recording without scores (the table has none of its primitives): empty, not an error.
    other = encode_clip_id(srv["truth"]["egodex/add_remove_lid/0"].primitives[0].primitive_id)
    w = httpx.get(f"{srv['url']}/v1/clips/{other}/view", headers=full, timeout=30).json()
    assert w["timeline"] and all(t["scores"] == {} for t in w["timeline"])
    assert not w["recording"]["has_video"]
    n = v["frames"]["count"]
    beyond = httpx.get(f"{srv['url']}/v1/clips/{clip}/frames/{n}.png", headers=full, timeout=30)
    assert beyond.status_code == 404
    frame = httpx.get(f"{srv['url']}/v1/clips/{clip}/frames/0.jpg", headers=full, timeout=30)
    assert frame.headers["content-type"] == "image/jpeg" and frame.headers["x-openego-background"] == "video"


def test_a_bad_key_gets_the_login_message(srv, browser):
    log_in(browser, srv["url"], "oek_not-a-real-key")
    msg = browser.find_element(By.ID, "login-msg")
    _wait(browser, lambda d: msg.is_displayed(), "the login message")
    assert "not accepted" in msg.text
    assert not browser.find_element(By.ID, "app").is_displayed()


def test_filters_change_the_list(srv, browser):
    log_in(browser, srv["url"], srv["keys"]["all"])
    _wait(browser, lambda d: _listed(d), "clips listed")
    every = _all_listed(browser)
    assert {s for _, s in every} == {"hocap", "egodex", "hot3d"}
    Select(browser.find_element(By.ID, "f-source")).select_by_value("hot3d")
    browser.find_element(By.ID, "search-btn").click()
    _wait(browser, lambda d: _listed(d) and {s for _, s in _listed(d)} == {"hot3d"}, "only hot3d")
    hot3d = _all_listed(browser)
    expected = len(srv["truth"]["hot3d/P0001_0a2c3f"].primitives)
    assert len(hot3d) == expected
    # Text search over the labels: a word of one label only, across sources again.
    Select(browser.find_element(By.ID, "f-source")).select_by_value("")
    label = srv["truth"]["egodex/add_remove_lid/0"].primitives[0].label
    browser.find_element(By.ID, "f-text").send_keys(label)
    browser.find_element(By.ID, "search-btn").click()
    _wait(browser, lambda d: _listed(d) and _listed(d) != hot3d, "the text search")
    labels = [li.text for li in browser.find_elements(By.CSS_SELECTOR, "#clips li[data-clip-id] .label")]
    assert labels[0] == label  # the best match first
    browser.find_element(By.ID, "f-text").clear()


def test_a_clip_shows_its_skeleton_on_the_video_and_its_timeline(srv, browser):
    log_in(browser, srv["url"], srv["keys"]["all"])
    _wait(browser, lambda d: _listed(d), "clips listed")
    clip = _hocap_clip(srv)
    Select(browser.find_element(By.ID, "f-source")).select_by_value("hocap")
    browser.find_element(By.ID, "search-btn").click()
    _wait(browser, lambda d: (clip, "hocap") in _listed(d), "the hocap clip listed")
    browser.find_element(By.CSS_SELECTOR, f'#clips li[data-clip-id="{clip}"]').click()
    _wait(browser, lambda d: d.find_element(By.ID, "frame").get_attribute("data-frame") == "0", "frame 0")
    left, right, w, h = browser.execute_script(COUNT_SKELETON_JS)
    assert (w, h) == (320, 240)
    assert left + right > 150, (left, right)
    assert "video frame" in browser.find_element(By.ID, "frame-note").text
    # The same frame without the overlay has (almost) none of the skeleton colours.
    browser.find_element(By.ID, "overlay").click()
    _wait(browser, lambda d: sum(d.execute_script(COUNT_SKELETON_JS)[:2]) < 20, "the frame without skeleton")
    browser.find_element(By.ID, "overlay").click()
    _wait(browser, lambda d: sum(d.execute_script(COUNT_SKELETON_JS)[:2]) > 150, "the skeleton again")
    # The timeline: every primitive of the recording, this one (only) highlighted.
    segs = browser.find_elements(By.CSS_SELECTOR, "#timeline .prim")
    assert len(segs) == len(srv["truth"]["hocap/demo_0000"].primitives)
    current = browser.find_elements(By.CSS_SELECTOR, "#timeline .prim.current")
    assert [c.get_attribute("data-clip-id") for c in current] == [clip]
    rows = browser.find_elements(By.CSS_SELECTOR, "#timeline-table tr.current")
    assert [r.get_attribute("data-clip-id") for r in rows] == [clip]
    assert "actor_agreement 0.500" in rows[0].text  # its scores, from primitive_scores
    # Clicking another primitive of the timeline opens it and moves the highlight.
    other = next(s for s in segs if s.get_attribute("data-clip-id") != clip)
    other_id = other.get_attribute("data-clip-id")
    other.click()
    _wait(
        browser,
        lambda d: (
            [c.get_attribute("data-clip-id") for c in d.find_elements(By.CSS_SELECTOR, ".prim.current")]
            == [other_id]
        ),
        "the highlight on the clicked primitive",
    )
    traj = browser.find_element(By.ID, "traj")
    _wait(browser, lambda d: d.execute_script("return arguments[0].naturalWidth", traj) > 0, "trajectories")


def test_play_steps_through_the_frames_and_pause_stops(srv, browser):
    log_in(browser, srv["url"], srv["keys"]["all"])
    _wait(browser, lambda d: _listed(d), "clips listed")
    clip = _hocap_clip(srv)
    Select(browser.find_element(By.ID, "f-source")).select_by_value("hocap")
    browser.find_element(By.ID, "search-btn").click()
    _wait(browser, lambda d: (clip, "hocap") in _listed(d), "the hocap clip listed")
    browser.find_element(By.CSS_SELECTOR, f'#clips li[data-clip-id="{clip}"]').click()
    frame = browser.find_element(By.ID, "frame")
    _wait(browser, lambda d: frame.get_attribute("data-frame") == "0", "frame 0")
    browser.find_element(By.ID, "play").click()
    _wait(browser, lambda d: int(frame.get_attribute("data-frame")) >= 2, "playing")
    browser.find_element(By.ID, "play").click()
    _wait(browser, lambda d: d.find_element(By.ID, "play").text == "Play", "paused")
    time.sleep(0.3)  # a frame asked for before the pause may still land
    stopped = frame.get_attribute("data-frame")
    time.sleep(0.6)  # > 5 frames at the recording's 10 fps
    assert frame.get_attribute("data-frame") == stopped


def test_fisheye_clip_without_video_is_drawn_on_a_blank_canvas(srv, browser):
    log_in(browser, srv["url"], srv["keys"]["all"])
    _wait(browser, lambda d: _listed(d), "clips listed")
    prim = srv["truth"]["hot3d/P0001_0a2c3f"].primitives[0]
    clip = encode_clip_id(prim.primitive_id)
    Select(browser.find_element(By.ID, "f-source")).select_by_value("hot3d")
    browser.find_element(By.ID, "search-btn").click()
    _wait(browser, lambda d: (clip, "hot3d") in _listed(d), "the hot3d clip listed")
    browser.find_element(By.CSS_SELECTOR, f'#clips li[data-clip-id="{clip}"]').click()
    _wait(browser, lambda d: "blank" in d.find_element(By.ID, "frame-note").text, "the blank-canvas note")
    assert "fisheye" in browser.find_element(By.ID, "clip-meta").text
    assert "no video" in browser.find_element(By.ID, "clip-meta").text
    left, right, _, _ = browser.execute_script(COUNT_SKELETON_JS)
    assert left + right > 100


def test_an_ungranted_source_never_appears(srv, browser):
    browser.execute_script("sessionStorage.clear()")
    log_in(browser, srv["url"], srv["keys"]["no_hocap"])
    _wait(browser, lambda d: _listed(d), "clips listed")
    listed = _all_listed(browser)
    assert listed and "hocap" not in {s for _, s in listed}
    options = [o.get_attribute("value") for o in Select(browser.find_element(By.ID, "f-source")).options]
    assert "hocap" not in options and "egodex" in options
    assert "hocap" not in browser.find_element(By.ID, "clips").text
