"""Sites: users and stations belong to a site; a researcher shares a site's raw arena pairs

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-23 20:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0014"
down_revision: str | None = "0013"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_TIME = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "site_member",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("site", sa.String(length=64), nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=True),
        sa.Column("station", sa.String(length=64), nullable=True),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("created_at", _TIME, nullable=False),
        sa.CheckConstraint("(user_id IS NULL) <> (station IS NULL)", name="ck_site_member_one"),
        sa.ForeignKeyConstraint(["user_id"], ["user_account.id"]),
        sa.ForeignKeyConstraint(["created_by_id"], ["user_account.id"]),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("user_id"),
        sa.UniqueConstraint("station"),
    )
    op.create_index("ix_site_member_site", "site_member", ["site"])
    op.create_table(
        "site_share",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("site", sa.String(length=64), nullable=False),
        sa.Column("with_site", sa.String(length=64), nullable=False),
        sa.Column("arena_id", sa.Integer(), nullable=True),
        sa.Column("scope", sa.Integer(), nullable=False),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("created_at", _TIME, nullable=False),
        sa.ForeignKeyConstraint(["arena_id"], ["arena.id"]),
        sa.ForeignKeyConstraint(["created_by_id"], ["user_account.id"]),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("site", "with_site", "scope"),
    )
    op.create_index("ix_site_share_with_site", "site_share", ["with_site"])


def downgrade() -> None:
    op.drop_index("ix_site_share_with_site", table_name="site_share")
    op.drop_table("site_share")
    op.drop_index("ix_site_member_site", table_name="site_member")
    op.drop_table("site_member")
