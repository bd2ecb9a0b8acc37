"""study_day_inputs.fitted_params: a study day's calibrated fit, kept with the day and taken by the next run of
the same day under the same calibration options (a refined day, a study under other analysis options)

Revision ID: 0010
Revises: 0009
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("study_day_inputs") as batch_op:
        batch_op.add_column(sa.Column("calibration_key", sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column("fitted_params", sa.LargeBinary(), nullable=True))
        batch_op.create_index("ix_study_day_inputs_agency_calibration", ["agency_id", "calibration_key"],
                              unique=False)


def downgrade() -> None:
    with op.batch_alter_table("study_day_inputs") as batch_op:
        batch_op.drop_index("ix_study_day_inputs_agency_calibration")
        batch_op.drop_column("fitted_params")
        batch_op.drop_column("calibration_key")
