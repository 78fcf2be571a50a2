"""Sixteen robot stations writing at once (#15), against a real uvicorn on SQLite and PostgreSQL.

The load is ``bench/concurrent_writers.py``'s: stations importing one-trial CSVs (each sent
twice, as a client retrying after a lost answer), stations posting trials with client UUIDs,
four readers polling leaderboards and a health poller, all at once, against one server
process and against two (``vitaceval serve --workers 2``: on SQLite the processes' writers
queue on one file lock). Each station posts
``VITACEVAL_LOAD_EACH`` batches (5 here; the issue's figure is 50, see the bench). Timing
limits are asserted with ``VITACEVAL_LOAD_TIMING=1`` (on a machine of its own: a shared CI
box measures its neighbours); what was stored is asserted always.
"""

from __future__ import annotations

import asyncio
import os
import time

import httpx
import pytest

from bench.concurrent_writers import prepare, report, run_load, stored_trials

EACH = int(os.environ.get("VITACEVAL_LOAD_EACH", "5"))
TIMED = os.environ.get("VITACEVAL_LOAD_TIMING") == "1"
CLIENTS = 16


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2], ids=["one-process", "two-processes"])
def test_sixteen_stations_write_at_once_without_doubles_or_errors(settings, live_server, workers):
    plan = prepare(settings, clients=CLIENTS, each=EACH)
    server = live_server(workers)
    load = asyncio.run(run_load(server.url, plan, server.proc.pid))
    counts = stored_trials(settings)
    print(report(load, counts))
    want = CLIENTS * EACH * 2
    assert counts == {"trials": want, "distinct": want, "uuids": want // 2, "imported": want // 2}
    assert dict(load.statuses["import"]) == {201: CLIENTS * EACH}
    assert dict(load.statuses["import (resent)"]) == {200: CLIENTS * EACH}
    assert dict(load.statuses["trial"]) == {201: CLIENTS * EACH}
    assert load.server_errors() == 0
    assert "database is locked" not in server.log() and "Traceback" not in server.log()
    if TIMED:
        assert load.elapsed_s <= 30 * EACH / 50
        assert load.percentile("health", 99) <= 0.100


@pytest.mark.slow
def test_health_answers_while_a_200k_row_import_runs(settings, live_server, make_user, rubric):
    headers = {**make_user("grader"), "Content-Type": "text/csv"}
    rows = ["task,policy,trial,stage,score,intervention"]
    rows += [f"peg_insertion,ACT,{t},{s},{(t + s) % 4},false" for t in range(1, 100_001)
             for s in (1, 2)]
    body = "\n".join(rows) + "\n"
    server = live_server()
    latencies, answer = asyncio.run(_import_while_polling(server.url, headers, body))
    assert answer.status_code == 201 and answer.json()["trials"] == 100_000, answer.text
    latencies.sort()
    p99 = latencies[int(0.99 * (len(latencies) - 1))]
    print(f"health during the import: n={len(latencies)} p50={latencies[len(latencies) // 2]:.3f}"
          f" s p99={p99:.3f} s")
    assert len(latencies) >= 20  # the import took long enough to be measured against
    if TIMED:
        assert p99 < 0.100
    else:
        assert p99 < 1.0  # before: 15.9 s (the import ran on the event loop)


async def _import_while_polling(url: str, headers: dict, body: str):
    latencies: list[float] = []
    async with httpx.AsyncClient(base_url=url, timeout=300) as client:
        task = asyncio.ensure_future(client.post("/api/v1/imports/trials", headers=headers,
                                                 content=body))
        while not task.done():
            t0 = time.perf_counter()
            assert (await client.get("/api/v1/health")).status_code == 200
            latencies.append(time.perf_counter() - t0)
            await asyncio.sleep(0.005)
        return latencies, task.result()
