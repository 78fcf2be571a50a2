"""Double grading: grades per trial and the adjudication threshold of a campaign; every
grader's grade of a trial; a researcher's adjudication

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16 06:40:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # Existing campaigns get one grade per trial and the default threshold.
    op.add_column("campaign", sa.Column("grades_per_trial", sa.Integer(), nullable=False,
                                        server_default="1"))
    op.add_column("campaign", sa.Column("adjudication_threshold", sa.Integer(),
                                        nullable=False, server_default="1"))
    op.create_table(
        "trial_grade",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("trial_id", sa.Integer(), nullable=False),
        sa.Column("number", sa.Integer(), nullable=False),
        sa.Column("grader", sa.String(length=200), nullable=False),
        sa.Column("grader_id", sa.Integer(), nullable=True),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.Column("submitted_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["grader_id"], ["user_account.id"],
                                name=op.f("fk_trial_grade_grader_id_user_account")),
        sa.ForeignKeyConstraint(["trial_id"], ["trial.id"],
                                name=op.f("fk_trial_grade_trial_id_trial")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_trial_grade")),
        sa.UniqueConstraint("trial_id", "grader", name=op.f("uq_trial_grade_trial_id_grader")),
        sa.UniqueConstraint("trial_id", "number", name=op.f("uq_trial_grade_trial_id_number")),
    )
    op.create_table(
        "trial_grade_score",
        sa.Column("score", sa.Integer(), nullable=False),
        sa.Column("intervention", sa.Boolean(), nullable=False),
        sa.Column("rationale", sa.Text(), nullable=False),
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("grade_id", sa.Integer(), nullable=False),
        sa.Column("stage", sa.Integer(), nullable=False),
        sa.CheckConstraint("score >= 0 AND score <= 3",
                           name=op.f("ck_trial_grade_score_grade_score_range")),
        sa.ForeignKeyConstraint(["grade_id"], ["trial_grade.id"],
                                name=op.f("fk_trial_grade_score_grade_id_trial_grade")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_trial_grade_score")),
        sa.UniqueConstraint("grade_id", "stage", name=op.f("uq_trial_grade_score_grade_id_stage")),
    )
    op.create_table(
        "adjudication",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("trial_id", sa.Integer(), nullable=False),
        sa.Column("scores", sa.JSON(), nullable=False),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("actor", sa.String(length=64), nullable=False),
        sa.Column("actor_id", sa.Integer(), nullable=True),
        sa.Column("decided_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["actor_id"], ["user_account.id"],
                                name=op.f("fk_adjudication_actor_id_user_account")),
        sa.ForeignKeyConstraint(["trial_id"], ["trial.id"],
                                name=op.f("fk_adjudication_trial_id_trial")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_adjudication")),
        sa.UniqueConstraint("trial_id", name=op.f("uq_adjudication_trial_id")),
    )


def downgrade() -> None:
    op.drop_table("adjudication")
    op.drop_table("trial_grade_score")
    op.drop_table("trial_grade")
    op.drop_column("campaign", "adjudication_threshold")
    op.drop_column("campaign", "grades_per_trial")
