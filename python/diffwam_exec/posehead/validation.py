"""Input checks shared by the pose-head modules: shapes are named, non-finite values are rejected.

Errors are the package's typed exceptions (``diffwam_exec.errors``), so a caller handles one kind
of error whether the pose head or the executor core found it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from diffwam_exec.errors import InvalidSizeError, NonFiniteError

Dim = int | None
"""An expected dimension: an exact size, or None for 'any size'."""


def _matches(shape: Sequence[int], expected: Sequence[Dim]) -> bool:
    return len(shape) == len(expected) and all(e is None or s == e for s, e in zip(shape, expected))


def _describe(expected: Sequence[Dim], names: Sequence[str]) -> str:
    sizes = ", ".join(name if size is None else str(size) for size, name in zip(expected, names))
    return f"({sizes}) = ({', '.join(names)})"


def check_shape(name: str, value: torch.Tensor | np.ndarray, expected: Sequence[Dim], names: Sequence[str]) -> None:
    """Raise InvalidSizeError naming the expected shape unless ``value.shape`` matches ``expected``."""
    if len(expected) != len(names):
        raise ValueError("check_shape: expected and names differ in length")
    shape = tuple(value.shape)
    if not _matches(shape, expected):
        raise InvalidSizeError(f"{name}: expected shape {_describe(expected, names)}, got {shape}")


def check_finite(name: str, value: torch.Tensor | np.ndarray) -> None:
    """Raise NonFiniteError if ``value`` holds a NaN or an infinity."""
    if isinstance(value, torch.Tensor):
        # Two reductions and no copy (a 1-4 GB feature tensor): NaN propagates through both, an
        # infinity makes one of them infinite. Only a failure pays for the index.
        if value.numel() == 0 or not value.is_floating_point() or (
                bool(torch.isfinite(value.amax())) and bool(torch.isfinite(value.amin()))):
            return
        bad = ~torch.isfinite(value)
        if bool(bad.any()):
            index = tuple(int(i) for i in torch.nonzero(bad)[0])
            raise NonFiniteError(f"{name}: NaN or Inf at index {index}")
    else:
        bad_np = ~np.isfinite(value)
        if bad_np.any():
            index = tuple(int(i) for i in np.argwhere(bad_np)[0])
            raise NonFiniteError(f"{name}: NaN or Inf at index {index}")


def check_floating(name: str, value: torch.Tensor) -> None:
    if not isinstance(value, torch.Tensor) or not value.is_floating_point():
        kind = value.dtype if isinstance(value, torch.Tensor) else type(value).__name__
        raise InvalidSizeError(f"{name}: expected a floating-point torch.Tensor, got {kind}")


def check_trailing(name: str, value: torch.Tensor | np.ndarray, trailing: Sequence[int]) -> None:
    """Raise InvalidSizeError unless ``value.shape`` ends with ``trailing`` (any leading batch dims)."""
    shape = tuple(value.shape)
    n = len(trailing)
    if len(shape) < n or shape[len(shape) - n :] != tuple(trailing):
        sizes = ", ".join(str(t) for t in trailing)
        raise InvalidSizeError(f"{name}: expected shape (..., {sizes}), got {shape}")
