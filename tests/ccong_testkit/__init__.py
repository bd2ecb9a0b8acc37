"""Helpers and fixtures shared by the test folders, imported as ``ccong_testkit.<module>``: pytest puts tests/
on ``sys.path`` when it loads tests/conftest.py (a conftest outside a package, the default "prepend"
import mode), so no test adds paths itself. Named ``ccong_testkit``, not ``fixtures``: a top-level name on
``sys.path`` must not be one a PyPI package takes (``fixtures`` is), or an installed one would shadow it.

- :mod:`ccong_testkit.service`: PostgreSQL database, Redis, ``celery worker`` and ``ccong serve`` subprocesses
  (tests/api, tests/e2e, tests/faults); its fixtures ``pg_url``, ``redis_url``, ``queue_name`` are
  registered for every folder by tests/conftest.py.
- :mod:`ccong_testkit.observed`: small observed days (the I-24 day truncated, ``examples/observed-small``) as
  files, multipart parts or a zip.
- :mod:`ccong_testkit.study_days`: synthetic days (the calibrated 11/30 model with scaled demand and noise, labelled
  synthetic) and the real day cut to the same steps, for the study's tests and bench/bench_study.py.
- :mod:`ccong_testkit.browser`: the ``ccong serve`` process of the browser tests, Chromium's settings, screenshots.
- :mod:`ccong_testkit.faults`: a Redis server and a PostgreSQL cluster owned by one test, to restart mid-job.
"""
