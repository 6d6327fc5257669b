"""A measured quantity's distribution in bounded memory: count, mean, extremes and percentiles.

The shell times every control tick (lateness, CPU and wall time), every decision, warm-up and
estimate update: at 50 Hz an array of every value grew 8 bytes a tick per quantity, 4.3 MB in a
30-minute flight for the six of them (the real-time soak's RSS check). A ``Distribution`` keeps a
DDSketch (DataDog's relative-error quantile sketch, the ``ddsketch`` package) instead: its
percentiles are within ``relative_accuracy`` (1 %) of the value of that rank, in memory bounded by
the sketch's bin limit however long the flight, at under a microsecond a value.

``keep_samples=True`` also keeps every value in order (``samples``), for a benchmark that pairs
ticks with what it did to them; it grows as the arrays did.
"""

from __future__ import annotations

import math
from array import array

from ddsketch import LogCollapsingLowestDenseDDSketch

RELATIVE_ACCURACY = 0.01
"""A percentile is within 1 % of the value of its rank."""

BIN_LIMIT = 2048
"""Bins per sign: with 1 % accuracy they span 17 decades (1 ns to 1e8 s) before the lowest are
merged, so durations never reach it; it bounds the memory (tens of kB) of any input."""


class Distribution:
    """Values of one quantity (one unit throughout: seconds, say), added with ``append``."""

    def __init__(self, keep_samples: bool = False) -> None:
        self._sketch = LogCollapsingLowestDenseDDSketch(RELATIVE_ACCURACY, bin_limit=BIN_LIMIT)
        self._samples = array("d") if keep_samples else None
        self._min = math.inf
        self._max = -math.inf

    def append(self, value: float) -> None:
        """Add one value; a non-finite one is a ValueError (it would poison every percentile)."""
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"a distribution takes finite values, not {value}")
        self._sketch.add(value)
        self._min = min(self._min, value)
        self._max = max(self._max, value)
        if self._samples is not None:
            self._samples.append(value)

    def __len__(self) -> int:
        return int(self._sketch.count)

    @property
    def min(self) -> float:
        """The smallest value, exactly (NaN when empty)."""
        return self._min if len(self) else math.nan

    @property
    def max(self) -> float:
        """The largest value, exactly (NaN when empty)."""
        return self._max if len(self) else math.nan

    @property
    def mean(self) -> float:
        """The mean, exactly (NaN when empty)."""
        return self._sketch.sum / self._sketch.count if len(self) else math.nan

    def percentile(self, q: float) -> float:
        """The value of rank ``q`` percent (0-100), within ``RELATIVE_ACCURACY`` of the value a
        sort would give, clipped to the exact extremes; NaN when empty."""
        if not 0.0 <= q <= 100.0:
            raise ValueError(f"percentile {q} is outside 0-100")
        if not len(self):
            return math.nan
        if q == 0.0:
            return self._min
        if q == 100.0:
            return self._max
        return min(max(float(self._sketch.get_quantile_value(q / 100.0)), self._min), self._max)

    @property
    def samples(self) -> array:
        """Every value in order: only with ``keep_samples``."""
        if self._samples is None:
            raise ValueError("this distribution keeps no samples (Distribution(keep_samples=True) does)")
        return self._samples
