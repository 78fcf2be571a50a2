"""The security suite runs against a real uvicorn on SQLite and PostgreSQL: it reuses the
service tests' fixtures (a fresh migrated database per test, settings, the live server)."""

from collections.abc import Callable, Iterator

import pytest

from tests.app.conftest import LiveServer as _LiveServer
from tests.app.conftest import (  # noqa: F401 - fixtures
    admin,
    app,
    client,
    database_url,
    db,
    grader,
    make_user,
    paper,
    paper_csv,
    pg_template,
    researcher,
    rubric,
    settings,
    sqlite_template,
    viewer,
)


class LiveServer(_LiveServer):
    """The service tests' live uvicorn, with a longer start-up allowance (a busy CI box)."""

    start_timeout_s = 120


@pytest.fixture
def live_server(settings, tmp_path) -> Iterator[Callable[..., LiveServer]]:  # noqa: F811
    """Start uvicorn processes on the test's database; all are stopped afterwards."""
    started: list[LiveServer] = []

    def start(workers: int = 1) -> LiveServer:
        server = LiveServer(settings, tmp_path / f"uvicorn-{len(started)}.log", workers)
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()
