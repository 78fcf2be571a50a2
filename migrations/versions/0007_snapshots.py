"""Snapshots: named sets of campaigns frozen for a paper, with their trials and rubric

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-20 10:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "snapshot",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.Column("benchmark_id", sa.Integer(), nullable=False),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("created_by", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("n_trials", sa.Integer(), nullable=False),
        sa.Column("data_hash", sa.String(length=64), nullable=False),
        sa.Column("task_fingerprints", sa.JSON(), nullable=False),
        sa.Column("software", sa.String(length=64), nullable=False),
        sa.Column("trials_csv", sa.Text(), nullable=False),
        sa.Column("rubric_json", sa.Text(), nullable=False),
        sa.Column("trials_json", sa.Text(), nullable=False),
        sa.Column("campaigns_json", sa.Text(), nullable=False),
        sa.ForeignKeyConstraint(["benchmark_id"], ["benchmark.id"],
                                name="fk_snapshot_benchmark_id_benchmark"),
        sa.ForeignKeyConstraint(["created_by_id"], ["user_account.id"],
                                name="fk_snapshot_created_by_id_user_account"),
        sa.PrimaryKeyConstraint("id", name="pk_snapshot"),
    )
    op.create_index("ix_snapshot_benchmark_id", "snapshot", ["benchmark_id"])
    op.create_table(
        "snapshot_campaign",
        sa.Column("snapshot_id", sa.Integer(), nullable=False),
        sa.Column("campaign_id", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(["snapshot_id"], ["snapshot.id"],
                                name="fk_snapshot_campaign_snapshot_id_snapshot"),
        sa.ForeignKeyConstraint(["campaign_id"], ["campaign.id"],
                                name="fk_snapshot_campaign_campaign_id_campaign"),
        sa.PrimaryKeyConstraint("snapshot_id", "campaign_id", name="pk_snapshot_campaign"),
    )
    op.create_index("ix_snapshot_campaign_campaign_id", "snapshot_campaign", ["campaign_id"])


def downgrade() -> None:
    op.drop_index("ix_snapshot_campaign_campaign_id", table_name="snapshot_campaign")
    op.drop_table("snapshot_campaign")
    op.drop_index("ix_snapshot_benchmark_id", table_name="snapshot")
    op.drop_table("snapshot")
