"""Several requests in flight (issue 16): capture order, one outcome each, the fallback on the
last tick before e - R, FastDreamer never waiting more than stop-and-wait, the server's slots,
and the invariants over random traces for k <= 4, on the simulated clock."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.planning.handoff_config import HandoffConfig
from diffwam_exec.record.recorder import REQUEST, MemoryRecorder
from diffwam_exec.scheduling.latency import BACKBONE, STAGES
from diffwam_exec.scheduling.requests import (ACCEPTED, MISSED_HANDOFF, SUPERSEDED, TERMINAL_TAIL, Activated,
                                              FallbackEntered)
from diffwam_exec.scheduling.scheduler import Scheduler, SchedulerConfig
from diffwam_exec.sim.latency_traces import lognormal
from diffwam_exec.sim.scheduler_flight import SimulatedFlight, forward_proposal

TICK = 0.02


def _timings(latency_s: float) -> dict:
    timings = dict.fromkeys(STAGES, 0.0)
    timings[BACKBONE] = latency_s
    return timings


@pytest.mark.parametrize("bad", [0, 9, -1, 1.5, True, "two", None])
def test_max_in_flight_is_checked(bad):
    with pytest.raises(InvalidArgumentError, match="max_in_flight"):
        SchedulerConfig(max_in_flight=bad)
    assert SchedulerConfig(max_in_flight="auto").max_in_flight == "auto"


def test_two_results_in_flight_each_end_in_one_recorded_outcome():
    """The issue's input: two requests in flight, both results in before either t_h. Before,
    request 1's plan overwrote request 0's pending one, and request 0 had no outcome."""
    recorder = MemoryRecorder()
    flight = SimulatedFlight([1.0], config=SchedulerConfig(max_in_flight=2, tick_period_s=TICK))
    scheduler = Scheduler(flight.scheduler.committed, flight.latency, flight.scheduler.model,
                          SchedulerConfig(max_in_flight=2, tick_period_s=TICK), recorder=recorder)
    flight.scheduler = scheduler
    assert [launch.request_id for launch in scheduler.on_frame(0.0, 0.0)] == [0]
    assert scheduler.on_frame(0.1, 0.1) == []  # L̂ / k = 0.54 s after the last launch
    assert [launch.request_id for launch in scheduler.on_frame(0.6, 0.6)] == [1]
    for now, request_id in ((0.9, 0), (0.95, 1)):
        flight.now_s = now
        lifted = flight.lift(forward_proposal(3.0), scheduler.records[request_id].t_capture_s)
        scheduler.on_result(now, request_id, lifted, flight.estimate(), _timings(now))
    for step in range(int(3.0 / TICK)):
        flight.now_s = 1.0 + step * TICK
        scheduler.on_tick(flight.now_s, flight.estimate())
    scheduler.finish(flight.now_s)
    first, second = scheduler.records
    assert first.outcome == SUPERSEDED and first.superseded_by_capture_s == 0.6  # the later capture's plan won
    assert second.outcome == ACCEPTED
    recorded = sorted(message["request_id"] for _, message in recorder.on(REQUEST))
    assert recorded == [0, 1]


def test_a_plan_still_pending_at_the_last_tick_before_e_minus_r_leaves_the_fallback_to_start_there():
    """The issue's second input: a late result rescheduled between the last tick before e - R
    and e - R. Its t_h is now refused (missed_handoff: no tick before e - R to activate on), and
    the fallback starts on the last tick, never after e - R."""
    probe = SimulatedFlight([1.0], config=SchedulerConfig(tick_period_s=TICK, request_timeout_s=60.0))
    deadline = probe.scheduler.fallback_deadline_s()
    margin = SchedulerConfig().replan_margin_s
    ready_s = np.floor((deadline - margin) / TICK) * TICK  # a tick, whose t_h = ready + margin falls in (d - tick, d]
    assert deadline - TICK < ready_s + margin <= deadline
    flight = SimulatedFlight([ready_s], config=SchedulerConfig(tick_period_s=TICK, request_timeout_s=60.0))
    flight.run(6.0)
    entered = [e for e in flight.events if isinstance(e, FallbackEntered)]
    assert entered and deadline - TICK < entered[0].t_s <= deadline
    record = flight.scheduler.records[0]
    assert record.outcome == MISSED_HANDOFF
    assert "planned by" in record.reason and f"{deadline - TICK:.3f}" in record.reason  # what is late, said


@pytest.mark.parametrize("p50_s, p95_s", [(0.835, 0.912), (1.080, 1.101), (3.182, 3.242), (3.605, 3.820),
                                          (3.796, 3.851), (11.199, 11.273)])
def test_fastdreamer_never_waits_more_than_stop_and_wait(p50_s, p95_s):
    """Before, a request launched against the flying plan stayed open when the fallback took
    over, ended superseded, and blocked the next launch: 78.1 % against 71.9 % at 11.2 s. The
    trace is indexed by request, so FastDreamer's extra requests move which latency each later
    one draws: the two may differ by that much (0.5 % of the flight), never by a blocked launch."""
    latencies = lognormal(p50_s, p95_s, 200, seed=int(p50_s * 1000))
    waiting = {}
    for policy in ("fastdreamer", "stop_and_wait"):
        flight = SimulatedFlight(latencies, config=SchedulerConfig(policy=policy, request_timeout_s=60.0))
        flight.run(90.0)
        waiting[policy] = flight.waiting_fraction()
    assert waiting["fastdreamer"] <= waiting["stop_and_wait"] + 0.005, waiting


def test_requests_sharing_one_slot_progress_at_half_speed():
    """Processor sharing: alone a request takes its latency; two on one slot each run at half
    speed while both are open."""
    never = set(range(2, 100))  # only the first two are served
    flight = SimulatedFlight([1.0], config=SchedulerConfig(max_in_flight=2, tick_period_s=TICK), slots=1, hang=never)
    flight.run(2.4)
    first, second = flight.scheduler.records[:2]
    assert (first.t_launch_s, second.t_launch_s) == (0.0, pytest.approx(0.6))
    # 0.6 s alone, then 0.4 s of work at half speed: done at 1.4 s; the second did 0.4 s of work
    # by then, and 0.6 s alone after: done at 2.0 s.
    assert first.t_ready_s == pytest.approx(1.4, abs=TICK + 1e-9)
    assert second.t_ready_s == pytest.approx(2.0, abs=TICK + 1e-9)
    alone = SimulatedFlight([1.0], config=SchedulerConfig(max_in_flight=2, tick_period_s=TICK), hang=never)
    alone.run(2.4)
    assert alone.scheduler.records[1].t_ready_s == pytest.approx(1.6, abs=TICK + 1e-9)


def test_auto_picks_k_from_the_latency_and_the_horizon():
    from diffwam_exec.scheduling.launching import requests_in_flight

    assert requests_in_flight("auto", 1.08, 0.03, 0.0, 5.0, TICK) == 1
    assert requests_in_flight("auto", 3.182, 0.06, 0.0, 5.0, TICK) == 3   # 3.18 / (0.75 (5 - 3.26))
    assert requests_in_flight("auto", 3.796, 0.06, 0.0, 5.0, TICK) == 4
    assert requests_in_flight("auto", 11.2, 0.06, 0.0, 5.0, TICK) == 1    # expired before it arrives
    assert requests_in_flight(3, 11.2, 0.06, 0.0, 5.0, TICK) == 3


def test_a_plan_ends_in_its_terminal_tail_and_its_deadline_is_the_tail_start():
    flight = SimulatedFlight([1.08], config=SchedulerConfig(tick_period_s=TICK, handoff=HandoffConfig(terminal_tail=True)))
    flight.run(10.0)
    accepted = [r for r in flight.scheduler.records if r.outcome == ACCEPTED]
    assert accepted and all(r.reserve_rule == TERMINAL_TAIL and r.reserve_s == 0.0 for r in accepted[1:])
    committed = flight.scheduler.committed
    end = committed.evaluate(committed.expiry_s)
    np.testing.assert_allclose(end[3:9], 0.0, atol=1e-9)  # every plan ends at rest
    assert flight.scheduler.fallback_deadline_s() < committed.expiry_s


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(0.2, 8.0), min_size=1, max_size=8), st.sets(st.integers(0, 30), max_size=5),
       st.sampled_from([1, 2, 3, 4, "auto"]), st.integers(0, 4), st.sampled_from([None, 1, 2]),
       st.booleans())
def test_invariants_hold_for_k_up_to_four(latencies, failures, k, planning_ticks, slots, tail):
    config = SchedulerConfig(max_in_flight=k, tick_period_s=TICK, request_timeout_s=10.0,
                             handoff=HandoffConfig(terminal_tail=tail))
    flight = SimulatedFlight(latencies, failures, config=config, planning_s=planning_ticks * TICK, slots=slots)
    deadlines = []
    on_tick = flight.scheduler.on_tick

    def watched(now_s, estimate):
        deadlines.append((now_s, flight.scheduler.fallback_deadline_s()))
        return on_tick(now_s, estimate)

    flight.scheduler.on_tick = watched
    flight.run(25.0)  # asserts at every tick that a valid reference is committed
    records = flight.scheduler.records
    assert all(r.outcome is not None for r in records)  # one outcome each (closing twice asserts)
    assert all(r.in_flight_at_launch <= (4 if k == "auto" else k) for r in records)
    activations = [e for e in flight.events if isinstance(e, Activated)]
    for event in activations:
        record = records[event.request_id]
        assert record.outcome == ACCEPTED
        assert record.t_capture_s <= record.t_launch_s <= record.t_ready_s <= record.t_handoff_s <= record.t_activated_s
    captures = [records[e.request_id].t_capture_s for e in activations]
    assert captures == sorted(captures) and len(set(captures)) == len(captures)  # capture order, strictly
    activated = {e.request_id for e in activations}
    assert all(r.request_id not in activated for r in records if r.outcome == SUPERSEDED)
    ticks = dict(deadlines)
    for event in flight.events:
        if isinstance(event, FallbackEntered) and event.reason == "no valid update by e - R":
            assert event.t_s <= ticks[event.t_s] + 1e-9  # never after its deadline
