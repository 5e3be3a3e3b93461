"""Open a page in real headless Chromium: a screenshot PNG and the page's broken images.

Uses Selenium with the system's Chromium and chromedriver (Debian: ``apt-get install chromium
chromium-driver``; Selenium comes with the ``test`` extra). The driver is always given by path,
so Selenium Manager never runs (it would try to download a browser).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CHROMIUM = os.environ.get("CAST_RLLIB_CHROMIUM", "/usr/bin/chromium")
CHROMEDRIVER = os.environ.get("CAST_RLLIB_CHROMEDRIVER", "/usr/bin/chromedriver")

_BROKEN_IMAGES = """
return Array.from(document.images)
    .filter(img => !img.complete || img.naturalWidth === 0)
    .map(img => (img.getAttribute('src') || '').slice(0, 120));
"""
_LINKS = "return Array.from(document.links).map(a => a.getAttribute('href'));"
_IMAGES_DONE = "return Array.from(document.images).every(img => img.complete);"


def chromium_available() -> bool:
    """Whether the system Chromium and its chromedriver are installed."""
    return Path(CHROMIUM).is_file() and Path(CHROMEDRIVER).is_file()


@dataclass
class PageCheck:
    """What a headless browser saw of one page."""

    url: str
    title: str
    screenshot: Path
    images: int  # <img> elements on the page
    broken_images: list[str] = field(default_factory=list)  # their src (cut), naturalWidth 0
    links: list[str] = field(default_factory=list)  # every <a>'s href
    tables: int = 0  # <table> elements
    text: str = ""  # the rendered text (document.body.innerText)


def set_viewport(driver: Any, width: int, height: int) -> None:
    """Make the page's viewport (what a screenshot shows) exactly ``width`` x ``height``."""
    driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
        "width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})


@contextmanager
def headless_chromium(width: int = 1280, height: int = 900) -> Iterator[Any]:
    """A Selenium ``webdriver.Chrome`` on the system Chromium, headless, with a ``width`` x
    ``height`` viewport; quit on exit."""
    if not chromium_available():
        raise FileNotFoundError(
            f"headless browser: need {CHROMIUM} and {CHROMEDRIVER} (Debian: apt-get install "
            "chromium chromium-driver)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
                "--hide-scrollbars", "--force-device-scale-factor=1",
                f"--window-size={width},{height}"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        set_viewport(driver, width, height)
        yield driver
    finally:
        driver.quit()


def check_page(url: str, screenshot: str | Path, *, wait_css: str | None = None,
               timeout: float = 60.0, width: int = 1280, height: int = 900,
               full_page: bool = False) -> PageCheck:
    """Load ``url`` (waiting for the document, its images and, if given, an element matching
    ``wait_css``; at most ``timeout`` seconds each), save a PNG screenshot (``full_page``: as
    tall as the document) and list the images that did not load, the links and tables."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions
    from selenium.webdriver.support.ui import WebDriverWait

    screenshot = Path(screenshot)
    screenshot.parent.mkdir(parents=True, exist_ok=True)
    with headless_chromium(width, height) as driver:
        driver.get(url)
        wait = WebDriverWait(driver, timeout)
        wait.until(lambda d: d.execute_script("return document.readyState") == "complete")
        if wait_css:
            wait.until(expected_conditions.visibility_of_element_located(
                (By.CSS_SELECTOR, wait_css)))
        wait.until(lambda d: d.execute_script(_IMAGES_DONE))
        if full_page:
            tall = driver.execute_script("return document.documentElement.scrollHeight")
            set_viewport(driver, width, max(height, int(tall)))
        driver.save_screenshot(str(screenshot))
        return PageCheck(url=url, title=driver.title, screenshot=screenshot,
                         images=driver.execute_script("return document.images.length"),
                         broken_images=list(driver.execute_script(_BROKEN_IMAGES)),
                         links=list(driver.execute_script(_LINKS)),
                         tables=driver.execute_script("return document.querySelectorAll("
                                                      "'table').length"),
                         text=driver.execute_script("return document.body.innerText"))
