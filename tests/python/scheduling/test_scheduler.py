"""The scheduler on a simulated clock: whole flights in milliseconds, with hypothesis-drawn
latency traces and failures, checked for the paper's timestamp order and outcome bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diffwam_exec.scheduling.requests import (
    ACCEPTED,
    MISSED_HANDOFF,
    SUPERSEDED,
    UNFINISHED,
    Activated,
    FallbackEntered,
)
from diffwam_exec.sim.scheduler_flight import SimulatedFlight, forward_proposal

TICK = 0.02


def test_steady_flight_hands_off_without_ever_entering_the_fallback():
    flight = SimulatedFlight([1.08])
    flight.run(30.0)
    records = flight.scheduler.records
    assert len(records) > 10
    accepted = [r for r in records if r.outcome == ACCEPTED]
    assert len(accepted) >= len(records) - 1  # the last may be cut off by the end of the flight
    assert not flight.scheduler.fallback_intervals
    for r in accepted:
        assert r.t_capture_s <= r.t_launch_s <= r.t_ready_s <= r.t_handoff_s <= r.t_activated_s
        assert r.t_handoff_s <= r.t_expiry_s - r.reserve_s
        assert r.t_activated_s - r.t_handoff_s < TICK + 1e-9  # activated at the first tick after t_h
        assert r.uncovered_s == 0.0


def test_latency_beyond_the_horizon_leads_to_the_fallback_before_e_minus_R():
    flight = SimulatedFlight([9.0])  # far beyond the 6 s plan
    flight.run(12.0)
    entered = [e for e in flight.events if isinstance(e, FallbackEntered)]
    assert entered and entered[0].t_s <= 6.0 - flight.scheduler.reserve_for(flight.plans[0][1]) + 1e-9
    assert all(r.outcome in (UNFINISHED, MISSED_HANDOFF, SUPERSEDED) for r in flight.scheduler.records)


def test_a_crashing_source_leaves_every_request_with_one_outcome():
    flight = SimulatedFlight([1.0], failures={0, 2, 3})
    flight.run(15.0)
    outcomes = [r.outcome for r in flight.scheduler.records]
    assert outcomes[0] == UNFINISHED and flight.scheduler.records[0].reason == "source crashed"
    assert ACCEPTED in outcomes and None not in outcomes


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.2, 8.0), min_size=1, max_size=8), st.sets(st.integers(0, 20), max_size=5))
def test_invariants_hold_for_random_latency_traces_and_failures(latencies, failures):
    flight = SimulatedFlight(latencies, failures)
    flight.run(20.0)  # asserts at every tick that a valid reference is committed
    records = flight.scheduler.records
    assert all(r.outcome is not None for r in records)  # exactly one outcome each (closing twice asserts)
    plan_ids = [e.plan_id for e in flight.events if isinstance(e, (Activated, FallbackEntered))]
    assert plan_ids == sorted(plan_ids) and len(set(plan_ids)) == len(plan_ids)
    activated = {e.request_id for e in flight.events if isinstance(e, Activated)}
    for r in records:
        if r.outcome == ACCEPTED:
            assert r.request_id in activated
            assert r.t_capture_s <= r.t_launch_s <= r.t_ready_s <= r.t_handoff_s <= r.t_activated_s
            if r.planned_against_plan_id == r.launched_on_plan_id:  # else planned against a later plan (a fallback)
                assert r.t_handoff_s <= r.t_expiry_s - r.reserve_s
        else:
            assert r.request_id not in activated and r.t_activated_s is None  # superseded never activate
    # No activation used a plan other than the one committed when its result arrived.
    for event in flight.events:
        if isinstance(event, Activated):
            record = records[event.request_id]
            assert event.plan_id == record.planned_against_plan_id + 1


def test_an_early_result_waits_for_t_h_and_a_late_one_is_rescheduled():
    early = SimulatedFlight([0.4])  # the model expects ~1.1 s, so t_h lies well after r_n
    early.run(8.0)
    first = early.scheduler.records[0]
    assert first.outcome == ACCEPTED and first.t_ready_s < first.t_handoff_s <= first.t_activated_s
    assert not first.rescheduled
    assert first.t_handoff_s - first.t_launch_s >= first.L_hat_s + first.margin_s - 1e-12

    late = SimulatedFlight([1.6])  # later than the t_h chosen at launch, still well before e - R
    late.run(8.0)
    first = late.scheduler.records[0]
    assert first.outcome == ACCEPTED and first.rescheduled
    assert first.t_handoff_s >= first.t_ready_s and first.t_activated_s >= first.t_handoff_s
    # The latency model learns from the reported timings: later requests expect the slower source.
    assert late.scheduler.records[-1].L_hat_s > first.L_hat_s or len(late.latency) < late.latency.min_samples


def test_a_hanging_source_times_out_and_the_flight_goes_on():
    from diffwam_exec.scheduling.scheduler import SchedulerConfig

    flight = SimulatedFlight([1.0], hang={0}, config=SchedulerConfig(tick_period_s=TICK, request_timeout_s=2.0))
    flight.run(15.0)
    first = flight.scheduler.records[0]
    assert first.outcome == UNFINISHED and first.reason == "timeout" and first.t_ready_s is None
    assert any(r.outcome == ACCEPTED for r in flight.scheduler.records[1:])


def test_a_stage_change_mid_request_supersedes_its_result():
    flight = SimulatedFlight([1.0])
    original_run_frame = flight.scheduler.on_frame

    def frame_then_change_stage(now_s, t_capture_s):
        launches = original_run_frame(now_s, t_capture_s)
        if launches and launches[0].request_id == 2:
            flight.scheduler.on_stage_change(now_s + 0.5, stage_index=1)  # while request 2 is in flight
        return launches

    flight.scheduler.on_frame = frame_then_change_stage
    flight.run(10.0)
    second = flight.scheduler.records[2]
    assert second.outcome == SUPERSEDED and "stage" in second.reason
    assert any(r.outcome == ACCEPTED and r.stage_index == 1 for r in flight.scheduler.records[3:])


def test_the_end_of_a_completed_mission_is_held_and_is_no_fallback():
    """The last stage completes while request 2 is in flight (CI, issue 21: the result came a
    moment after the land stage completed): its result is superseded, nothing more is launched,
    and the last plan's end is braked to and held as the plan "end_hold", extended for as long as
    the flight goes on. No fallback (the waiting fraction counts none): nothing more was wanted."""
    from diffwam_exec.record.recorder import FALLBACK, PLAN, MemoryRecorder
    from diffwam_exec.scheduling.requests import HeldAtEnd
    from diffwam_exec.scheduling.scheduler import SchedulerConfig

    flight = SimulatedFlight([1.0], config=SchedulerConfig(tick_period_s=TICK, hold_s=3.0))
    flight.scheduler.recorder = recorder = MemoryRecorder()
    original_on_frame = flight.scheduler.on_frame

    def frame_then_complete(now_s, t_capture_s):
        launches = original_on_frame(now_s, t_capture_s)
        if launches and launches[0].request_id == 2:
            flight.scheduler.on_stage_change(now_s + 0.5, stage_index=1, mission_complete=True)
        return launches

    flight.scheduler.on_frame = frame_then_complete
    flight.run(25.0)  # asserts a committed reference at every tick
    records = flight.scheduler.records
    assert len(records) == 3 and records[2].outcome == SUPERSEDED and "stage 1" in records[2].reason
    holds = [e for e in flight.events if isinstance(e, HeldAtEnd)]
    assert len(holds) >= 2  # the hold, then extended before it ran out
    last_plan = [p for t, p in flight.plans if t < holds[0].t_s][-1]
    # Braked from the last plan where it was at e - R, to rest within the limits, then held.
    end = holds[0].reference.evaluate(holds[0].reference.expiry_s)
    assert np.allclose(end[3:9], 0.0, atol=1e-6)
    assert holds[0].t_s <= last_plan.expiry_s - flight.scheduler.reserve_for(last_plan) + TICK
    assert np.allclose(holds[1].reference.evaluate(holds[1].t_s)[:3], end[:3], atol=1e-6)
    assert not flight.scheduler.fallback_intervals and not recorder.on(FALLBACK)
    assert [m["why"] for _, m in recorder.on(PLAN)].count("end_hold") == len(holds)
    assert flight.waiting_fraction() == 0.0


def test_a_vehicle_that_drifts_off_after_planning_is_rejected_at_activation():
    from diffwam_exec.scheduling.requests import REJECTED, STATE_MISMATCH

    # 0.4 s latency: planned at ~0.4 s for t_h ~1.1 s; from 0.8 s the estimate is 5 m off.
    drift = lambda t: np.array([5.0, 0, 0, 0, 0, 0, 0, 0, 0]) if 0.8 <= t < 1.5 else np.zeros(9)  # noqa: E731
    flight = SimulatedFlight([0.4], estimate_error=drift)
    flight.run(3.0)
    first = flight.scheduler.records[0]
    assert first.outcome == REJECTED and first.reason.startswith(STATE_MISMATCH), (first.outcome, first.reason)


def test_flight_summary_counts_every_request_and_measures_waiting():
    from diffwam_exec.scheduling.scheduler import SchedulerConfig

    # Never in time: the vehicle brakes and holds while it waits for each 9 s result.
    flight = SimulatedFlight([9.0], config=SchedulerConfig(tick_period_s=TICK, request_timeout_s=30.0))
    flight.run(20.0)
    summary = flight.scheduler.summary(0.0, flight.now_s)
    assert sum(summary["outcomes"].values()) == summary["requests"] == len(flight.scheduler.records)
    start = flight.scheduler.fallback_intervals[0][0]
    assert summary["waiting_fraction"] > (flight.now_s - start - 9.0) / flight.now_s > 0.0
    ready = [r.preparation_s for r in flight.scheduler.records if r.preparation_s is not None]
    assert summary["preparation_p50_s"] == np.percentile(ready, 50)


def test_a_proposal_that_cannot_be_lifted_is_rejected_and_the_flight_goes_on():
    from diffwam_exec.errors import OutOfRangeError
    from diffwam_exec.scheduling.requests import PLANNING_ERROR, REJECTED

    flight = SimulatedFlight([1.0])
    lift = flight.lift
    calls = []

    def lift_failing_first(proposal, t_capture_s):
        calls.append(t_capture_s)
        if len(calls) == 1:
            raise OutOfRangeError("capture time outside the pose history")
        return lift(proposal, t_capture_s)

    flight.lift = lift_failing_first
    flight.run(8.0)
    first = flight.scheduler.records[0]
    assert first.outcome == REJECTED and first.reason.startswith(PLANNING_ERROR)
    assert "OutOfRangeError" in first.reason
    assert ACCEPTED in [r.outcome for r in flight.scheduler.records[1:]]


# -- planning off the control thread (begin_result, the job's run(), finish_result) ------------------

def _launched(flight: SimulatedFlight, now_s: float = 0.0) -> int:
    """A request launched at ``now_s`` on ``flight``'s scheduler (nothing flown yet)."""
    launches = flight.scheduler.on_frame(now_s, now_s)
    assert launches
    return launches[0].request_id


