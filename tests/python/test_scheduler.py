"""The scheduler on a simulated clock: whole flights in milliseconds, with hypothesis-drawn
latency traces and failures, checked for the paper's timestamp order and outcome bookkeeping."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from diffwam_exec import CameraExtrinsic, Pose, Proposal, lift_proposal
from diffwam_exec.core import Reference
from diffwam_exec.latency import STAGES, LatencyModel
from diffwam_exec.scheduler import (
    ACCEPTED,
    MISSED_HANDOFF,
    SUPERSEDED,
    UNFINISHED,
    Activated,
    FallbackEntered,
    Launch,
    Scheduler,
    SchedulerConfig,
)
from diffwam_exec.state_estimation import StateEstimate
from diffwam_exec.trajectory import TrackingModel

SPEED = 3.0
TICK = 0.02
FRAME = 0.1


def straight(t0: float, t1: float, p0, speed=SPEED) -> Reference:
    t = np.linspace(t0, t1, max(4, int((t1 - t0) * 4) + 1))
    return Reference.cubic_spline(t, np.column_stack([p0[0] + speed * (t - t0), p0[1] + 0 * t, p0[2] + 0 * t]), 0 * t)


def forward_proposal(speed=SPEED) -> Proposal:
    poses = np.repeat(np.eye(4)[None], 39, axis=0)
    poses[:, 2, 3] = speed * np.linspace(0.0, 5.0, 39)  # straight ahead along the optical axis
    return Proposal(poses)


class SimulatedFlight:
    """A vehicle that flies its committed plan exactly; a source whose results arrive after the
    latencies of a trace."""

    def __init__(self, latencies, failures=(), horizon_s=6.0):
        self.plans = [(0.0, straight(0.0, horizon_s, [0.0, 0.0, -10.0]))]  # (activation time, plan)
        self.latencies = list(latencies)
        self.failures = set(failures)
        self.latency = LatencyModel()
        self.scheduler = Scheduler(self.plans[0][1], self.latency, TrackingModel.second_order(), self.lift,
                                   self.estimate, SchedulerConfig(tick_period_s=TICK))
        self.now = 0.0
        self.arrivals: list[tuple[float, int, bool]] = []  # (time, request, failed)
        self.events = []

    def plan_at(self, t: float) -> Reference:
        return [plan for start, plan in self.plans if start <= t][-1]

    def lift(self, proposal, t_capture_s):
        sample = self.plan_at(t_capture_s).evaluate(t_capture_s)
        c, s = math.cos(sample[12]), math.sin(sample[12])
        T_w_b = np.eye(4)
        T_w_b[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T_w_b[:3, 3] = sample[:3]
        return lift_proposal(proposal, CameraExtrinsic(), Pose(T_w_b), t_capture_s)

    def estimate(self):
        t = max(0.0, self.now - 0.01)
        return StateEstimate(t, self.plan_at(t).evaluate(t)[:9], np.eye(9) * 1e-4)

    def run(self, duration_s: float):
        n_launched = 0
        for step in range(int(duration_s / TICK)):
            self.now = step * TICK
            for arrival in [a for a in self.arrivals if a[0] <= self.now + 1e-12]:
                self.arrivals.remove(arrival)
                _, request_id, failed = arrival
                timings = dict.fromkeys(STAGES, 0.0)
                timings["backbone"] = self.latencies[request_id % len(self.latencies)]
                self.scheduler.on_result(self.now, request_id, None if failed else forward_proposal(), timings,
                                         "source crashed" if failed else "")
            if step % round(FRAME / TICK) == 0:
                for action in self.scheduler.on_frame(self.now, max(0.0, self.now - 0.01)):
                    assert isinstance(action, Launch)
                    latency = self.latencies[action.request_id % len(self.latencies)]
                    self.arrivals.append((self.now + latency, action.request_id, action.request_id in self.failures))
                    n_launched += 1
            for action in self.scheduler.on_tick(self.now):
                self.events.append(action)
                if isinstance(action, (Activated, FallbackEntered)):
                    self.plans.append((self.now, action.reference))
            committed = self.scheduler.committed
            assert committed.start_s - 1e-9 <= self.now <= committed.expiry_s, "the vehicle is without a valid reference"
        self.scheduler.finish(self.now)
        return n_launched


def test_steady_flight_hands_off_without_ever_entering_the_fallback():
    flight = SimulatedFlight([1.08])
    launched = flight.run(30.0)
    records = flight.scheduler.records
    assert launched == len(records) > 10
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
            assert r.t_handoff_s <= r.t_expiry_s
        else:
            assert r.request_id not in activated and r.t_activated_s is None  # superseded never activate
    # No activation used a plan other than the one committed when it was launched.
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
