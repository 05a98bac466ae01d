"""Regenerate docs/img/viewer.png: the clip viewer in headless chromium over a small sample warehouse.

    python bench/screenshot_viewer.py [--out docs/img/viewer.png]

Builds the warehouse of bench/viewer_data.py in a temporary folder, serves the API on loopback,
logs in with a fresh key, opens a clip with video and saves a screenshot of the page.
"""

from __future__ import annotations

import argparse
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run by path, like the other benches

import uvicorn  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import Select, WebDriverWait  # noqa: E402

from api.clip_ids import encode_clip_id  # noqa: E402
from api.keys import KeyStore  # noqa: E402
from api.main import create_app  # noqa: E402
from api.server import uvicorn_config  # noqa: E402
from api.settings import ApiSettings  # noqa: E402
from bench.viewer_browser import log_in, start_chromium  # noqa: E402
from bench.viewer_data import build_viewer_warehouse  # noqa: E402
from openego_assets.licenses import LICENSES  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(out: Path, *, wait_s: float = 60.0) -> Path:
    with tempfile.TemporaryDirectory() as tmp:
        data_dir = Path(tmp)
        truth = build_viewer_warehouse(data_dir, width=480, height=360)
        key = KeyStore.for_data_dir(data_dir).create("screenshot", ["hocap", "egodex", "hot3d"], LICENSES)[0]
        settings = ApiSettings(data_dir=data_dir, rate_per_s=0, query_deadline_s=30)
        port = _free_port()
        server = uvicorn.Server(uvicorn_config(create_app(settings), settings, port=port))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        driver = None
        try:
            deadline = time.monotonic() + 30
            while not server.started:
                if time.monotonic() > deadline or not thread.is_alive():
                    raise RuntimeError("uvicorn did not start")
                time.sleep(0.05)
            driver = start_chromium(1400, 1150)
            url = f"http://127.0.0.1:{port}"
            log_in(driver, url, key)
            wait = WebDriverWait(driver, wait_s)
            wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, "#clips li[data-clip-id]"))
            Select(driver.find_element(By.ID, "f-source")).select_by_value("hocap")
            driver.find_element(By.ID, "search-btn").click()
            prim = truth["hocap/demo_0000"].primitives[1]
            clip = encode_clip_id(prim.primitive_id)
            wait.until(lambda d: d.find_elements(By.CSS_SELECTOR, f'#clips li[data-clip-id="{clip}"]'))
            driver.find_element(By.CSS_SELECTOR, f'#clips li[data-clip-id="{clip}"]').click()
            wait.until(lambda d: d.find_element(By.ID, "frame").get_attribute("data-frame") == "0")
            traj = driver.find_element(By.ID, "traj")
            wait.until(lambda d: d.execute_script("return arguments[0].naturalWidth", traj) > 0)
            slider = driver.find_element(By.ID, "frame-slider")
            mid = int(slider.get_attribute("max")) // 2
            driver.execute_script(
                "arguments[0].value = arguments[1]; arguments[0].dispatchEvent(new Event('input'))",
                slider,
                mid,
            )
            wait.until(lambda d: d.find_element(By.ID, "frame").get_attribute("data-frame") == str(mid))
            out.parent.mkdir(parents=True, exist_ok=True)
            driver.save_screenshot(str(out))
        finally:
            if driver is not None:
                driver.quit()
            server.should_exit = True
            thread.join(timeout=10)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs/img/viewer.png"
    )
    a = ap.parse_args()
    print(f"wrote {screenshot(a.out)}")


if __name__ == "__main__":
    main()