def _result(flight: SimulatedFlight, request_id: int) -> tuple:
    """What a shell hands the scheduler with a result: the proposal lifted at the request's
    capture pose, and the latest estimate."""
    record = flight.scheduler.records[request_id]
    return flight.lift(forward_proposal(3.0), record.t_capture_s), flight.estimate()


def _timings(latency_s: float) -> dict:
    from diffwam_exec.scheduling.latency import BACKBONE, STAGES

    return {**dict.fromkeys(STAGES, 0.0), BACKBONE: latency_s}


def test_a_result_planned_in_three_steps_activates_exactly_like_one_planned_at_once():
    at_once, split = SimulatedFlight([1.0]), SimulatedFlight([1.0])
    for flight in (at_once, split):
        request_id = _launched(flight)
        record = flight.scheduler.records[request_id]
        if flight is at_once:
            flight.scheduler.on_result(1.0, request_id, *_result(flight, request_id), _timings(1.0))
        else:
            job = flight.scheduler.begin_result(1.0, request_id, *_result(flight, request_id), _timings(1.0))
            assert job is not None and job.record is record and record.outcome is None
            flight.scheduler.finish_result(1.0, job, job.run())
        (activated,) = [a for a in flight.scheduler.on_tick(record.t_handoff_s, flight.estimate()) if isinstance(a, Activated)]
        assert record.outcome == ACCEPTED
    a, b = at_once.scheduler.committed, split.scheduler.committed
    t = np.linspace(a.start_s, a.expiry_s, 50)
    assert b.start_s == a.start_s and b.expiry_s == a.expiry_s
    np.testing.assert_array_equal(b.evaluate_many(t), a.evaluate_many(t))


