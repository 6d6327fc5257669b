"""Distribution (bounded-memory percentiles for the shell's timings) against numpy on the same values."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from diffwam_exec.record.distribution import RELATIVE_ACCURACY, Distribution
from diffwam_exec.mavlink.flight_stats import FlightStats


def _within_rank(value: float, data: np.ndarray, q: float) -> bool:
    """value within the sketch's relative accuracy of a value ranked about q percent: between the
    values of the ranks on either side of q (numpy's lower and higher methods), widened by 1 %."""
    lower = float(np.percentile(data, q, method="lower"))
    higher = float(np.percentile(data, q, method="higher"))
    low = min(lower * (1 - RELATIVE_ACCURACY), lower * (1 + RELATIVE_ACCURACY))
    high = max(higher * (1 - RELATIVE_ACCURACY), higher * (1 + RELATIVE_ACCURACY))
    return low - 1e-15 <= value <= high + 1e-15


@pytest.mark.parametrize("draw", ["lognormal_durations", "lateness_with_zeros_and_negatives", "few_values"])
def test_percentiles_are_within_the_relative_accuracy_of_numpys(draw):
    rng = np.random.default_rng(7)
    data = {
        "lognormal_durations": rng.lognormal(math.log(30e-6), 1.0, 20000),            # tick work (s)
        "lateness_with_zeros_and_negatives": np.concatenate([np.zeros(500), -rng.exponential(1e-6, 200),
                                                             rng.exponential(2e-4, 5000)]),
        "few_values": np.array([3e-3, 1e-3, 2e-3]),
    }[draw]
    distribution = Distribution()
    for value in rng.permutation(data):
        distribution.append(value)
    assert len(distribution) == data.size
    assert distribution.min == data.min() and distribution.max == data.max()  # exact
    assert distribution.mean == pytest.approx(data.mean(), rel=1e-9, abs=1e-18)
    for q in (0.0, 1.0, 25.0, 50.0, 90.0, 99.0, 99.9, 100.0):
        value = distribution.percentile(q)
        assert _within_rank(value, data, q), (q, value, np.percentile(data, q))


def test_memory_stays_bounded_where_an_array_of_every_value_grows():
    rng = np.random.default_rng(3)
    values = rng.lognormal(math.log(1e-4), 2.0, 100_000).tolist()  # spread over ~6 decades
    distribution = Distribution()
    for value in values[:1000]:  # the bins the range needs are made by then
        distribution.append(value)
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        for value in values[1000:]:
            distribution.append(value)
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # 99,000 more values: an array would have grown 792 kB; the sketch's bins were mostly there.
    assert after - before < 64_000, after - before
    assert len(distribution) == 100_000


def test_extreme_ranges_collapse_instead_of_growing():
    distribution = Distribution()
    for exponent in range(-300, 300, 1):  # 600 decades: beyond the bin limit's 17
        distribution.append(10.0 ** exponent)
    assert distribution.max == 1e299 and distribution.min == 1e-300
    assert distribution.percentile(100.0) == 1e299
    # The highest decades keep their accuracy (the lowest bins are the ones merged).
    assert distribution.percentile(99.0) == pytest.approx(np.percentile(10.0 ** np.arange(-300.0, 300.0), 99.0,
                                                                        method="lower"), rel=0.5)


def test_bad_input_is_an_error_and_leaves_the_distribution_as_it_was():
    distribution = Distribution()
    distribution.append(1e-3)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="finite"):
            distribution.append(bad)
    assert len(distribution) == 1 and distribution.percentile(50) == pytest.approx(1e-3, rel=RELATIVE_ACCURACY)
    with pytest.raises(ValueError, match="outside 0-100"):
        distribution.percentile(101.0)
    with pytest.raises(ValueError, match="keeps no samples"):
        distribution.samples


def test_empty_is_nan_and_samples_are_kept_in_order_when_asked():
    empty = Distribution()
    assert len(empty) == 0 and math.isnan(empty.percentile(50)) and math.isnan(empty.max) and math.isnan(empty.mean)
    kept = Distribution(keep_samples=True)
    for value in (3.0, 1.0, 2.0):
        kept.append(value)
    assert list(kept.samples) == [3.0, 1.0, 2.0]


def test_flight_stats_hold_one_distribution_per_timing():
    stats, kept = FlightStats(), FlightStats(keep_samples=True)
    names = ("tick_lateness_s", "tick_work_s", "tick_wall_s", "decide_work_s", "warm_up_work_s", "estimate_work_s")
    assert len({id(getattr(stats, name)) for name in names}) == len(names)  # not one shared object
    stats.tick_work_s.append(2e-5)
    kept.tick_work_s.append(2e-5)
    assert len(stats.tick_work_s) == 1 and len(stats.tick_lateness_s) == 0
    assert list(kept.tick_work_s.samples) == [2e-5]
