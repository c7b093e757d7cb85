"""Strict JSON, the one way the application writes JSON: ``null`` for a missing number,
never the bare ``NaN``/``Infinity`` that Python's :mod:`json` emits by default (a strict
parser, e.g. a browser's or ``jq``'s, rejects them).

:func:`strict` turns a value into plain JSON data (non-finite floats become ``None``,
numpy scalars and arrays become Python numbers and lists, tuples become lists);
:func:`dumps` and :func:`write_json` serialise it with ``allow_nan=False``, so a value
that slipped past the sanitiser is an error, not an invalid file.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["dumps", "strict", "write_json"]


def strict(value: Any) -> Any:
    """``value`` as plain JSON data: non-finite floats are ``None``."""
    if isinstance(value, bool | str | int) or value is None:
        return value
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return strict(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [strict(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value  # json.dumps names anything else it cannot encode


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`strict` ``(value)``, refusing NaN and infinities."""
    return json.dumps(strict(value), allow_nan=False, **kwargs)


def write_json(path: str | Path, value: Any, *, indent: int | None = 1) -> Path:
    """Write ``value`` as strict JSON to ``path`` (its directory must exist)."""
    p = Path(path)
    p.write_text(dumps(value, indent=indent) + "\n")
    return p
