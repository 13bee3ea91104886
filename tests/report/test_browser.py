"""The report in a real browser: headless Chromium (Debian's ``chromium`` + ``chromium-driver``) via
selenium. Fails on a console error, an image that does not load, or a missing section; saves a
screenshot. Skips only where Chromium is absent *and* not under CI (``CI=true`` makes it fail)."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

from fleetmine.report import build_report

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--hide-scrollbars", "--window-size=1280,900")


def _chromium() -> tuple[str, str]:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    try:
        import selenium  # noqa: F401
    except ImportError:
        browser = None
    if browser and driver:
        return browser, driver
    message = f"headless Chromium needs chromium, chromium-driver and selenium (found: {browser=}, {driver=})"
    if os.environ.get("CI") == "true":
        pytest.fail(message + "; .ci/run installs them")
    pytest.skip(message)


@dataclass(frozen=True)
class PageCheck:
    console_errors: list[str]
    images: list[tuple[str, bool]]  # (alt, loaded)
    sections: list[str]


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    binary, driver_path = _chromium()
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


def _inspect(driver, page: Path, screenshot: Path | None = None) -> PageCheck:
    driver.get_log("browser")  # drop what an earlier page logged
    driver.get(page.resolve().as_uri())
    driver.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        "Promise.all([...document.images].map(i => i.complete ? null : new Promise(r => {i.onload = r; i.onerror = r;})))"
        ".then(() => done(true));")
    images = driver.execute_script("return [...document.images].map(i => [i.alt, i.complete && i.naturalWidth > 0]);")
    sections = driver.execute_script("return [...document.querySelectorAll('section.report-section')].map(s => s.id);")
    errors = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    if screenshot is not None:
        height = driver.execute_script("return document.documentElement.scrollHeight;")
        driver.set_window_size(1280, min(int(height), 6000))
        driver.save_screenshot(str(screenshot))
        driver.set_window_size(1280, 900)
    return PageCheck(console_errors=errors, images=[(a, bool(ok)) for a, ok in images], sections=sections)


def test_report_opens_cleanly_in_chromium(browser, mined_drive, tmp_path: Path) -> None:
    result = build_report(mined_drive.root, tmp_path / "report.html")
    shot = tmp_path / "report.png"
    check = _inspect(browser, result.path, shot)
    assert check.console_errors == []
    assert [alt for alt, ok in check.images if not ok] == []
    assert len(check.images) >= 6 + 3 + 1  # frames, track plots, recall by distance
    assert set(result.sections) <= set(check.sections)
    assert {"overview", "recording-drive", "mining-drive", "evaluation-drive"} <= set(check.sections)
    assert shot.stat().st_size > 50_000
    print(f"screenshot: {shot}")


def test_stage_sections_open_cleanly_in_chromium(browser, stage_writers, tmp_path: Path) -> None:
    """Discovery, adaptation and fleet sections (summaries and a ledger written here): every
    embedded gallery, map and plot loads."""
    for name in ("discovered", "adapted"):
        (tmp_path / name).mkdir()
    stage_writers.discovery(tmp_path / "discovered")
    stage_writers.adaptation(tmp_path / "adapted")
    stage_writers.ledger(tmp_path)
    result = build_report(tmp_path, tmp_path / "report.html")
    check = _inspect(browser, result.path, tmp_path / "stages.png")
    assert check.console_errors == []
    assert [alt for alt, ok in check.images if not ok] == []
    assert {"discovery", "galleries", "adaptation", "fleet"} <= set(check.sections)
    assert len(check.images) >= 2 + 3 + 3 + 2  # galleries + sizes/evaluation/map + AP plots + fleet plots


def test_the_check_catches_a_broken_page(browser, mined_drive, tmp_path: Path) -> None:
    """The same check fails on a page with a missing image, a console error and no sections."""
    page = tmp_path / "broken.html"
    page.write_text("<!DOCTYPE html><html><head><script>console.error('boom')</script></head>"
                    "<body><img alt='gone' src='missing.png'></body></html>")
    check = _inspect(browser, page)
    assert any("boom" in e for e in check.console_errors)
    assert ("gone", False) in check.images
    assert check.sections == []
