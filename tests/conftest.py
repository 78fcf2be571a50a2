"""Suite-wide rules. With ``VITACEVAL_NO_SKIPS=1`` (set by ``scripts/test.sh``) a skipped test fails.

A missing Chromium, pdflatex, PostgreSQL or Ray would otherwise turn part of the suite into
silent skips, and "the whole suite passed" would not be true.
"""

from __future__ import annotations

import os

import pytest

NO_SKIPS = os.environ.get("VITACEVAL_NO_SKIPS") == "1"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if NO_SKIPS and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = (f"skipped, but VITACEVAL_NO_SKIPS=1 requires the whole suite: {reason}\n"
                           "scripts/test.sh installs what the suite needs")
