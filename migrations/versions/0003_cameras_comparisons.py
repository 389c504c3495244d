"""Camera profiles and sensor comparisons (issue 7): ``jobs.kind``, ``camera_profiles``, ``comparisons``.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-20
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _ts(name: str, nullable: bool = False) -> sa.Column:
    """A timezone-aware timestamp (``app.models.UTCDateTime`` in the models)."""
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def _id(name: str = "id", nullable: bool = False) -> sa.Column:
    return sa.Column(name, sa.String(length=32), nullable=nullable)


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(
            sa.Column("kind", sa.String(length=16), server_default=sa.text("'analyze'"), nullable=False)
        )

    op.create_table(
        "camera_profiles",
        _id(),
        _id("org_id"),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("camera", sa.JSON(), nullable=False),
        sa.Column("report", sa.JSON(), nullable=False),
        _id("source_job_id", nullable=True),
        _id("source_video_id", nullable=True),
        _ts("created_at"),
        sa.ForeignKeyConstraint(
            ["org_id"],
            ["organisations.id"],
            name="fk_camera_profiles_org_id_organisations",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_camera_profiles"),
    )
    with op.batch_alter_table("camera_profiles") as batch:
        batch.create_index("ix_camera_profiles_org_id_created_at", ["org_id", "created_at"])

    op.create_table(
        "comparisons",
        _id(),
        _id("org_id"),
        _id("job_id"),
        sa.Column("request", sa.JSON(), nullable=False),
        sa.Column("summary", sa.JSON(), nullable=False),
        sa.Column("aligned_csv", sa.LargeBinary(), nullable=True),
        _ts("created_at"),
        sa.ForeignKeyConstraint(
            ["org_id"], ["organisations.id"], name="fk_comparisons_org_id_organisations", ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name="fk_comparisons_job_id_jobs", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_comparisons"),
    )
    with op.batch_alter_table("comparisons") as batch:
        batch.create_index("ix_comparisons_org_id", ["org_id"])
        batch.create_index("ix_comparisons_job_id_created_at", ["job_id", "created_at"])


def downgrade() -> None:
    with op.batch_alter_table("comparisons") as batch:
        batch.drop_index("ix_comparisons_job_id_created_at")
        batch.drop_index("ix_comparisons_org_id")
    op.drop_table("comparisons")
    with op.batch_alter_table("camera_profiles") as batch:
        batch.drop_index("ix_camera_profiles_org_id_created_at")
    op.drop_table("camera_profiles")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("kind")
