"""study refine: a study screened first, then its chosen days refined with the full MPC (issue 30)

Revision ID: 0008
Revises: 0007
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("studies") as batch_op:
        batch_op.add_column(sa.Column("refine_state", sa.String(length=16), nullable=True))
        batch_op.create_index(batch_op.f("ix_studies_refine_state"), ["refine_state"], unique=False)
    with op.batch_alter_table("study_days") as batch_op:
        batch_op.add_column(sa.Column("refined_analysis_id", sa.String(length=32), nullable=True))
        batch_op.create_foreign_key(op.f("fk_study_days_refined_analysis_id_analyses"), "analyses",
                                    ["refined_analysis_id"], ["id"], ondelete="SET NULL")
        batch_op.create_index(batch_op.f("ix_study_days_refined_analysis_id"), ["refined_analysis_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("study_days") as batch_op:
        batch_op.drop_index(batch_op.f("ix_study_days_refined_analysis_id"))
        batch_op.drop_constraint(op.f("fk_study_days_refined_analysis_id_analyses"), type_="foreignkey")
        batch_op.drop_column("refined_analysis_id")
    with op.batch_alter_table("studies") as batch_op:
        batch_op.drop_index(batch_op.f("ix_studies_refine_state"))
        batch_op.drop_column("refine_state")