def test_nothing_is_launched_while_a_result_is_being_planned():
    flight = SimulatedFlight([1.0])
    request_id = _launched(flight)
    job = flight.scheduler.begin_result(1.0, request_id, *_result(flight, request_id), _timings(1.0))
    assert flight.scheduler.on_frame(1.01, 1.0) == []  # one in flight: the one being planned
    flight.scheduler.finish_result(1.02, job, job.run())
    record = flight.scheduler.records[request_id]
    flight.scheduler.on_tick(record.t_handoff_s, flight.estimate())
    assert record.outcome == ACCEPTED and flight.scheduler.on_frame(record.t_handoff_s, record.t_handoff_s)


def test_a_result_to_plan_without_an_estimate_is_refused_and_leaves_the_request_open():
    from diffwam_exec.errors import InvalidArgumentError

    flight = SimulatedFlight([1.0])
    request_id = _launched(flight)
    lifted, estimate = _result(flight, request_id)
    with pytest.raises(InvalidArgumentError, match="StateEstimate"):
        flight.scheduler.begin_result(1.0, request_id, lifted, None, _timings(1.0))
    record = flight.scheduler.records[request_id]
    assert record.t_ready_s is None and record.outcome is None  # still open, as before the call
    job = flight.scheduler.begin_result(1.0, request_id, lifted, estimate, _timings(1.0))
    assert job is not None and job.record is record


