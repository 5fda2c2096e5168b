"""A page in headless Chromium (Debian's chromium + chromium-driver, through selenium): its
screenshot, its console errors (read through the DevTools log), its broken images and empty tables."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest


def chromium_available() -> bool:
    return bool(shutil.which("chromedriver") and (shutil.which("chromium") or shutil.which("chromium-browser")))


needs_chromium = pytest.mark.skipif(not chromium_available(),
                                    reason="needs Debian's chromium and chromium-driver (.ci/run installs them)")


@dataclass
class PageCheck:
    console_errors: list[str]
    images: int
    broken_images: list[str]
    tables: int
    empty_tables: int
    title: str


def render(html: Path, screenshot: Path, width: int = 1200) -> PageCheck:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", f"--window-size={width},900",
                "--no-first-run", "--disable-background-networking", "--disable-extensions"):
        opts.add_argument(arg)
    opts.binary_location = shutil.which("chromium") or shutil.which("chromium-browser") or ""
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
    try:
        driver.get(html.resolve().as_uri())
        height = driver.execute_script("return document.body.scrollHeight")
        driver.set_window_size(width, min(int(height) + 100, 16000))
        driver.save_screenshot(str(screenshot))
        broken = driver.execute_script(
            "return Array.from(document.images).filter(i => !i.complete || i.naturalWidth === 0).map(i => i.alt)")
        images = driver.execute_script("return document.images.length")
        tables = driver.execute_script("return document.querySelectorAll('table').length")
        empty = driver.execute_script(
            "return Array.from(document.querySelectorAll('table')).filter(t => t.querySelectorAll('td').length === 0).length")
        errors = [e["message"] for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        return PageCheck(errors, int(images), list(broken), int(tables), int(empty), driver.title)
    finally:
        driver.quit()
