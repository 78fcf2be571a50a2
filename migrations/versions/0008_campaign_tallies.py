"""campaign tallies: each campaign's sufficient statistics, filled from the outcome counts;
indexes for finding a resent import (by digest) and its trials

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-16 06:30:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "campaign_tally",
        sa.Column("campaign_id", sa.Integer(), sa.ForeignKey("campaign.id"), nullable=False),
        sa.Column("fingerprint", sa.String(length=64), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        sa.Column("tally", sa.Text(), nullable=False),
        sa.PrimaryKeyConstraint("campaign_id"),
    )
    op.create_index("ix_import_batch_sha256", "import_batch", ["benchmark_id", "sha256"])
    op.create_index("ix_trial_import_id", "trial", ["import_id"])
    from app.services.tallies import rebuild

    with sa.orm.Session(bind=op.get_bind()) as session:
        rebuild(session)
        session.flush()


def downgrade() -> None:
    op.drop_index("ix_trial_import_id", table_name="trial")
    op.drop_index("ix_import_batch_sha256", table_name="import_batch")
    op.drop_table("campaign_tally")
