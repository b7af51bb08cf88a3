"""Strict reading of values from JSON/YAML files: integers that are integers, numbers that are numbers.

The callers (the calibration file, board files) name the file and the key; these helpers only say whether
a value is what was asked for, so one rule holds everywhere: ``True`` is not the number 1, ``640.5`` is not
an image width, ``"6"`` is not a count, and a matrix has exactly the shape it should.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

__all__ = ["as_int", "describe", "is_real", "real_array"]


def is_real(value: Any) -> bool:
    """True for a real number (Python or numpy int/float); False for bools, strings, None and containers."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def as_int(value: Any) -> int | None:
    """``value`` as an int when it is an integer (an int, a numpy integer, or a float with an integral finite
    value such as ``640.0``), else None. Bools are not integers here."""
    if not is_real(value):
        return None
    if isinstance(value, numbers.Integral):
        return int(value)
    v = float(value)
    return int(v) if math.isfinite(v) and v.is_integer() else None


def real_array(value: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """``value`` (nested lists/tuples or an array) as a float64 array of exactly ``shape`` when every element is
    a real number (non-finite values included: check them with ``np.isfinite``), else None."""
    if isinstance(value, np.ndarray):
        if value.shape != shape or value.dtype.kind not in "iuf":
            return None
        return value.astype(np.float64)
    if not shape:
        return np.float64(value) if is_real(value) else None  # type: ignore[return-value]
    if not isinstance(value, (list, tuple)) or len(value) != shape[0]:
        return None
    rows = [real_array(v, shape[1:]) for v in value]
    if any(r is None for r in rows):
        return None
    return np.array(rows, dtype=np.float64).reshape(shape)


def describe(value: Any, limit: int = 80) -> str:
    """A short ``repr`` of a value for a message (long values are cut with "...")."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
