"""Reliability against a real uvicorn process: concurrent clients with retries, SIGKILL during
a bulk import, and schema-driven fuzzing of the OpenAPI."""

from __future__ import annotations

import os
import uuid
from concurrent.futures import ThreadPoolExecutor

import httpx
import hypothesis
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase
from sqlalchemy import create_engine, text

from tests.app._imports import SMALL_CSV, kill_during_import

API = "/api/v1"
CLIENTS, TRIALS = 16, 50
FUZZ_EXAMPLES = int(os.environ.get("VITACEVAL_FUZZ_EXAMPLES", "12"))  # per operation
REVOKE_TOKEN = ("DELETE", f"{API}/auth/tokens/{{token_id}}")


def stored(settings, sql: str):
    """A value read from the database by a connection of its own."""
    engine = create_engine(settings.database_uri)
    try:
        with engine.connect() as conn:
            return conn.execute(text(sql)).scalar()
    finally:
        engine.dispose()


@pytest.mark.slow
def test_concurrent_clients_with_retries_store_exactly_the_expected_trials(
        live_server, settings, grader, campaign):
    server = live_server()
    keys = [[str(uuid.uuid4()) for _ in range(TRIALS)] for _ in range(CLIENTS)]

    def body(c: int, k: int) -> dict:
        return {"campaign_id": campaign["id"], "client_uuid": keys[c][k],
                "scores": [{"score": (c + k) % 4}, {"score": (c * k) % 4}]}

    def client_run(c: int) -> list[tuple[str, int, int | None]]:
        out = []
        with httpx.Client(base_url=server.url, headers=grader, timeout=60) as http:
            for k in range(TRIALS):
                sends = [(c, k)] + ([(c, k)] if k % 5 == 0 else [])
                if k % 7 == 0:  # the neighbour's trial, sent while the neighbour sends it
                    sends.append(((c + 1) % CLIENTS, k))
                for cc, kk in sends:
                    r = http.post(f"{API}/trials", json=body(cc, kk))
                    out.append((keys[cc][kk], r.status_code,
                                r.json().get("id") if r.status_code < 300 else None))
        return out

    with ThreadPoolExecutor(CLIENTS) as pool:
        results = [row for rows in pool.map(client_run, range(CLIENTS)) for row in rows]

    statuses = [s for _, s, _ in results]
    assert all(s in (200, 201) for s in statuses), (sorted(set(statuses)), server.log()[-2000:])
    assert statuses.count(201) == CLIENTS * TRIALS
    ids_by_key: dict[str, set[int]] = {}
    for key, _, trial_id in results:
        ids_by_key.setdefault(key, set()).add(trial_id)
    assert len(ids_by_key) == CLIENTS * TRIALS
    assert all(len(ids) == 1 for ids in ids_by_key.values())
    assert stored(settings, "SELECT count(*) FROM trial") == CLIENTS * TRIALS
    assert stored(settings, "SELECT count(DISTINCT client_uuid) FROM trial") == CLIENTS * TRIALS
    assert stored(settings, "SELECT count(*) FROM stage_score") == 2 * CLIENTS * TRIALS
    assert stored(settings, 'SELECT min("index") FROM trial') == 1
    assert stored(settings, 'SELECT max("index") FROM trial') == CLIENTS * TRIALS


@pytest.mark.slow
def test_sigkill_during_a_bulk_import_leaves_all_or_nothing(live_server, settings, grader,
                                                            rubric):
    n_trials = 40_000
    kill_during_import(live_server(), settings, grader, n_trials)

    trials = stored(settings, "SELECT count(*) FROM trial")
    scores = stored(settings, "SELECT count(*) FROM stage_score")
    assert (trials, scores) in ((0, 0), (n_trials, 2 * n_trials))
    if settings.is_sqlite:
        assert stored(settings, "PRAGMA integrity_check") == "ok"

    again = live_server()
    r = httpx.post(f"{again.url}{API}/imports/trials", content=SMALL_CSV, timeout=30,
                   headers={**grader, "Content-Type": "text/csv"})
    assert r.status_code == 201, r.text
    assert stored(settings, "SELECT count(*) FROM trial") == trials + 1


@pytest.mark.slow
def test_fuzzing_the_openapi_finds_no_server_errors(live_server, admin, paper, campaign):
    server = live_server()
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
    failures: list[str] = []
    statuses: dict[int, int] = {}
    operations = 0
    for result in schema.get_all_operations():
        operation = result.ok()
        if (operation.method.upper(), operation.path) == REVOKE_TOKEN:
            continue  # revoking the fuzzer's own token would turn the rest into 401s
        operations += 1

        @hypothesis.given(case=operation.as_strategy())
        @hypothesis.settings(max_examples=FUZZ_EXAMPLES, deadline=None, database=None,
                             phases=[Phase.explicit, Phase.generate],
                             suppress_health_check=list(HealthCheck))
        def check(case) -> None:
            response = case.call(base_url=server.url, headers=admin, timeout=30)
            statuses[response.status_code] = statuses.get(response.status_code, 0) + 1
            if response.status_code >= 500:
                failures.append(f"{response.status_code} {case.method} {case.formatted_path} "
                                f"query={case.query} body={str(case.body)[:200]!r}: "
                                f"{response.text[:200]}")

        check()
    assert operations > 30
    assert sum(n for code, n in statuses.items() if code < 300) > 100, statuses
    assert not failures, "\n".join(failures[:10]) + "\n" + server.log()[-3000:]
