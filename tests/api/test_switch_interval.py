"""An API process hands Python's interpreter lock over every ``gil_switch_interval_s`` (1 ms by default
instead of Python's 5 ms): a short read no longer waits 5 ms at each hand-over behind a request that
computes (bench_load's p50 fell from 38-45 ms to 18-35 ms)."""

from __future__ import annotations

import sys
from collections.abc import Iterator

import pytest
from pydantic import ValidationError

from ccong.api.app import create_app
from ccong.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture()
def restore_interval() -> Iterator[None]:
    before = sys.getswitchinterval()
    yield
    sys.setswitchinterval(before)


def test_the_app_sets_the_interval_from_its_settings(api_settings: Settings, restore_interval: None) -> None:
    assert Settings().gil_switch_interval_s == 0.001
    create_app(api_settings.model_copy(update={"gil_switch_interval_s": 0.002}))
    assert sys.getswitchinterval() == pytest.approx(0.002)
    create_app(api_settings)
    assert sys.getswitchinterval() == pytest.approx(0.001)


@pytest.mark.parametrize("value", ["0", "-1", "1"])
def test_an_interval_out_of_range_is_refused_by_name(value: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CCONG_GIL_SWITCH_INTERVAL_S", value)
    with pytest.raises(ValidationError, match="gil_switch_interval_s"):
        Settings()
