"""The fixtures every test folder may use; the helpers behind them live in the tests/ccong_testkit package.

Folder conftests (tests/api, tests/browser, tests/unit, tests/corridor) add what only their tests use.
"""

from __future__ import annotations

from ccong_testkit.service import own_pg_url, pg_url, queue_name, redis_url

__all__ = ["own_pg_url", "pg_url", "queue_name", "redis_url"]
