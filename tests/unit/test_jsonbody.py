"""Strict JSON: the fast path (the C parser's numbers, checked in bulk) takes and refuses exactly what the
exact parse (a Python callback per number) does, with the same messages naming the value's path; and the
database's NUL guard, which passes over lists of numbers in bulk too."""

from __future__ import annotations

import json

import pytest

from ccong.api.http.jsonbody import MAX_DEPTH, JsonProblem, loads_strict


def refusal(text: str) -> JsonProblem:
    with pytest.raises(JsonProblem) as e:
        loads_strict(text.encode())
    return e.value


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ('{"a": [1, 2.5, 1e400]}', "a[2]", "1e400 overflows a double"),
        ('{"a": {"b": -1e400}}', "a.b", "-1e400 overflows a double"),
        ('{"a": [1, 12345678901234567890123]}', "a[1]", "integer of 23 digits"),
        ('{"a": 10000000000000000000}', "a", "integer of 20 digits"),
        ('{"a": [' + "9" * 5000 + "]}", "a[0]", "integer of 5000 digits"),
        ('{"a": [1.0, NaN]}', "a[1]", "NaN is not finite"),
        ('{"a": Infinity}', "a", "Infinity is not finite"),
        ('{"a": ["x\\u0000y"]}', "a[0]", "NUL"),
        ('{"a\\u0000": 1}', "body", "a key of body contains a NUL"),
        ('{"a": ' + "[" * MAX_DEPTH + "1" + "]" * MAX_DEPTH + "}", "a" + "[0]" * (MAX_DEPTH - 1), "nested more than"),
    ],
)
def test_refusals_name_the_value(text: str, field: str, words: str) -> None:
    problem = refusal(text)
    assert problem.status == 422 and problem.field == field and words in problem.message, problem.message


def test_syntax_errors_are_400() -> None:
    assert refusal('{"a": [1, 2,]}').status == 400


def test_what_is_taken_is_what_the_exact_parse_gives() -> None:
    body = {"name": "wide", "steps": 3, "series": [[float(i) / 7, i, 1e25, -0.0, True, None] for i in range(2000)],
            "big": 9_999_999_999_999_999_999, "nested": {"x": [[1, [2, ["s"]]]]}}
    text = json.dumps(body)
    assert loads_strict(text) == json.loads(text) == body
    # the object and 30 lists: the number is the 32nd level, allowed; one list more puts it at the 33rd
    deepest = "[" * (MAX_DEPTH - 2) + "1" + "]" * (MAX_DEPTH - 2)
    assert loads_strict('{"a": ' + deepest + "}")["a"] is not None
    assert "nested more than" in refusal('{"a": [' + deepest + "]}").message


def test_the_database_guard_finds_a_nul_among_numbers() -> None:
    """The before-flush check passes over lists of numbers in bulk, and still names a NUL anywhere else."""
    from ccong.db.encoded import nul_path

    series = [float(i) for i in range(10_000)]
    assert nul_path({"demand": series, "on_ramps": [{"inflow": series}], "name": "ok"}, "body") is None
    assert nul_path({"a": [1.0, 2, {"b": "x\x00"}]}, "body") == "body.a[2].b"
    assert nul_path({"a": [[1, 2], [3, "\x00"]]}, "c") == "c.a[1][1]"
    assert nul_path({"a\x00": 1}, "k") == "k" and nul_path(("a", "b\x00"), "t") == "t[1]"
    assert nul_path([1, True, None, "\x00"], "n") == "n[3]"
