"""report.html in real headless Chromium: its tables are there and every embedded image decodes."""

from __future__ import annotations

import os
import re

import pytest

from eval.compare import run_compare

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
)


@pytest.mark.browser
def test_report_html_renders_in_headless_chromium(tmp_path, chromium_paths, chrome_profile, monkeypatch):
    webdriver = pytest.importorskip(
        "selenium.webdriver", reason="selenium missing; run: pip install selenium"
    )
    from selenium.webdriver.common.by import By

    browser, driver_path = chromium_paths
    html = run_compare(
        "EvalToyRus-v0",
        ["toy_zero", "toy_track"],
        out=tmp_path / "rep",
        subjects="7,8",
        episodes=1,
        seed=0,
        n_resamples=200,
        progress=False,
    )
    expected_tables = len(re.findall(r"<table[ >]", html.read_text()))
    monkeypatch.setenv("SE_OFFLINE", "true")  # never let Selenium Manager fetch anything
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={chrome_profile}"):
        options.add_argument(flag)
    service = webdriver.ChromeService(executable_path=driver_path, log_output=os.devnull)
    driver = webdriver.Chrome(options=options, service=service)
    try:
        driver.set_page_load_timeout(60)
        driver.get(html.resolve().as_uri())
        assert driver.title.startswith("EvalToyRus-v0")
        tables = driver.find_elements(By.TAG_NAME, "table")
        assert len(tables) == expected_tables >= 4
        # the headline (the env's key measures with verdicts) opens the report, then the run and the summary
        assert tables[0].find_element(By.TAG_NAME, "caption").text.startswith("Key measures of EvalToyRus-v0")
        assert "better" in tables[0].text or "worse" in tables[0].text or "no significant" in tables[0].text
        assert tables[2].find_element(By.TAG_NAME, "caption").text.startswith("Mean over episodes")
        assert len(tables[2].find_elements(By.CSS_SELECTOR, "tbody tr")) > 5
        images = driver.execute_script(
            "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.naturalHeight, "
            "i.src.slice(0, 22)]);"
        )
        assert len(images) == 5  # the headline chart and the four figures
        for complete, width, height, src in images:
            assert complete and width > 0 and height > 0
            assert src == "data:image/png;base64,"
        external = driver.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name)"
            ".filter(n => !n.startsWith('data:'));"
        )
        assert external == []
    finally:
        driver.quit()
