"""Alembic migrations of the service's database (run them with ``app.db.upgrade`` or ``vbi db upgrade``)."""
