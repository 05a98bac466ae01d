"""Headless Debian chromium driven by Selenium, for the viewer tests and its screenshot script.

The driver is named by path and SE_OFFLINE is set: selenium-manager never looks on the network.
"""

from __future__ import annotations

import os
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")

# Counts pixels of the skeleton colours on the frame canvas (PNG frames: exact colours but for
# anti-aliased edges, hence the tolerance).
COUNT_SKELETON_JS = """
const c = document.getElementById('frame');
const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
let left = 0, right = 0;
const near = (i, r, g, b) => Math.abs(d[i] - r) + Math.abs(d[i + 1] - g) + Math.abs(d[i + 2] - b) < 60;
for (let i = 0; i < d.length; i += 4) {
  if (near(i, 0, 255, 0)) left++;
  else if (near(i, 255, 0, 255)) right++;
}
return [left, right, c.width, c.height];
"""


def start_chromium(width: int = 1400, height: int = 1000):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    for p in (CHROMIUM, CHROMEDRIVER):
        if not p.exists():
            raise RuntimeError(f"{p} is missing: the viewer tests need Debian's chromium and chromium-driver")
    os.environ["SE_OFFLINE"] = "1"
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-extensions",
        "--no-first-run",
        "--disable-background-networking",
        f"--window-size={width},{height}",
    ):
        opts.add_argument(arg)
    service = Service(executable_path=str(CHROMEDRIVER))
    driver = webdriver.Chrome(service=service, options=opts)
    try:
        driver.set_page_load_timeout(30)
        driver.set_script_timeout(30)
    except Exception:
        driver.quit()
        raise
    return driver


def log_in(driver, base_url: str, key: str) -> None:
    from selenium.webdriver.common.by import By

    driver.get(f"{base_url}/viewer")
    box = driver.find_element(By.ID, "key")
    box.clear()
    box.send_keys(key)
    driver.find_element(By.ID, "use-key").click()
