"""studies: many days of one corridor (issue 28), each day an analysis run by the study's per-day engine call

Revision ID: 0007
Revises: 0006
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _fk(table: str, column: str, target: str, ondelete: str) -> sa.ForeignKeyConstraint:
    return sa.ForeignKeyConstraint([column], [f"{target}.id"], name=op.f(f"fk_{table}_{column}_{target}"),
                                   ondelete=ondelete)


def upgrade() -> None:
    op.create_table(
        "studies",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("agency_id", sa.String(length=32), nullable=False),
        sa.Column("corridor_id", sa.String(length=32), nullable=True),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("options", sa.JSON(), nullable=False),
        sa.Column("geometry", sa.JSON(), nullable=False),
        sa.Column("callback_url", sa.String(length=2000), nullable=True),
        sa.Column("webhook_state", sa.String(length=16), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        _fk("studies", "agency_id", "agencies", "CASCADE"),
        _fk("studies", "corridor_id", "corridors", "SET NULL"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_studies")),
    )
    with op.batch_alter_table("studies") as batch_op:
        batch_op.create_index(batch_op.f("ix_studies_agency_id"), ["agency_id"], unique=False)
        batch_op.create_index(batch_op.f("ix_studies_corridor_id"), ["corridor_id"], unique=False)
        batch_op.create_index("ix_studies_webhook_state", ["webhook_state"], unique=False)
    op.create_table(
        "study_days",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("agency_id", sa.String(length=32), nullable=False),
        sa.Column("study_id", sa.String(length=32), nullable=False),
        sa.Column("analysis_id", sa.String(length=32), nullable=False),
        sa.Column("date", sa.String(length=10), nullable=False),
        sa.Column("source", sa.String(length=300), nullable=False),
        sa.Column("synthetic", sa.Boolean(), nullable=False),
        sa.Column("reused", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        _fk("study_days", "agency_id", "agencies", "CASCADE"),
        _fk("study_days", "study_id", "studies", "CASCADE"),
        _fk("study_days", "analysis_id", "analyses", "CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_study_days")),
        sa.UniqueConstraint("study_id", "date", name="uq_study_days_study_id_date"),
    )
    with op.batch_alter_table("study_days") as batch_op:
        for column in ("agency_id", "study_id", "analysis_id"):
            batch_op.create_index(batch_op.f(f"ix_study_days_{column}"), [column], unique=False)
    op.create_table(
        "study_day_inputs",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("agency_id", sa.String(length=32), nullable=False),
        sa.Column("analysis_id", sa.String(length=32), nullable=False),
        sa.Column("content_key", sa.String(length=64), nullable=False),
        sa.Column("observed_npz", sa.LargeBinary(), nullable=False),
        sa.Column("params", sa.LargeBinary(), nullable=True),
        sa.Column("options", sa.JSON(), nullable=False),
        sa.Column("record", sa.JSON(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        _fk("study_day_inputs", "agency_id", "agencies", "CASCADE"),
        _fk("study_day_inputs", "analysis_id", "analyses", "CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_study_day_inputs")),
        sa.UniqueConstraint("analysis_id", name="uq_study_day_inputs_analysis_id"),
    )
    with op.batch_alter_table("study_day_inputs") as batch_op:
        batch_op.create_index("ix_study_day_inputs_agency_key", ["agency_id", "content_key"], unique=False)
    with op.batch_alter_table("webhook_deliveries") as batch_op:
        batch_op.add_column(sa.Column("study_id", sa.String(length=32), nullable=True))
        batch_op.create_foreign_key(op.f("fk_webhook_deliveries_study_id_studies"), "studies", ["study_id"], ["id"],
                                    ondelete="CASCADE")
        batch_op.create_index(batch_op.f("ix_webhook_deliveries_study_id"), ["study_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("webhook_deliveries") as batch_op:
        batch_op.drop_index(batch_op.f("ix_webhook_deliveries_study_id"))
        batch_op.drop_constraint(op.f("fk_webhook_deliveries_study_id_studies"), type_="foreignkey")
        batch_op.drop_column("study_id")
    op.drop_table("study_day_inputs")
    op.drop_table("study_days")
    op.drop_table("studies")
