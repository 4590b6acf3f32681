"""Open a page in headless Chromium (Debian's ``chromium`` + ``chromium-driver``, via selenium).

:func:`load_page` returns what a reader's browser would report: the console messages of severity
SEVERE (errors) and the natural width of every image, after the page's load event.
"""

from __future__ import annotations

import shutil
from pathlib import Path

#: where Debian installs the browser and its driver (``apt-get install chromium chromium-driver``)
CHROMIUM_CANDIDATES = ("chromium", "chromium-browser", "google-chrome")
DRIVER_CANDIDATES = ("chromedriver",)


def _which(names) -> str | None:
    for name in names:
        found = shutil.which(name)
        if found:
            return found
    return None


def browser_missing_reason() -> str | None:
    """Why the browser tests cannot run here, or None when they can."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    if _which(CHROMIUM_CANDIDATES) is None:
        return "no chromium binary on PATH (apt-get install chromium chromium-driver)"
    if _which(DRIVER_CANDIDATES) is None:
        return "no chromedriver on PATH (apt-get install chromium-driver)"
    return None


#: the first screen a reader sees: a common laptop viewport [CSS px]
FIRST_SCREEN = (1366, 768)


def load_page(
    url_or_path: str | Path,
    *,
    timeout_s: float = 60.0,
    screenshot: str | Path | None = None,
    window: tuple[int, int] = FIRST_SCREEN,
    script: str | None = None,
) -> dict:
    """Load a page headless and report its console errors and image widths.

    Parameters
    ----------
    screenshot : path, optional
        Write a PNG of the first screen (the viewport ``window``, not the whole page) there.
    window : (int, int)
        Width and height of the viewport [CSS px].
    script : str, optional
        JavaScript run after the load event; its return value is ``result``.

    Returns
    -------
    dict
        ``errors``: list of console messages of level SEVERE; ``images``: list of
        ``(alt, naturalWidth, complete)``; ``title``: the document title; ``viewport``: the
        inner width and height; ``result``: what ``script`` returned.
    """
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    url = url_or_path if str(url_or_path).startswith(("file:", "http:")) else None
    if url is None:
        url = Path(url_or_path).resolve().as_uri()
    options = webdriver.ChromeOptions()
    options.binary_location = _which(CHROMIUM_CANDIDATES)
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(arg)
    options.add_argument("--hide-scrollbars")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(
        service=Service(executable_path=_which(DRIVER_CANDIDATES)), options=options
    )
    try:
        driver.set_page_load_timeout(timeout_s)
        driver.set_window_size(*window)
        # the outer window includes the browser's frame: size it so that the viewport is `window`
        inner = driver.execute_script("return [window.innerWidth, window.innerHeight];")
        driver.set_window_size(2 * window[0] - inner[0], 2 * window[1] - inner[1])
        driver.get(url)
        driver.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "if (document.readyState === 'complete') { done(); }"
            "else { window.addEventListener('load', () => done()); }"
        )
        images = driver.execute_script(
            "return Array.from(document.images).map(i => [i.alt, i.naturalWidth, i.complete]);"
        )
        errors = [e["message"] for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
        viewport = driver.execute_script("return [window.innerWidth, window.innerHeight];")
        result = driver.execute_script(script) if script else None
        if screenshot is not None:
            driver.save_screenshot(str(screenshot))
        return {
            "errors": errors,
            "images": images,
            "title": driver.title,
            "viewport": viewport,
            "result": result,
        }
    finally:
        driver.quit()
