"""study_day_members: a study day's ensemble members, each its own analysis and job (issue 29)

Revision ID: 0009
Revises: 0008
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _fk(table: str, column: str, target: str, ondelete: str) -> sa.ForeignKeyConstraint:
    return sa.ForeignKeyConstraint([column], [f"{target}.id"], name=op.f(f"fk_{table}_{column}_{target}"),
                                   ondelete=ondelete)


def upgrade() -> None:
    op.create_table(
        "study_day_members",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("agency_id", sa.String(length=32), nullable=False),
        sa.Column("day_analysis_id", sa.String(length=32), nullable=False),
        sa.Column("member", sa.Integer(), nullable=False),
        sa.Column("analysis_id", sa.String(length=32), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        _fk("study_day_members", "agency_id", "agencies", "CASCADE"),
        _fk("study_day_members", "day_analysis_id", "analyses", "CASCADE"),
        _fk("study_day_members", "analysis_id", "analyses", "CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_study_day_members")),
        sa.UniqueConstraint("day_analysis_id", "member", name="uq_study_day_members_day_member"),
        sa.UniqueConstraint("analysis_id", name="uq_study_day_members_analysis_id"),
    )
    with op.batch_alter_table("study_day_members") as batch_op:
        batch_op.create_index(batch_op.f("ix_study_day_members_agency_id"), ["agency_id"], unique=False)
        batch_op.create_index(batch_op.f("ix_study_day_members_day_analysis_id"), ["day_analysis_id"], unique=False)


def downgrade() -> None:
    op.drop_table("study_day_members")
