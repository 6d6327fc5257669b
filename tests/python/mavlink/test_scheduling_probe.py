"""The scheduling probe (tools/scheduling_probe.py) that tells the machine's own stalls from the
executor's in the real-time soak: the stall arithmetic against a brute-force timeline, the gap
verdict on hand-worked cases, and a real probe process that must see a stop of known length."""

from __future__ import annotations

import importlib.util
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

ROOT = Path(__file__).resolve().parents[3]


def _load_probe():
    spec = importlib.util.spec_from_file_location("diffwam_scheduling_probe", ROOT / "tools" / "scheduling_probe.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is made
    spec.loader.exec_module(module)
    return module


probe = _load_probe()

GRID_S = 1e-4


def _brute_force_stalled_s(stalls_per_cpu, t_from, t_to):
    """How long some CPU was stalled in [t_from, t_to], on a 0.1 ms grid."""
    t = np.arange(t_from, t_to, GRID_S) + GRID_S / 2
    stalled = np.zeros(t.size, dtype=bool)
    for stalls in stalls_per_cpu:
        for start, duration in stalls:
            stalled |= (t >= start) & (t < start + duration)
    return stalled.sum() * GRID_S


def test_the_time_stalled_in_a_window_matches_a_brute_force_timeline():
    rng = np.random.default_rng(7)
    for _ in range(300):
        stalls_per_cpu = [[(float(rng.uniform(0.0, 1.0)), float(rng.uniform(0.001, 0.08)))
                           for _ in range(int(rng.integers(0, 8)))] for _ in range(int(rng.integers(1, 4)))]
        merged = probe.merged_stalls(stalls_per_cpu)
        assert all(a < b <= c for (a, b), (c, _) in zip(merged, merged[1:]))  # in order, disjoint
        t_from = float(rng.uniform(-0.1, 1.0))
        t_to = t_from + float(rng.uniform(0.0, 0.4))
        assert probe.stalled_within_s(merged, t_from, t_to) == pytest.approx(
            _brute_force_stalled_s(stalls_per_cpu, t_from, t_to), abs=4 * GRID_S)


def test_a_gap_is_the_machines_only_if_it_stalled_as_long():
    period = 0.02
    stalls = [[(10.021, 0.028)], [(10.020, 0.008), (10.029, 0.009)]]  # joined: 10.020-10.049, 29 ms
    gaps = [(10.052, 0.052),   # 52 ms, 29 stalled: 23 ms, within a period and the slack
            (20.060, 0.060),   # nothing stalled then: the executor's own
            (10.060, 0.060)]   # 60 ms, 29 stalled: 31 ms is ours
    verdicts = probe.explain_gaps(gaps, stalls, period)
    assert [v["explained"] for v in verdicts] == [True, False, False]
    assert verdicts[0]["stall_s"] == pytest.approx(0.029)
    assert verdicts[1]["stall_s"] == 0.0
    # One CPU's stall alone (the other CPU's data left out) does not explain the first.
    assert not probe.explain_gaps(gaps[:1], stalls[1:], period)[0]["explained"]


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="the probe pins itself to a CPU (Linux only)")
def test_a_probe_process_sees_a_stop_of_known_length():
    stop_s = 0.15
    with probe.SchedulingProbes("off") as probes:
        time.sleep(1.5)  # started and sleeping (it imports the package first)
        cpu, _, child = probes._children[0]
        t_stop = time.monotonic()
        os.kill(child.pid, signal.SIGSTOP)
        time.sleep(stop_s)
        os.kill(child.pid, signal.SIGCONT)
        time.sleep(0.2)
    result = probes.result
    assert result.priorities[0] == "normal (off)"
    seen = [(start, duration) for start, duration in result.stalls[0]
            if t_stop - 0.01 <= start <= t_stop + stop_s and duration >= stop_s - 0.005]
    assert seen, (t_stop, result.stalls[0][-5:])
    assert result.worst_s[0] >= stop_s - 0.005
