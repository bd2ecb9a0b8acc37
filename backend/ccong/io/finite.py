"""The first NaN or infinity in parsed JSON or a model's dump (Python's json reads NaN and Infinity), by its
field path: what a refusal names, for the parameter file (``io.params``) and the service's options alike."""

from __future__ import annotations

import math
from typing import Any


def first_non_finite(obj: Any, path: str = "") -> str | None:
    """The path (``a.b[2]``, under ``path``) of the first NaN or infinite float in nested dicts and lists, or
    None; a non-finite ``obj`` itself is ``path`` (``value`` without one)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return path or "value"
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = first_non_finite(v, f"{path}.{k}" if path else str(k))
            if found:
                return found
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            found = first_non_finite(v, f"{path}[{i}]")
            if found:
                return found
    return None
