"""The executor's clock: sleeping and spinning until a time, on a sped-up clock too."""

from __future__ import annotations

import time

import pytest

from diffwam_exec.mavlink import clock as clock_module
from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.errors import InvalidArgumentError


@pytest.mark.parametrize("speedup", [1.0, 4.0])
def test_sleep_until_and_spin_until_return_at_or_after_the_time(speedup):
    clock = MonotonicClock(speedup=speedup)
    for wait in (clock.sleep_until, clock.spin_until):
        deadline = clock.now_s() + 0.02 * speedup
        wait(deadline)
        assert clock.now_s() >= deadline
        wait(deadline - 1.0)  # a time already passed: returns at once
        assert clock.now_s() - deadline < 0.5 * speedup


def test_spin_until_never_sleeps_and_sleep_until_spins_only_its_last_part(monkeypatch):
    clock = MonotonicClock(spin_s=0.005)
    slept = []
    monkeypatch.setattr(clock_module.time, "sleep", lambda s: (slept.append(s), time.perf_counter())[1])
    clock.spin_until(clock.now_s() + 0.01)
    assert slept == []
    clock.sleep_until(clock.now_s() + 0.02)
    assert len(slept) == 1 and 0.0 < slept[0] <= 0.015 + 1e-3  # the last 5 ms spun


def test_bad_clock_settings_are_refused():
    with pytest.raises(InvalidArgumentError, match="speedup"):
        MonotonicClock(speedup=0.0)
    with pytest.raises(InvalidArgumentError, match="spin_s"):
        MonotonicClock(spin_s=-1.0)
