"""Persistence: SQLAlchemy models, engine/session setup, migrations check and repositories."""
