"""The Celery worker of the ccong service: ``celery -A worker.celery_app worker``."""
