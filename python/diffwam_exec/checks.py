"""Input checks shared by the Python modules (the core makes its own)."""

from __future__ import annotations

import math

import numpy as np

from diffwam_exec.errors import InvalidArgumentError, NonFiniteError, NotIncreasingError

ROTATION_TOLERANCE = 1e-6
"""The rotation checks' default tolerance, max |R^T R - I| entry: the core's
``DWM_ROTATION_TOLERANCE`` (tests/python/test_fuzz_c_abi.py checks that they agree), also for
the checks made in Python."""


def finite(name: str, value: float) -> float:
    """``value`` as a float, or ``NonFiniteError`` naming ``name`` if it is NaN or infinite."""
    value = float(value)
    if not math.isfinite(value):
        raise NonFiniteError(f"{name} is {value}")
    return value


def positive(name: str, value: float) -> float:
    """``value`` as a float, finite and > 0, else an error naming ``name``."""
    value = finite(name, value)
    if value <= 0.0:
        raise InvalidArgumentError(f"{name} must be > 0, got {value}")
    return value


def non_negative(name: str, value: float) -> float:
    """``value`` as a float, finite and >= 0, else an error naming ``name``."""
    value = finite(name, value)
    if value < 0.0:
        raise InvalidArgumentError(f"{name} must be >= 0, got {value}")
    return value


def probability(name: str, value: float) -> float:
    """``value`` as a float in [0, 1], else an error naming ``name``."""
    value = finite(name, value)
    if not 0.0 <= value <= 1.0:
        raise InvalidArgumentError(f"{name} must be in [0, 1], got {value}")
    return value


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
