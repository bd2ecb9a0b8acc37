"""A JSON column's value serialized where it was parsed.

A 3 MB scenario's ``json.dumps`` held the API's interpreter for about 0.1 s, one C call that no other request
can interrupt. The upload process (``ccong.api.http.offload``) parses and validates an upload; it now also encodes
the value the database stores and makes the NUL check on it, so that the API's process writes the text as it
is: :func:`serialize` is the engines' JSON serializer, and ``db.session``'s NUL check before a flush
(:func:`nul_path`) reads :attr:`EncodedJSON.nul_path`.
"""

from __future__ import annotations

import json
from typing import Any

_MAY_HOLD_TEXT = (str, dict, list, tuple)


def _numbers_only(values: list[Any] | tuple[Any, ...]) -> bool:
    """Every item is a number (no text anywhere in it): one C-speed pass."""
    try:
        max(map(abs, values), default=0)
    except TypeError:
        return False
    return True


def nul_path(value: Any, path: str) -> str | None:
    """The path of the first text holding a NUL in a column's value, or None. A scenario's series are lists
    of thousands of numbers: each such list is passed over in one C-speed test (it was one json.dumps of
    the whole value, as long as the database's own serialization: 0.35 s of the API's interpreter for a
    3 MB scenario), and no path string is built for a number."""
    stack = [(value, path)]
    while stack:
        node, at = stack.pop()
        if isinstance(node, str):
            if "\x00" in node:
                return at
        elif isinstance(node, dict):
            for k, v in node.items():
                if isinstance(k, str) and "\x00" in k:
                    return at
                if isinstance(v, _MAY_HOLD_TEXT):
                    stack.append((v, f"{at}.{k}"))
        elif isinstance(node, (list, tuple)) and not _numbers_only(node):
            stack.extend((v, f"{at}[{i}]") for i, v in enumerate(node) if isinstance(v, _MAY_HOLD_TEXT))
    return None


class EncodedJSON:
    """The JSON text of a column's value, with the path of the first text in it holding a NUL (or None)."""

    __slots__ = ("text", "nul_path")

    def __init__(self, value: Any) -> None:
        self.text = json.dumps(value)  # as the engines' default serializer writes it: the same stored text
        self.nul_path = nul_path(value, "")

    def __repr__(self) -> str:
        return f"EncodedJSON({len(self.text)} characters)"


def serialize(value: Any) -> str:
    """The engines' ``json_serializer``: an :class:`EncodedJSON` as its text, anything else as json.dumps."""
    return value.text if isinstance(value, EncodedJSON) else json.dumps(value)
