"""`vitaceval db copy`: a whole lab's record moved SQLite → PostgreSQL → SQLite (and the other way
round), every row equal, the copied password and token working, new rows taking fresh ids."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select

from app.core.settings import Settings
from app.services import db_copy
from app.web.main import create_app

from .conftest import API, PASSWORD, bearer, ok, scalar, snapshot_exports
from .test_backup_restore import table_digests


def _login(client: TestClient, username: str, password: str) -> int:
    page = client.get("/login")
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', page.text).group(1)
    return client.post("/login", data={"username": username, "password": password,
                                       "csrf_token": csrf, "next": "/"},
                       follow_redirects=False).status_code


def test_copy_to_the_other_engine_and_back_keeps_every_row(filled, cli, settings, empty_url,
                                                           tmp_path):
    here = "sqlite" if settings.is_sqlite else "postgres"
    there = empty_url("postgres" if here == "sqlite" else "sqlite")
    before = table_digests(settings.database_uri)
    trials = scalar(settings.database_uri, "SELECT count(*) FROM trial")
    r = cli("db", "copy", "--to", there)
    assert r.exit_code == 0, r.output
    assert f"copied {trials} trials" in r.output and "ordered digest matches" in r.output
    assert table_digests(there) == before

    source = create_app(settings)
    with TestClient(source) as client:
        code = ok(client.get(f"{API}/campaigns/{filled.blind_campaign}",
                             headers=bearer(filled.tokens["grader1"])))["policy"]
    source.state.engine.dispose()
    app = create_app(Settings(database_url=there, data_dir=tmp_path / "there",
                              secret_key="test-secret-key"))
    with TestClient(app) as client:
        assert _login(client, "researcher1", PASSWORD) == 303
        assert ok(client.get(f"{API}/auth/me"))["username"] == "researcher1"
        grader = bearer(filled.tokens["grader1"])
        assert ok(client.get(f"{API}/auth/me", headers=grader))["role"] == "grader"
        # The blind mapping came along: the grader still sees a code, not the policy.
        camp = ok(client.get(f"{API}/campaigns/{filled.blind_campaign}", headers=grader))
        assert camp["policy"] == code != "ACT" and "ACT" not in camp["name"]
        assert snapshot_exports(client, bearer(filled.tokens["researcher1"]),
                                filled.snapshot) == filled.exports
        new = ok(client.post(f"{API}/trials", headers=grader, json={
            "campaign_id": filled.blind_campaign, "scores": [{"score": 2}, {"score": 0}]}), 201)
        assert new["id"] == trials + 1
        user = ok(client.post(f"{API}/users", headers=bearer(filled.tokens["admin1"]),
                              json={"username": "newcomer", "role": "viewer",
                                    "password": PASSWORD}), 201)
        assert user["id"] == scalar(there, "SELECT max(id) FROM user_account")
    app.state.engine.dispose()

    back = empty_url(here)
    r = cli("db", "copy", "--from", there, "--to", back)
    assert r.exit_code == 0, r.output
    assert f"copied {trials + 1} trials" in r.output
    assert table_digests(back) == table_digests(there)
    r = cli("db", "check-counts", url=back)
    assert r.exit_code == 0 and "0 difference(s)" in r.output, r.output


def test_copy_refuses_a_target_that_holds_rows_and_the_source_itself(filled, cli, settings,
                                                                     empty_url):
    there = empty_url("postgres" if settings.is_sqlite else "sqlite")
    assert cli("db", "copy", "--to", there).exit_code == 0
    before = table_digests(there)
    r = cli("db", "copy", "--to", there)
    assert r.exit_code == 1 and "the target database is not empty: " in r.output, r.output
    assert table_digests(there) == before
    r = cli("db", "copy", "--to", settings.database_url)
    assert r.exit_code == 1 and "the target is the source database" in r.output, r.output


def _typed_rows(conn, table) -> list[list]:
    """A table's rows as SQLAlchemy's column types read them, in the row format and key order."""
    rows = [[db_copy.encode(v) for v in row] for row in conn.execute(select(*table.columns))]
    keys = [list(table.columns).index(c) for c in table.primary_key.columns]
    return sorted(rows, key=lambda r: [r[i] for i in keys])


def test_the_driver_level_reader_gives_what_the_column_types_give(filled, settings):
    """The fast reader (raw driver values, one converter per column) reads every table of a
    lab's record exactly as SQLAlchemy's types do: timestamps, booleans, JSON, text, floats;
    and the fast line encoder writes exactly the standard library's lines."""
    engine = create_engine(settings.database_uri)
    try:
        with engine.connect() as conn:
            for table in db_copy.tables():
                want = [db_copy.row_line(r) for r in _typed_rows(conn, table)]
                assert want, f"the filled database has no {table.name} rows"
                # Compared as lines: 1 == True in Python, but not in the digest.
                rows = list(db_copy.encoded_rows(conn, table))
                assert [db_copy.row_line(r) for r in rows] == want, table.name
                # The fast line encoder (orjson where no float can occur) writes the same bytes.
                assert [db_copy.line_encoder(table)(r) for r in rows] == want, table.name
    finally:
        engine.dispose()
