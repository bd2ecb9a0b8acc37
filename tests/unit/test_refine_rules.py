"""Screen, then refine (issue 30): which screened days the full MPC runs again on, and the rule's grammar."""

from __future__ import annotations

from typing import Any

import pytest

from ccong.figures import CC_THRESHOLD
from ccong.study.refine import (
    REFINE_MARGIN_POINTS,
    merged_row,
    parse_refine,
    refine_summary,
    select_refined,
)


def _row(date: str, cc: float | None, congested: bool = True, failed: bool = False) -> dict[str, Any]:
    return {"date": date, "controllable_congestion": cc, "congested": congested,
            "flags": ["failed"] if failed else [], "fidelity": "screen"}


ROWS = [_row("2022-11-28", 0.31), _row("2022-11-29", 0.80), _row("2022-11-30", 0.80), _row("2022-12-01", 0.0, False),
        _row("2022-12-02", None, False, failed=True), _row("2022-12-05", 0.287), _row("2022-12-06", 0.55)]


def test_top_n_takes_the_highest_screened_cc_ties_to_the_earlier_date() -> None:
    # 11/29 and 11/30 tie at 80 %: top:1 takes the earlier date; the uncongested and failed days never count
    assert select_refined(ROWS, parse_refine("top:1"), 0.36) == [1]
    assert select_refined(ROWS, parse_refine("top:3"), 0.36) == [1, 2, 6]
    assert select_refined(ROWS, parse_refine("top:99"), 0.36) == [0, 1, 2, 5, 6]
    # a share of the five eligible days, rounded up
    assert select_refined(ROWS, parse_refine("top:40%"), 0.36) == [1, 2]
    assert select_refined(ROWS, parse_refine("top:1%"), 0.36) == [1]
    assert select_refined([_row("2022-11-30", 0.0, False)], parse_refine("top:50%"), 0.36) == []
    # ties broken by date, not by the order given
    tied = [_row("2022-12-02", 0.5), _row("2022-11-28", 0.5)]
    assert select_refined(tied, parse_refine("top:1"), None) == [1]


def test_threshold_takes_the_days_within_the_stated_error_and_the_margin_of_the_cc_threshold() -> None:
    band = (0.36 + REFINE_MARGIN_POINTS) / 100
    assert CC_THRESHOLD == 0.3
    rows = [_row("2022-11-28", CC_THRESHOLD + band - 1e-6), _row("2022-11-29", CC_THRESHOLD - band + 1e-6),
            _row("2022-11-30", CC_THRESHOLD + band + 1e-4), _row("2022-12-01", CC_THRESHOLD - band - 1e-4),
            _row("2022-12-02", 0.30, congested=False), _row("2022-12-05", 0.30, failed=True)]
    assert select_refined(rows, parse_refine("threshold"), 0.36) == [0, 1]
    # a wider margin takes the two just outside; no stated error: the margin alone
    assert select_refined(rows, parse_refine("threshold:2"), 0.36) == [0, 1, 2, 3]
    assert select_refined(rows, parse_refine("threshold"), None) == []
    assert select_refined(ROWS, parse_refine("threshold"), 0.36) == [0, 5]  # 31 % and 28.7 %


@pytest.mark.parametrize("text", ["top", "top:", "top:0", "top:-1", "top:1.5", "top:0%", "top:101%", "threshold:",
                                  "threshold:-1", "thresholds", "all", "", "top:3 days"])
def test_a_bad_rule_names_the_field_and_the_grammar(text: str) -> None:
    with pytest.raises(ValueError) as e:
        parse_refine(text, "options.refine")
    message = str(e.value)
    assert message.startswith(f"options.refine = {text!r}") and "top:N" in message and "threshold" in message


def test_the_rule_text_the_summary_and_the_merged_rows() -> None:
    assert parse_refine(" TOP:3 ").text == "top:3" and parse_refine("top:10%").text == "top:10%"
    assert parse_refine("threshold").text == f"threshold:{REFINE_MARGIN_POINTS:g}"
    assert parse_refine("threshold:0.5").margin_points == 0.5
    chosen = select_refined(ROWS, parse_refine("top:2"), 0.36)
    s = refine_summary(parse_refine("top:2"), ROWS, chosen, 0.36)
    assert s["refined_days"] == 2 and s["refined_dates"] == ["2022-11-29", "2022-11-30"] and s["rule"] == "top:2"
    assert s["screened_days"] == 7 and s["eligible_days"] == 5 and "highest screened" in s["description"]
    t = refine_summary(parse_refine("threshold"), ROWS, [0, 5], 0.36)
    assert "1.36 points" in t["description"] and "30 %" in t["description"] and t["margin_points"] == 1.0
    full = {**ROWS[1], "controllable_congestion": 0.79, "fidelity": "full"}
    merged = merged_row(ROWS[1], full)
    assert merged["controllable_congestion"] == 0.79 and merged["screen_controllable_congestion"] == 0.80
    assert merged["refined"] is True and merged["fidelity"] == "full"
    kept = merged_row(ROWS[0], None)
    assert kept["refined"] is False and kept["fidelity"] == "screen" and kept.get("screen_controllable_congestion") is None
