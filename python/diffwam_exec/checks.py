"""Input checks shared by the Python modules (the core makes its own)."""

from __future__ import annotations

import numpy as np

from diffwam_exec.errors import NotIncreasingError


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
