"""scenario_observed: the observed fields (speed, density, flow) an observed scenario was built from

Revision ID: 0003
Revises: 0002
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "scenario_observed",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("scenario_id", sa.String(length=32), nullable=False),
        sa.Column("agency_id", sa.String(length=32), nullable=False),
        sa.Column("steps", sa.Integer(), nullable=False),
        sa.Column("n_segments", sa.Integer(), nullable=False),
        sa.Column("fields_npz", sa.LargeBinary(), nullable=False),
        sa.Column("meta", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["agency_id"], ["agencies.id"], name=op.f("fk_scenario_observed_agency_id_agencies"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["scenario_id"], ["scenarios.id"],
                                name=op.f("fk_scenario_observed_scenario_id_scenarios"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_scenario_observed")),
        sa.UniqueConstraint("scenario_id", name="uq_scenario_observed_scenario_id"),
    )
    with op.batch_alter_table("scenario_observed", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_scenario_observed_agency_id"), ["agency_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("scenario_observed", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_scenario_observed_agency_id"))
    op.drop_table("scenario_observed")
