"""``rgbt report --html``: one self-contained page, tested in a real headless browser.

The browser is the system's Chromium (Debian: ``apt-get install -y chromium``; ``RGBT_CHROMIUM`` names another
binary) driven by the ``playwright`` Python package (the ``dev`` extra) with ``executable_path`` set, so
playwright's own browser download is never used. Without either, the browser test is skipped and says why.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

pytest.importorskip("matplotlib", reason="the report's plots need matplotlib (the plots extra)")

from helpers import report_calibration, small_report_rig  # noqa: E402

from rgbt.cli import main  # noqa: E402
from rgbt.report_html import overlay_pairs, write_html_report  # noqa: E402
from rgbt.sidecar import with_full_errors  # noqa: E402

CHROMIUM = os.environ.get("RGBT_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("html")
    cal = report_calibration(small_report_rig(), root, n_pairs=12, n_checks=2)
    assert main(["report", str(cal), "--out", str(root / "report"), "--html"]) == 0
    return cal, root / "report" / "report.html"


def test_page_is_self_contained(report):
    cal, page = report
    text = page.read_text()
    srcs = re.findall(r'(?:src|href)="([^"]*)"', text)
    assert srcs and all(s.startswith(("data:", "#")) for s in srcs), [s[:40] for s in srcs if not s.startswith("data:")]
    assert "http://" not in text and "https://" not in text
    n_pairs = len(overlay_pairs(with_full_errors(cal)))
    assert n_pairs == 3 + 2  # the 3 held-out pairs (a quarter of 12) and the 2 check scenes
    assert text.count('<section class="pair"') == n_pairs
    assert text.count("data:image/png;base64,") == 4  # every plot of the report (no sample pair images: no overlay.png)
    for words in ("Summary: registration error", "each board's own plane", "Cameras", "fx", "Warnings",
                  "Parallax"):
        assert words in text
    # the function alone draws its own plots
    again = write_html_report(cal, page.parent / "again.html")
    assert again.read_text().count("data:image/png;base64,") == 3


def _browser():
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install "
                                     "playwright, or the dev extra)")
    if not (Path(CHROMIUM).is_file() and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install -y chromium, or set RGBT_CHROMIUM)")
    return playwright


def test_page_in_a_headless_browser(report):
    playwright = _browser()
    _, page_path = report
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            problems: list[str] = []
            page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type in (
                "error", "warning") else None)
            page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
            page.on("request", lambda r: problems.append(f"request: {r.url[:60]}") if not r.url.startswith(
                ("file:", "data:")) else None)
            page.goto(page_path.as_uri())
            page.wait_for_load_state("load")
            # every image is embedded and decodes
            imgs = page.evaluate("Array.from(document.images).map(i => [i.src.slice(0, 11), i.naturalWidth])")
            assert imgs and all(src == "data:image/" and w > 0 for src, w in imgs), imgs
            sec = page.locator("section.pair").first
            stage = sec.locator(".stage")
            sec.locator("input.mix").fill("10")
            a = stage.screenshot()
            sec.locator("input.mix").fill("90")
            b = stage.screenshot()
            assert a != b  # the swipe moved
            sec.locator("select.mode").select_option("blend")
            c = stage.screenshot()
            assert c not in (a, b)
            sec.locator("button.zin").click()
            assert sec.locator(".zlabel").inner_text() == "200%"
            assert stage.screenshot() != c
            sec.locator("button.zreset").click()
            assert sec.locator(".zlabel").inner_text() == "100%"
            assert problems == []
        finally:
            browser.close()
