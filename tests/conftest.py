"""Suite-wide rules. With ``VITACEVAL_NO_SKIPS=1`` (set by ``scripts/test.sh``) a skipped test fails.

A missing Chromium, pdflatex, PostgreSQL or Ray would otherwise turn part of the suite into
silent skips, and "the whole suite passed" would not be true.

Passwords made or checked in the test processes are real argon2id hashes at the lowest cost
(the app's cost, 64 MiB and 3 passes, is meant to be slow: 1.4 s a hash on a busy two-core box,
and a sign-in costs two). Servers the tests start as processes keep the app's cost, and
``tests/app/test_service_auth.py`` checks that cost with ``APP_PASSWORD_HASHER``.
"""

from __future__ import annotations

import os

import pytest
from argon2 import PasswordHasher

from app.core import security

NO_SKIPS = os.environ.get("VITACEVAL_NO_SKIPS") == "1"

APP_PASSWORD_HASHER = security._hasher
security._hasher = PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if NO_SKIPS and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = (f"skipped, but VITACEVAL_NO_SKIPS=1 requires the whole suite: {reason}\n"
                           "scripts/test.sh installs what the suite needs")
