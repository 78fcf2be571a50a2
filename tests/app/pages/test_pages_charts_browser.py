"""A page with charts is usable within a second in Chromium, on a first visit and after.

How it is measured: Chromium (headless, through Playwright) opens each chart page of the live
server (a real uvicorn process on loopback). "Usable" is the later of two moments, both read
from the page's own Performance timeline, in milliseconds since the navigation began:
DOMContentLoaded (the HTML is parsed: tables, links and forms work) and the mark
"vitaceval:charts-drawn" that ``static/js/charts.js`` sets once plotly.js has drawn every
chart of the page (each ``[data-figure]`` then holds a plotly SVG, which the test also checks).
A first visit is a fresh browser context (an empty cache, so plotly.js is fetched, parsed and
compiled) on a server that has answered the page before; a second visit is the same context
opening the page again (plotly.js from the cache, not a byte fetched).

The budget is 1 s (``VITACEVAL_CHART_PAGE_MS``), asserted in every run. On a machine busier than
one process per core a page waits for a core about that much longer, so the limit is the budget
times the load per core (the one-minute load average over the cores, at least 1) times a margin
of 1.5 (``VITACEVAL_CHART_PAGE_MARGIN``): on a quiet machine, 1 s flat. The figures are printed
with the limit. Measured alone at load 1.7 per core: first visits 604–708 ms, second 142–222 ms.
"""

from __future__ import annotations

import os

import httpx
import pytest

from tests.app.pages.conftest import login

pytestmark = pytest.mark.browser
LIMIT_MS = float(os.environ.get("VITACEVAL_CHART_PAGE_MS", "1000"))
MARGIN = float(os.environ.get("VITACEVAL_CHART_PAGE_MARGIN", "1.5"))
CHART_PAGES = ("/tasks/vase_wipe", "/tasks/make_hamburger", "/tables/long-horizon",
               "/tables/ablation")
TIMING = """() => {
    const nav = performance.getEntriesByType('navigation')[0];
    const mark = performance.getEntriesByName('vitaceval:charts-drawn')[0];
    const js = performance.getEntriesByType('resource')
        .filter(e => e.name.includes('plotly.min.js'))[0];
    return {dcl: nav.domContentLoadedEventEnd, drawn: mark ? mark.startTime : null,
            figures: document.querySelectorAll('[data-figure]').length,
            drawnFigures: document.querySelectorAll('[data-figure].js-plotly-plot').length,
            transfer: js ? js.transferSize : null, url: js ? js.name : null};
}"""


def _visit(page, path: str) -> dict:
    page.goto(path)
    page.wait_for_function("() => performance.getEntriesByName('vitaceval:charts-drawn').length",
                           timeout=120_000)
    timing = page.evaluate(TIMING)
    timing["usable"] = max(timing["dcl"], timing["drawn"])
    return timing


def test_chart_pages_are_usable_within_a_second_first_visit_and_after(browser, live_server,
                                                                       capsys):
    # The server has been running: its first computation of each page (imports, caches) is
    # not the browser's first visit. A throwaway context asks for every page once.
    warm = browser.new_context(base_url=live_server.url)
    try:
        page = warm.new_page()
        page.set_default_timeout(120_000)
        login(page, "vic")
        for path in CHART_PAGES:
            _visit(page, path)
    finally:
        warm.close()
    figures = []
    for path in CHART_PAGES:
        ctx = browser.new_context(base_url=live_server.url, viewport={"width": 1280,
                                                                      "height": 900})
        try:
            page = ctx.new_page()
            page.set_default_timeout(60_000)
            errors: list[str] = []
            page.on("pageerror", lambda e, errors=errors: errors.append(str(e)))
            login(page, "vic")  # the sign-in page loads no plotly: its cache is still empty
            first = _visit(page, path)
            second = _visit(page, path)
            assert errors == [], errors
        finally:
            ctx.close()
        for visit, t in (("first", first), ("second", second)):
            assert t["figures"] >= 1 and t["drawnFigures"] == t["figures"], (path, t)
            figures.append((path, visit, t))
        assert first["transfer"] > 0  # fetched on the first visit ...
        assert second["transfer"] == 0  # ... and not a byte again on the second
    cached = httpx.get(figures[0][2]["url"], timeout=30).headers  # the entry names the full URL
    assert "immutable" in cached["cache-control"] and "max-age=31536000" in cached["cache-control"]

    busy = max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))
    limit = LIMIT_MS * (MARGIN * busy if busy > 1.0 else 1.0)
    with capsys.disabled():
        print("\nchart pages in Chromium (ms since navigation start): DOMContentLoaded, "
              "charts drawn, usable")
        for path, visit, t in figures:
            print(f"  {t['dcl']:7.0f} {t['drawn']:7.0f} {t['usable']:7.0f}  {visit:6} {path}")
        print(f"  limit {limit:.0f} ms = {LIMIT_MS:.0f} ms" +
              (f" × margin {MARGIN} × load per core {busy:.1f}" if busy > 1.0 else ""))
    slow = {f"{visit} {path}": round(t["usable"]) for path, visit, t in figures
            if t["usable"] > limit}
    assert not slow, f"usable later than {limit:.0f} ms: {slow}"
