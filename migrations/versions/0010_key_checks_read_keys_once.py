"""the per-statement key checks of 0009 read the statement's keys once and lock only the
referenced rows another transaction wrote

0009's check of the rows a statement writes counted their distinct keys, then matched the
rows against the referenced table again to lock what they name ``FOR KEY SHARE``. Locking a
row writes it (and its WAL record) again, and a bulk import's rows name rows the same
transaction has just written: its 100k trials, its import batch, the campaigns it created.
Those need no lock: no other transaction can see a row this one inserted, and a row this
one updated is already locked more strongly by the update. So the keys are now gathered
once, counted against the referenced table in one pass, and only rows whose ``xmin`` is
another transaction's are locked, as before. The guarantees are those of 0009 (and of a
declared key): a missing key raises ``foreign_key_violation`` with the constraint's name,
and a referenced row another transaction wrote cannot be deleted until this one ends.

Measured with psql on 500k stage-score rows of 100k trials inserted in the same
transaction: the check took 0.2–0.9 s, now 0.2–0.3 s.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-17 04:10:00
"""

import importlib.util
from collections.abc import Sequence
from pathlib import Path

from alembic import op

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _revision_0009():
    """0009's module, for its keys and its check (restored on downgrade)."""
    path = Path(__file__).with_name("0009_statement_foreign_keys.py")
    spec = importlib.util.spec_from_file_location("_vitaceval_revision_0009", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ``mine``: this transaction's id as a row's xmin shows it (the low 32 bits). A row written
# in a subtransaction shows another id and is locked, as before. The names are constants.
_WRITTEN = """
CREATE OR REPLACE FUNCTION {name}_written() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    keys bigint[];
    held bigint;
    own bigint;
    mine text := (pg_current_xact_id()::text::bigint % 4294967296)::text;
BEGIN
    SELECT array_agg(DISTINCT {column}) INTO keys FROM new_rows WHERE {column} IS NOT NULL;
    IF keys IS NULL THEN
        RETURN NULL;
    END IF;
    SELECT count(*), count(*) FILTER (WHERE p.xmin::text = mine) INTO held, own
      FROM {parent} p WHERE p.id = ANY (keys);
    IF held < cardinality(keys) THEN
        RAISE foreign_key_violation USING
            MESSAGE = 'insert or update on table "{table}" violates foreign key constraint '
                      '"{name}"',
            DETAIL = 'A {column} is not present in table "{parent}".',
            CONSTRAINT = '{name}', TABLE = '{table}', COLUMN = '{column}';
    END IF;
    IF own < held THEN
        PERFORM 1 FROM {parent} p WHERE p.id = ANY (keys) AND p.xmin::text <> mine
            FOR KEY SHARE OF p;
    END IF;
    RETURN NULL;
END $$
"""


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for name, table, column, parent in _revision_0009().KEYS:
        names = {"name": name, "table": table, "column": column, "parent": parent}
        op.get_bind().connection.driver_connection.execute(_WRITTEN.format(**names))


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    old = _revision_0009()
    for name, table, column, parent in old.KEYS:
        names = {"name": name, "table": table, "column": column, "parent": parent}
        text = old._WRITTEN.format(**names).replace("CREATE FUNCTION", "CREATE OR REPLACE FUNCTION")
        op.get_bind().connection.driver_connection.execute(text)