def test_a_fallback_entered_while_planning_supersedes_the_result():
    flight = SimulatedFlight([1.0])
    request_id = _launched(flight)
    job = flight.scheduler.begin_result(1.0, request_id, *_result(flight, request_id), _timings(1.0))
    entered = flight.scheduler.enter_fallback(1.01, "telemetry lost")
    assert entered is not None
    flight.scheduler.finish_result(1.03, job, job.run(), planning_s=0.03)
    record = flight.scheduler.records[request_id]
    assert record.outcome == SUPERSEDED and record.reason == f"plan {entered.plan_id} committed while planning"
    assert record.planning_s == pytest.approx(0.03)  # recorded whatever the outcome: the planner stage
    assert not [a for a in flight.scheduler.on_tick(record.t_handoff_s, flight.estimate()) if isinstance(a, Activated)]
    assert flight.scheduler.committed_plan_id == entered.plan_id


def test_a_stage_change_while_planning_supersedes_the_result():
    flight = SimulatedFlight([1.0])
    request_id = _launched(flight)
    job = flight.scheduler.begin_result(1.0, request_id, *_result(flight, request_id), _timings(1.0))
    flight.scheduler.on_stage_change(1.01, stage_index=1)
    flight.scheduler.finish_result(1.02, job, job.run())
    record = flight.scheduler.records[request_id]
    assert record.outcome == SUPERSEDED and record.reason == "mission stage 1 active while planning"


def test_a_plan_done_within_the_replan_margin_after_t_h_activates_and_a_later_one_is_planned_again():
    from diffwam_exec.scheduling.requests import MISSED_HANDOFF
    from diffwam_exec.scheduling.scheduler import SchedulerConfig

    margin = SchedulerConfig().replan_margin_s
    on_time, late, late_twice = SimulatedFlight([1.0]), SimulatedFlight([1.0]), SimulatedFlight([1.0])
    jobs = {}
    for flight in (on_time, late, late_twice):
        request_id = _launched(flight)
        record = flight.scheduler.records[request_id]
        t_h = record.t_handoff_s
        job = flight.scheduler.begin_result(1.0, request_id, *_result(flight, request_id), _timings(1.0))
        over_s = margin - 0.5 * TICK if flight is on_time else margin + 0.5 * TICK
        jobs[id(flight)] = (t_h, flight.scheduler.finish_result(t_h + over_s, job, job.run(), planning_s=t_h + over_s - 1.0))
    # Done within the margin: pending, activated at the next tick (the state rechecked there).
    t_h, again = jobs[id(on_time)]
    assert again is None
    on_time.scheduler.on_tick(t_h + margin - 0.5 * TICK, on_time.estimate())
    assert on_time.scheduler.records[0].outcome == ACCEPTED
    assert on_time.scheduler.records[0].t_activated_s == t_h + margin - 0.5 * TICK
    # Later: planned again for when that planning is expected to be done (the longest measured).
    for flight in (late, late_twice):
        t_h, again = jobs[id(flight)]
        record = flight.scheduler.records[0]
        planning_s = t_h + margin + 0.5 * TICK - 1.0
        assert again is not None and again.record is record and again.replans == 1 and record.outcome is None
        assert flight.scheduler.expected_planning_s() == planning_s
        assert record.rescheduled and record.t_handoff_s == t_h + margin + 0.5 * TICK + planning_s + margin
        assert again.t_handoff_s == record.t_handoff_s and flight.scheduler.on_frame(t_h + 0.1, t_h + 0.1) == []
    new_t_h = late.scheduler.records[0].t_handoff_s
    assert late.scheduler.finish_result(new_t_h - TICK, jobs[id(late)][1], jobs[id(late)][1].run(), 0.01) is None
    late.scheduler.on_tick(new_t_h, late.estimate())
    assert late.scheduler.records[0].outcome == ACCEPTED and late.scheduler.records[0].t_activated_s == new_t_h
    # Late again: it missed its handoff (planned again once at most).
    record, again = late_twice.scheduler.records[0], jobs[id(late_twice)][1]
    done_s = record.t_handoff_s + margin + TICK
    assert late_twice.scheduler.finish_result(done_s, again, again.run(), 0.2) is None
    assert record.outcome == MISSED_HANDOFF
    assert record.reason == f"planned by {done_s:.3f} s, after t_h {record.t_handoff_s:.3f} s"
    assert late_twice.scheduler.committed_plan_id == 0  # nothing activated


