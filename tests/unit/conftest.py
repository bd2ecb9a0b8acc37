from __future__ import annotations

import pytest
from ccong_testkit.scenarios import jammed

from ccong.scenario import Scenario

__all__ = ["jammed"]


@pytest.fixture(scope="session")
def jammed_scenario() -> Scenario:
    return jammed()
