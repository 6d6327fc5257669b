"""Input checks shared by the Python modules (the core makes its own)."""

from __future__ import annotations

import math
import numbers

import numpy as np

from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NonFiniteError, NotIncreasingError

ROTATION_TOLERANCE = 1e-6
"""The rotation checks' default tolerance, max |R^T R - I| entry: the core's
``DWM_ROTATION_TOLERANCE`` (tests/python/fuzz/test_zz_contract.py checks that they agree), also for
the checks made in Python."""


def finite(name: str, value: object) -> float:
    """``value`` as a float: a real number (not a bool), finite; else an error naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidArgumentError(f"{name}: expected a real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise NonFiniteError(f"{name} must be finite, got {value}")
    return value


def positive(name: str, value: object) -> float:
    """``value`` as a float, finite and > 0, else an error naming ``name``."""
    value = finite(name, value)
    if value <= 0.0:
        raise InvalidArgumentError(f"{name} must be > 0, got {value}")
    return value


def non_negative(name: str, value: object) -> float:
    """``value`` as a float, finite and >= 0 (a duration in seconds, a distance), else an error
    naming ``name``."""
    value = finite(name, value)
    if value < 0.0:
        raise InvalidArgumentError(f"{name} must be >= 0, got {value}")
    return value


def probability(name: str, value: object) -> float:
    """``value`` as a float in [0, 1], else an error naming ``name``."""
    value = finite(name, value)
    if not 0.0 <= value <= 1.0:
        raise InvalidArgumentError(f"{name} must be in [0, 1], got {value}")
    return value


def count(name: str, value: object, low: int, high: int | None = None) -> int:
    """``value`` as an int (not a bool) in [low, high] (no upper bound for None)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low or (high is not None and value > high):
        bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise InvalidArgumentError(f"{name} must be an integer {bound}, got {value!r}")
    return int(value)


def real_scalar(name: str, value: object) -> float:
    """A real number given as a Python or numpy scalar or a 0-d array, finite, as a float."""
    array = np.asarray(value)
    if array.shape != () or array.dtype.kind not in "fiu":
        raise InvalidArgumentError(f"{name}: expected a real number, got {value!r}")
    number = float(array)
    if not math.isfinite(number):
        raise NonFiniteError(f"{name}: not finite: {number}")
    return number


def real_vector(name: str, value: object, length: int = 3) -> np.ndarray:
    """A read-only float64 copy of a real (length,) vector, every entry finite: the caller's
    array may change afterwards without changing it."""
    array = np.asarray(value)
    if array.dtype.kind not in "fiu":
        raise InvalidArgumentError(f"{name}: expected real numbers, got an array of dtype {array.dtype}")
    if array.shape != (length,):
        raise InvalidSizeError(f"{name}: expected shape ({length},), got {array.shape}")
    array = array.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise NonFiniteError(f"{name}: not finite: {array}")
    array.setflags(write=False)
    return array


def require_strictly_increasing(values: np.ndarray, name: str, element: str | None = None) -> None:
    """Raise ``NotIncreasingError`` naming the first ``element[k] <= element[k - 1]`` of ``name``
    (``element`` defaults to ``name``)."""
    steps = np.diff(values)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        e = name if element is None else element
        raise NotIncreasingError(
            f"{name} must be strictly increasing: {e}[{k}] = {values[k]} <= {e}[{k - 1}] = {values[k - 1]}"
        )