def test_the_flight_ending_while_planning_records_the_result_unfinished_and_ignores_the_late_plan():
    flight = SimulatedFlight([1.0])
    request_id = _launched(flight)
    job = flight.scheduler.begin_result(1.0, request_id, *_result(flight, request_id), _timings(1.0))
    flight.scheduler.finish(1.01)
    record = flight.scheduler.records[request_id]
    assert record.outcome == UNFINISHED and record.reason == "flight ended while planning"
    flight.scheduler.finish_result(1.02, job, job.run())  # closing twice would assert
    assert record.outcome == UNFINISHED and flight.scheduler._pending is None


def test_a_plan_that_raises_is_a_rejection_and_a_defect_is_raised():
    from diffwam_exec.errors import InvalidArgumentError
    import dataclasses

    from diffwam_exec.scheduling.requests import PLANNING_ERROR, REJECTED

    def bad_proposal(*_args, **_kwargs):
        raise InvalidArgumentError("poses are not rotations")

    def defect(*_args, **_kwargs):
        raise KeyError("bug")

    flight = SimulatedFlight([1.0])
    request_id = _launched(flight)
    job = flight.scheduler.begin_result(1.0, request_id, *_result(flight, request_id), _timings(1.0))
    failing = dataclasses.replace(job, planner=bad_proposal)
    outcome = failing.run()
    assert isinstance(outcome, InvalidArgumentError)
    flight.scheduler.finish_result(1.01, failing, outcome)  # not the job begun: ignored
    assert job.record.outcome is None
    flight.scheduler.finish_result(1.01, job, outcome)
    assert job.record.outcome == REJECTED and job.record.reason.startswith(f"{PLANNING_ERROR}: InvalidArgumentError")
    try:
        dataclasses.replace(job, planner=defect, stage_timings_s=None).run()
    except KeyError:
        pass
    else:
        raise AssertionError("a defect in the planner must not pass as a rejection")


def test_the_planning_time_is_learned_as_the_planner_stage():
    from diffwam_exec.scheduling.latency import LatencyModel

    planned_at_once, planned_slowly = LatencyModel(min_samples=3), LatencyModel(min_samples=3)
    SimulatedFlight([1.0], latency=planned_at_once).run(12.0)
    SimulatedFlight([1.0], latency=planned_slowly, planning_s=0.06).run(12.0)
    assert len(planned_at_once) >= 5 and len(planned_slowly) >= 5
    L_fast, L_slow = planned_at_once.estimate().L_hat_s, planned_slowly.estimate().L_hat_s
    assert abs((L_slow - L_fast) - 0.06) < 1e-9, (L_fast, L_slow)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.2, 8.0), min_size=1, max_size=8), st.sets(st.integers(0, 20), max_size=5),
       st.integers(1, 6))
def test_invariants_hold_when_every_result_is_planned_over_several_ticks(latencies, failures, planning_ticks):
    planning_s = planning_ticks * TICK
    flight = SimulatedFlight(latencies, failures, planning_s=planning_s)
    flight.run(20.0)  # asserts at every tick that a valid reference is committed
    records = flight.scheduler.records
    assert all(r.outcome is not None for r in records)
    activated = {e.request_id: e for e in flight.events if isinstance(e, Activated)}
    for r in records:
        if r.outcome == ACCEPTED:
            margin = flight.scheduler.config.replan_margin_s
            assert r.t_ready_s + planning_s - 1e-9 <= r.t_activated_s <= r.t_handoff_s + margin + TICK + 1e-9
            assert activated[r.request_id].plan_id == r.planned_against_plan_id + 1
        else:
            assert r.request_id not in activated
    # One request at a time: none launched while the one before is open, planned or pending,
    # except in a fallback entered since the one before was launched (it no longer counts).
    fallback_plans = {e.plan_id for e in flight.events if isinstance(e, FallbackEntered)}
    for before, after in zip(records, records[1:]):
        if after.launched_on_plan_id in fallback_plans and after.launched_on_plan_id > before.launched_on_plan_id:
            continue
        if before.outcome == ACCEPTED:
            assert after.t_launch_s >= before.t_activated_s
        elif before.t_ready_s is not None and before.outcome != UNFINISHED:
            assert after.t_launch_s >= before.t_ready_s
