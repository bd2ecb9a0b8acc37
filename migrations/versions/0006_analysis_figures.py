"""analysis figures: the plotly JSON of a succeeded analysis's figures, written by the worker with its result

Revision ID: 0006
Revises: 0005
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "analysis_figures",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("analysis_id", sa.String(length=32), nullable=False),
        sa.Column("agency_id", sa.String(length=32), nullable=False),
        sa.Column("name", sa.String(length=40), nullable=False),
        sa.Column("units", sa.String(length=10), nullable=False),
        sa.Column("body", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["agency_id"], ["agencies.id"], name=op.f("fk_analysis_figures_agency_id_agencies"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["analysis_id"], ["analyses.id"],
                                name=op.f("fk_analysis_figures_analysis_id_analyses"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_analysis_figures")),
        sa.UniqueConstraint("analysis_id", "name", "units", name="uq_analysis_figures_name_units"),
    )
    with op.batch_alter_table("analysis_figures") as batch_op:
        batch_op.create_index(batch_op.f("ix_analysis_figures_agency_id"), ["agency_id"], unique=False)


def downgrade() -> None:
    op.drop_table("analysis_figures")
