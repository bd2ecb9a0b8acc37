"""Strict JSON for every body and uploaded JSON file: one parser, one set of refusals.

``json.loads`` alone lets through what later breaks the service or misleads its messages: ``NaN`` and
``1e400`` (which becomes infinity and then reads as "less than or equal to 20000"), integers of thousands of
digits (Python refuses to convert them: a 500), nesting deep enough to exhaust the stack, and NUL
characters, which PostgreSQL cannot store in text. :func:`loads_strict` refuses each with the path of the
value (``options.np``, ``segments[2].tau_s``) and the fix: syntax errors are 400 (not JSON at all), the
rest 422 (JSON, but not a value the service can take).
"""

from __future__ import annotations

import json
import math
from typing import Any

#: deeper than any corridor, scenario or parameter file (a scenario is 4 levels deep)
MAX_DEPTH = 32
#: a 64-bit integer; no field of the service needs more
MAX_INT_DIGITS = 19


class JsonProblem(Exception):
    def __init__(self, status: int, message: str, field: str) -> None:
        super().__init__(message)
        self.status, self.message, self.field = status, message, field


class _Unusable:
    """A number the parser read but the service cannot use, kept with its text until its path is known."""

    def __init__(self, text: str, why: str) -> None:
        self.text, self.why = text, why


def _parse_float(text: str) -> Any:
    value = float(text)
    if value in (float("inf"), float("-inf")):
        return _Unusable(text, "overflows a double (the largest is about 1.8e308)")
    return value


def _parse_int(text: str) -> Any:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        return _Unusable(f"{text[:12]}... ({digits} digits)",
                         f"is an integer of {digits} digits; the service takes at most {MAX_INT_DIGITS}")
    return int(text)


def _parse_constant(text: str) -> Any:
    return _Unusable(text, "is not finite: JSON has no NaN or Infinity; give a number")


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _problem(value: _Unusable, path: str, what: str) -> JsonProblem:
    field = path or what
    return JsonProblem(422, f"{field} = {value.text} {value.why}", field)


#: values with nothing to refuse in them, once a number is known to be finite and short (``_unusable``)
_PLAIN = (int, float, bool, type(None))
#: the smallest integer of more than MAX_INT_DIGITS digits
_TOO_MANY_DIGITS = 10**MAX_INT_DIGITS


class _NumberToName(Exception):
    """The C parser's tree holds a number the callbacks would have refused (infinite, or too many digits):
    parse again with them, so that the refusal quotes its text."""


def _unusable(value: Any) -> bool:
    return (type(value) is float and not math.isfinite(value)) or (type(value) is int and
                                                                   abs(value) >= _TOO_MANY_DIGITS)


def _plain_numbers(values: Any) -> bool:
    """Every value is a finite number (or a boolean) of at most MAX_INT_DIGITS digits; one C-speed pass."""
    try:
        return bool(max(map(abs, values), default=0) < _TOO_MANY_DIGITS)
    except TypeError:  # a string, a container, a null, or a constant the parser kept
        return False


def check_tree(obj: Any, what: str = "body") -> None:
    """Refuse unusable numbers, NUL characters and excessive nesting anywhere in a parsed JSON value.
    Numbers, booleans and nulls are not visited one by one (a scenario's series are lists of thousands of
    numbers: a path string for each made this the larger half of a large body's parse), only checked in
    bulk; raises ``_NumberToName`` for a number of the C parser that the callbacks would have refused."""
    stack: list[tuple[Any, str, int]] = [(obj, "", 1)]
    while stack:
        node, path, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise JsonProblem(422, f"{path or what} is nested more than {MAX_DEPTH} levels deep; no corridor, scenario "
                              "or parameter file is: send the documented structure (see /docs)", path or what)
        if isinstance(node, _Unusable):
            raise _problem(node, path, what)
        if isinstance(node, str):
            if "\x00" in node:
                raise JsonProblem(422, f"{path or what} contains a NUL character (\\u0000); remove it", path or what)
        elif isinstance(node, dict):
            for key, value in node.items():
                if "\x00" in key:
                    raise JsonProblem(422, f"a key of {path or what} contains a NUL character (\\u0000); remove it",
                                      path or what)
                if depth >= MAX_DEPTH or not isinstance(value, _PLAIN):
                    stack.append((value, _join(path, key), depth + 1))
                elif _unusable(value):
                    raise _NumberToName
        elif isinstance(node, list):
            if depth < MAX_DEPTH and _plain_numbers(node):
                continue
            for i, value in enumerate(node):
                if depth >= MAX_DEPTH or not isinstance(value, _PLAIN):
                    stack.append((value, _join(path, i), depth + 1))
                elif _unusable(value):
                    raise _NumberToName


def check_strict(data: bytes) -> None:
    """:func:`loads_strict` for its refusal only: the parsed value stays where it was parsed (the upload
    process, for a large body: sending a 3 MB scenario's objects back would cost the API's process more than
    the parse it was spared)."""
    loads_strict(data)


def loads_strict(data: bytes | str, what: str = "body", syntax_status: int = 400) -> Any:
    """Parse JSON strictly (see the module doc); ``what`` names the body or file in messages."""
    if isinstance(data, bytes):
        try:
            data = data.decode("utf-8")
        except UnicodeDecodeError as e:
            raise JsonProblem(syntax_status, f"{what} is not UTF-8 text ({e}); send JSON encoded as UTF-8", what) from e
    try:  # the C parser's numbers first: a Python call per number made a 3 MB scenario's parse 3x slower
        obj = json.loads(data, parse_constant=_parse_constant)
        check_tree(obj, what)
        return obj
    except (ValueError, RecursionError, _NumberToName):
        pass  # a syntax error, an integer of thousands of digits, or a number to name: the exact parse below
    try:
        obj = json.loads(data, parse_float=_parse_float, parse_int=_parse_int, parse_constant=_parse_constant)
    except RecursionError as e:
        raise JsonProblem(422, f"{what} is nested too deeply to be a corridor, a scenario or a parameter file", what) from e
    except json.JSONDecodeError as e:
        raise JsonProblem(syntax_status, f"{what} is not valid JSON ({e.msg} at line {e.lineno} column {e.colno}); "
                          "send a JSON object", what) from e
    except ValueError as e:  # anything else the decoder refuses
        raise JsonProblem(422, f"{what} cannot be read as JSON ({e})", what) from e
    check_tree(obj, what)
    return obj
