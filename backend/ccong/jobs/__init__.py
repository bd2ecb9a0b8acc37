"""Job machinery shared by the Celery worker (``worker/``) and the embedded pool (``local.py``):
``runner.run_job`` is the one job function; ``store`` holds its database operations; ``queue`` sends
jobs; ``reaper`` requeues or fails jobs whose worker died."""
