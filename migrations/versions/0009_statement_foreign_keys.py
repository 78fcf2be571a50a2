"""the foreign keys of trials, stage scores and outcome counts checked once per statement
on PostgreSQL; the index on trial.campaign_id dropped (the unique (campaign_id, index) index
serves it)

PostgreSQL checks a declared foreign key row by row: for each row a query and a row lock
on the referenced row, about 5 µs. An import of 100k trials writes 100k trial rows (three
keys each), 500k stage-score rows (one key each) and up to 100k outcome counts: up to 900k
such checks, more time than the rows themselves. Here those five keys are checked per
statement instead, set-based, with the same guarantees:

- a row written (inserted or updated) must name an existing row: the statement's new rows
  are matched against the referenced table in one join, and the referenced rows are locked
  ``FOR KEY SHARE`` as a declared key locks them, so a concurrent delete waits for this
  transaction and then sees its rows;
- a referenced row cannot be deleted, nor its id changed, while rows name it, and a
  referenced table cannot be truncated while any row names one of its rows.

A violation raises ``foreign_key_violation`` (SQLSTATE 23503) with the constraint's usual
name, as the declared key did. SQLite keeps its declared keys: its checks are cheap.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-17 01:00:00
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# (constraint, table, column, referenced table): each referenced by its ``id``.
KEYS = [
    ("fk_stage_score_trial_id_trial", "stage_score", "trial_id", "trial"),
    ("fk_trial_campaign_id_campaign", "trial", "campaign_id", "campaign"),
    ("fk_trial_import_id_import_batch", "trial", "import_id", "import_batch"),
    ("fk_trial_created_by_id_user_account", "trial", "created_by_id", "user_account"),
    ("fk_outcome_count_campaign_id_campaign", "outcome_count", "campaign_id", "campaign"),
]

# The names below are the constants above, never user input.
_WRITTEN = """
CREATE FUNCTION {name}_written() RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    wanted bigint;
    held bigint;
BEGIN
    SELECT count(DISTINCT {column}) INTO wanted FROM new_rows;
    IF wanted = 0 THEN
        RETURN NULL;
    END IF;
    SELECT count(*) INTO held FROM (
        SELECT 1 FROM {parent} p WHERE p.id IN (SELECT {column} FROM new_rows) FOR KEY SHARE OF p
    ) AS locked;
    IF held < wanted THEN
        RAISE foreign_key_violation USING
            MESSAGE = 'insert or update on table "{table}" violates foreign key constraint '
                      '"{name}"',
            DETAIL = 'A {column} is not present in table "{parent}".',
            CONSTRAINT = '{name}', TABLE = '{table}', COLUMN = '{column}';
    END IF;
    RETURN NULL;
END $$
"""
_REFERENCED = """
CREATE FUNCTION {name}_referenced() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF TG_OP = 'UPDATE' THEN  -- an update that keeps every id (all of them) changes nothing
        PERFORM 1 FROM old_rows o WHERE NOT EXISTS (SELECT 1 FROM new_rows n WHERE n.id = o.id)
         LIMIT 1;
        IF NOT FOUND THEN
            RETURN NULL;
        END IF;
        PERFORM 1 FROM old_rows o
         WHERE NOT EXISTS (SELECT 1 FROM new_rows n WHERE n.id = o.id)
           AND EXISTS (SELECT 1 FROM {table} c WHERE c.{column} = o.id)
         LIMIT 1;
    ELSE
        PERFORM 1 FROM old_rows o WHERE EXISTS (SELECT 1 FROM {table} c WHERE c.{column} = o.id)
         LIMIT 1;
    END IF;
    IF FOUND THEN
        RAISE foreign_key_violation USING
            MESSAGE = 'update or delete on table "{parent}" violates foreign key constraint '
                      '"{name}" on table "{table}"',
            DETAIL = 'A row of "{parent}" is still referenced from table "{table}".',
            CONSTRAINT = '{name}', TABLE = '{table}';
    END IF;
    RETURN NULL;
END $$
"""
_TRUNCATED = """
CREATE FUNCTION {name}_truncated() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM 1 FROM {table} WHERE {column} IS NOT NULL LIMIT 1;
    IF FOUND THEN
        RAISE feature_not_supported USING
            MESSAGE = 'cannot truncate a table referenced in a foreign key constraint',
            DETAIL = 'Table "{table}" references "{parent}" ({name}).',
            CONSTRAINT = '{name}', TABLE = '{parent}';
    END IF;
    RETURN NULL;
END $$
"""
# One trigger per event: PostgreSQL allows transition tables on single-event triggers only.
_TRIGGERS = [
    "CREATE TRIGGER {name}_insert AFTER INSERT ON {table} REFERENCING NEW TABLE AS new_rows "
    "FOR EACH STATEMENT EXECUTE FUNCTION {name}_written()",
    "CREATE TRIGGER {name}_update AFTER UPDATE ON {table} REFERENCING NEW TABLE AS new_rows "
    "FOR EACH STATEMENT EXECUTE FUNCTION {name}_written()",
    "CREATE TRIGGER {name}_delete_referenced AFTER DELETE ON {parent} "
    "REFERENCING OLD TABLE AS old_rows FOR EACH STATEMENT EXECUTE FUNCTION {name}_referenced()",
    "CREATE TRIGGER {name}_update_referenced AFTER UPDATE ON {parent} "
    "REFERENCING OLD TABLE AS old_rows NEW TABLE AS new_rows "
    "FOR EACH STATEMENT EXECUTE FUNCTION {name}_referenced()",
    "CREATE TRIGGER {name}_truncate_referenced BEFORE TRUNCATE ON {parent} "
    "FOR EACH STATEMENT EXECUTE FUNCTION {name}_truncated()",
]
_DROPPED = [("insert", "table"), ("update", "table"), ("delete_referenced", "parent"),
            ("update_referenced", "parent"), ("truncate_referenced", "parent")]


def _raw(sql: str) -> None:
    """Run DDL holding ``%`` and ``$$`` as written (no driver placeholders)."""
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    op.drop_index("ix_trial_campaign_id", table_name="trial")
    if op.get_bind().dialect.name != "postgresql":
        return
    for name, table, column, parent in KEYS:
        names = {"name": name, "table": table, "column": column, "parent": parent}
        op.drop_constraint(name, table, type_="foreignkey")
        _raw(_WRITTEN.format(**names))
        _raw(_REFERENCED.format(**names))
        _raw(_TRUNCATED.format(**names))
        for trigger in _TRIGGERS:
            _raw(trigger.format(**names))


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        for name, table, column, parent in KEYS:
            on = {"table": table, "parent": parent}
            for suffix, where in _DROPPED:
                op.execute(f"DROP TRIGGER {name}_{suffix} ON {on[where]}")
            for function in ("written", "referenced", "truncated"):
                op.execute(f"DROP FUNCTION {name}_{function}()")
            op.create_foreign_key(name, table, parent, [column], ["id"])
    op.create_index("ix_trial_campaign_id", "trial", ["campaign_id"])
