"""Every page of the demo within its server-time budget, after each grade.

The lab of ``bench/pages_budget.py``: the demo's data (the paper's benchmark and trials, the demo
arena) plus a double-graded campaign two graders work on, a schedule, two snapshots and three
checkpoints with offline reports linked to graded campaigns. Each round one grader records a
trial and the other grades it (every cache keyed by the data version is now stale); then every
page is requested by an admin, and the pages a researcher and a grader use by them, first right
after the write and once more.

What is measured: the app's own ``Server-Timing`` header (``VITACEVAL_SERVER_TIMING``), per
request, in process (no network), one request at a time. ``cpu`` is the process CPU time from
the request's arrival to its answer: the server's work, which does not grow when other
processes compete for the cores (this machine is shared). The test fails when a page's CPU p95
is above the budget (``VITACEVAL_PAGE_BUDGET_MS``, 200 ms), with no allowance for load. Wall
time (``app``) is printed beside it and held to the budget times the load per core (the
one-minute load average over the cores, at least 1) times a margin (``VITACEVAL_PAGE_MARGIN``,
1.5): on a shared machine a request waits for a core about that much longer.
"""

from __future__ import annotations

import gc
import os
import re

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.web.main import create_app
from bench import pages_budget

pytestmark = pytest.mark.slow
BUDGET_MS = float(os.environ.get("VITACEVAL_PAGE_BUDGET_MS", "200"))
MARGIN = float(os.environ.get("VITACEVAL_PAGE_MARGIN", "1.5"))
ROUNDS = 4


def test_every_page_answers_within_budget_after_each_grade(settings, capsys):
    app = create_app(settings.model_copy(update={"server_timing": True}))
    # started as serve starts it (the lifespan), then filled with the lab's data
    with TestClient(app), Session(app.state.engine, expire_on_commit=False) as db:
        lab = pages_budget.build_lab(app, db)
        # What earlier tests left in this worker's heap is frozen out of the collector: a full
        # collection over it would land in some request's CPU time (a served process starts
        # with a small heap).
        gc.collect()
        gc.freeze()
        try:
            times = pages_budget.measure(db, lab, ROUNDS)
        finally:
            gc.unfreeze()
        hana_campaign = lab.clients["hana"].get(f"/campaigns/{lab.double}").text
    app.state.engine.dispose()
    busy = max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))
    wall_limit = BUDGET_MS * MARGIN * busy
    with capsys.disabled():
        print(f"\npage server time after a grade, {ROUNDS} rounds × 2 requests (ms)")
        print("\n".join(pages_budget.report(times)))
        print(f"limits: CPU p95 ≤ {BUDGET_MS:.0f} ms; wall p95 ≤ {wall_limit:.0f} ms "
              f"= {BUDGET_MS:.0f} × margin {MARGIN} × load per core {busy:.1f}")
    cpu = {page: round(float(np.percentile(t["cpu"], 95))) for page, t in times.items()}
    wall = {page: round(float(np.percentile(t["wall"], 95))) for page, t in times.items()}
    assert len(times) >= 45  # every page of the lab, as three roles
    assert not {p: v for p, v in cpu.items() if v > BUDGET_MS}, \
        f"CPU p95 above {BUDGET_MS:.0f} ms: {({p: v for p, v in cpu.items() if v > BUDGET_MS})}"
    assert not {p: v for p, v in wall.items() if v > wall_limit}, \
        f"wall p95 above {wall_limit:.0f} ms: {({p: v for p, v in wall.items() if v > wall_limit})}"
    # the grader's campaign page still leads to the trials waiting for their grade
    assert re.search(r"Grade trial \d+", hana_campaign)
