"""The committed link certificate (docs/certificate/paper-link.html) in headless Chromium: it
renders without an error, fetches nothing but itself, and draws every figure."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from protocols.wire.certificate import extract_manifest
from tests.web.conftest import Page

pytestmark = [pytest.mark.timeout(60), pytest.mark.xdist_group("web")]

PAGE = Path(__file__).resolve().parents[2] / "docs" / "certificate" / "paper-link.html"


def test_the_certificate_renders_self_contained_with_every_figure(chromium: Any) -> None:
    page = Page(chromium)
    try:
        url = PAGE.as_uri()
        page.page.goto(url)
        page.page.wait_for_load_state("load")
        assert page.errors == []
        assert page.requests == [url]  # no stylesheet, font, image or script from elsewhere
        assert page.js("document.title") == "Link certificate: purdue-demo"
        sizes = page.js(
            "[...document.querySelectorAll('figure svg')].map(s => {"
            " const r = s.getBoundingClientRect(); return [r.width, r.height,"
            " s.querySelectorAll('path, text').length]; })"
        )
        assert len(sizes) == 3
        for width, height, marks in sizes:
            assert width > 300 and height > 150 and marks > 20
        # the manifest the ground reads is what the browser sees in the page
        manifest = page.js("JSON.parse(document.getElementById('skylane-certificate').textContent)")
        assert manifest == extract_manifest(PAGE.read_text())
        headings = page.js("[...document.querySelectorAll('h3')].map(h => h.textContent)")
        for h in ("Safety constants", "The lambda distribution", "Capacity per closed loop",
                  "Assumptions under which each number holds"):  # fmt: skip
            assert h in headings
    finally:
        page.close()
