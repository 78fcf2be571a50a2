"""The security suite runs against a real uvicorn on SQLite and PostgreSQL: it reuses the
service tests' fixtures (a fresh migrated database per test, settings, the live server)."""

from tests.app.conftest import (  # noqa: F401 - fixtures
    LiveServer,
    admin,
    app,
    client,
    database_url,
    db,
    grader,
    live_server,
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
