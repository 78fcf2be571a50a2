"""Bulk imports against a real server, for the fault tests: a large trial CSV, and a SIGKILL of
the server while the import's transaction writes rows."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pandas as pd
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

API = "/api/v1"
SMALL_CSV = ("task,policy,trial,stage,score,intervention\nbook_flip,DP,1,1,3,false\n"
             "book_flip,DP,1,2,2,false\n")


def big_csv(n_trials: int) -> str:
    """``n_trials`` trials of peg_insertion (two stages each) over five policies."""
    policies = ["DP", "ACT", "HATO", "ACT w/T", "ViTacFormer"]
    per = n_trials // len(policies)
    rng = np.random.default_rng(7)
    return pd.DataFrame({
        "task": "peg_insertion", "policy": np.repeat(policies, per * 2),
        "trial": np.tile(np.repeat(np.arange(1, per + 1), 2), len(policies)),
        "stage": np.tile([1, 2], per * len(policies)),
        "score": rng.integers(0, 4, per * len(policies) * 2), "intervention": "false",
    }).to_csv(index=False)


def _writing(url: str, baseline: int, conn) -> bool:  # noqa: ANN001
    """Whether the import's transaction is writing rows right now."""
    if make_url(url).get_backend_name() == "sqlite":
        wal = Path(make_url(url).database + "-wal")
        return wal.exists() and wal.stat().st_size > baseline + 256 * 1024
    return bool(conn.execute(text(
        "SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() "
        "AND state = 'active' AND (query ILIKE 'INSERT INTO%' OR query ILIKE 'COPY %') "
        "AND pid <> pg_backend_pid()"
    )).scalar())


def kill_during_import(server, settings, headers: dict, n_trials: int) -> None:  # noqa: ANN001
    """POST an import of ``n_trials`` trials to ``server`` and SIGKILL the server while the
    import's rows are being written (SQLite: its WAL grows; PostgreSQL: an INSERT or COPY is
    active); fails when the import finished before the kill."""
    body = big_csv(n_trials)
    url = settings.database_uri
    wal = Path(f"{make_url(url).database}-wal") if settings.is_sqlite else None
    baseline = wal.stat().st_size if wal and wal.exists() else 0
    outcome: dict = {}

    def upload() -> None:
        try:
            outcome["status"] = httpx.post(
                f"{server.url}{API}/imports/trials", content=body, timeout=120,
                headers={**headers, "Content-Type": "text/csv"}).status_code
        except httpx.HTTPError as exc:
            outcome["error"] = exc

    watcher = create_engine(url, isolation_level="AUTOCOMMIT")
    thread = threading.Thread(target=upload)
    try:
        with watcher.connect() as conn:
            thread.start()
            deadline = time.monotonic() + 60
            while (not _writing(url, baseline, conn) and thread.is_alive()
                   and time.monotonic() < deadline):
                time.sleep(0.002)
            server.kill()
    finally:
        watcher.dispose()
        thread.join(30)
    assert "status" not in outcome, f"the import finished ({outcome}) before the kill"
