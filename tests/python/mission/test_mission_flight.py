"""A whole multi-stage mission through the executor core: mission manager, rule-based rewriter,
scripted source (with model-like errors, at DiffWAM-Flash latency), scheduler, handoff planner
and fallback, on a simulated clock (diffwam_exec.sim.mission_flight)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diffwam_exec.errors import NotRotationError, OutOfRangeError
from diffwam_exec.planning.limits import MotionLimits
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.mission.stages import Stage
from diffwam_exec.sim.mission_flight import MissionFlight, body_pose
from diffwam_exec.record.recorder import FALLBACK, LAUNCH, PLAN, PROPOSAL, REQUEST, STAGE, MemoryRecorder
from diffwam_exec.sources import Imperfections, LatencyDistribution, ScriptedSource

TREE_W = (8.0, 0.0, -2.0)   # 8 m north, at flight altitude
MAT_W = (16.0, 0.0, 0.0)    # on the ground beyond it
TICK_S = 0.02


def pass_then_land() -> list[Stage]:
    return [Stage("pass_object", {"target_w": TREE_W, "target_id": "tree", "side": "left"}),
            Stage("land", {"target_w": MAT_W, "target_id": "yellow mat"})]


def fly(seed: int, imperfections=None, latency=None, stages=None, max_s: float = 90.0):
    recorder = MemoryRecorder()
    source = ScriptedStageSource(ScriptedSource(seed, latency, Imperfections.model_like() if imperfections is None
                                                else imperfections))
    flight = MissionFlight(stages or pass_then_land(), source, start_ned=(0.0, 0.0, -2.0), tick_s=TICK_S,
                           recorder=recorder, mission_id=f"pass-and-land-{seed}")
    summary = flight.run(max_s)
    return flight, summary, recorder


@pytest.fixture(scope="module", params=[0, 1, 2])
def flown(request):
    return fly(request.param)


def test_the_mission_completes_its_stages_in_order(flown):
    flight, summary, recorder = flown
    assert summary["mission_completed"] and summary["stages_completed"] == [0, 1]
    events = [m for _, m in recorder.on(STAGE)]
    assert [e.get("stage_index") for e in events if e["event"] == "completed"] == [0, 1]
    assert events[-1]["event"] == "mission_completed"
    assert flight.mission.history[0].t_s < flight.mission.history[1].t_s


def test_the_tree_is_passed_on_the_left_and_the_vehicle_lands_on_the_mat(flown):
    flight, _, _ = flown
    p = flight.log.positions_ned()
    # Crossing the tree's east-west line: west of it (left, heading north), within the band.
    k = int(np.argmax(p[:, 0] >= TREE_W[0]))
    assert 0.5 <= TREE_W[1] - p[k, 1] <= 2.5
    assert np.min(np.hypot(p[:, 0] - TREE_W[0], p[:, 1] - TREE_W[1])) >= 0.5  # never into the tree
    t_landed = flight.mission.history[1].t_s
    at_landing = p[int(round(t_landed / TICK_S))]
    assert math.hypot(at_landing[0] - MAT_W[0], at_landing[1] - MAT_W[1]) <= 0.5
    assert MAT_W[2] - at_landing[2] <= 0.3


def test_every_request_ends_in_one_recorded_outcome_in_timestamp_order(flown):
    flight, summary, recorder = flown
    records = [m for _, m in recorder.on(REQUEST)]
    assert sorted(r["request_id"] for r in records) == list(range(summary["requests"]))
    launched = [m["request_id"] for _, m in recorder.on(LAUNCH)]
    assert launched == list(range(summary["requests"]))
    assert sum(summary["outcomes"].values()) == summary["requests"] >= 10
    accepted = [r for r in records if r["outcome"] == "accepted"]
    assert len(accepted) >= 0.8 * len(records)
    for r in accepted:  # t_n <= u_n <= r_n <= t_h <= activation <= e_n - R
        assert r["t_capture_s"] <= r["t_launch_s"] <= r["t_ready_s"] <= r["t_handoff_s"] + 1e-9
        assert r["t_handoff_s"] <= r["t_activated_s"] < r["t_handoff_s"] + TICK_S + 1e-9
        assert r["t_handoff_s"] <= r["t_expiry_s"] - r["reserve_s"] + 1e-9


def test_no_result_for_a_stage_no_longer_active_activates(flown):
    flight, _, recorder = flown
    completions = [(t, m["stage_index"]) for t, m in recorder.on(STAGE) if m["event"] == "completed"]

    def stage_at(t_s: float) -> int:
        return sum(1 for t_done, _ in completions if t_done <= t_s)

    for record in (m for _, m in recorder.on(REQUEST)):
        if record["outcome"] == "accepted":
            assert record["stage_index"] == stage_at(record["t_activated_s"])
        if record["outcome"] == "superseded":
            assert "stage" in record["reason"] or "plan" in record["reason"]
    plans = [m for _, m in recorder.on(PLAN)]
    handoffs = [m["request_id"] for m in plans if m["why"] == "handoff"]
    assert handoffs == [m["request_id"] for _, m in recorder.on(REQUEST) if m["outcome"] == "accepted"]
    assert plans[0]["why"] == "initial"
    assert len(recorder.on(PROPOSAL)) >= len(handoffs)


def test_the_setpoints_never_jump_beyond_what_the_limits_allow_in_a_tick(flown):
    flight, _, _ = flown
    limits = MotionLimits()
    p, v = flight.log.positions_ned(), flight.log.velocities_ned()
    assert np.all(np.abs(np.diff(p, axis=0)) <= limits.velocity[:3] * TICK_S * 1.01 + 1e-9)
    assert np.all(np.abs(np.diff(v, axis=0)) <= limits.acceleration[:3] * TICK_S * 1.01 + 1e-9)
    assert np.all(np.abs(v) <= limits.velocity[:3] * 1.01)


def test_perfect_proposals_fly_the_mission_without_waiting():
    flight, summary, _ = fly(5, imperfections=Imperfections())
    assert summary["mission_completed"]
    assert summary["waiting_fraction"] == 0.0
    assert summary["outcomes"]["rejected"] == 0 and summary["outcomes"]["missed_handoff"] == 0


def test_a_source_that_never_answers_leaves_the_vehicle_holding_and_the_mission_open():
    silent = LatencyDistribution(timeout_probability=1.0)
    flight, summary, recorder = fly(3, latency=silent, max_s=20.0)
    assert not summary["mission_completed"] and summary["stages_completed"] == []
    assert summary["outcomes"]["unfinished"] == summary["requests"] >= 2
    p = flight.log.positions_ned()
    np.testing.assert_allclose(p, np.broadcast_to([0.0, 0.0, -2.0], p.shape), atol=1e-9)  # never moved
    assert [m["why"] for _, m in recorder.on(PLAN)] == ["initial"]


def test_when_the_source_stops_answering_mid_mission_the_fallback_brakes_and_holds():
    class StopsAfter:
        def __init__(self, inner, answers):
            self.inner, self.answers = inner, answers

        def request(self, image, t_capture_s, condition):
            result = self.inner.request(image, t_capture_s, condition)
            self.answers -= 1
            if self.answers >= 0:
                return result
            from diffwam_exec.sources import STATUS_TIMEOUT, ProposalResult
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, 2.0, error="source stopped")

    source = StopsAfter(ScriptedStageSource(ScriptedSource(4)), 4)
    recorder = MemoryRecorder()
    flight = MissionFlight(pass_then_land(), source, tick_s=TICK_S, recorder=recorder)
    summary = flight.run(25.0)
    entered = [(t, m) for t, m in recorder.on(FALLBACK) if m["event"] == "entered"]
    assert entered, "the fallback was never entered"
    t_fallback = entered[0][0]
    v = flight.log.velocities_ned()
    t = flight.log.times_s()
    assert np.linalg.norm(v[t < t_fallback - 0.5][-1]) > 0.5  # it was flying
    assert np.all(np.linalg.norm(v[t > t_fallback + 3.0], axis=1) < 1e-9)  # braked and holds
    assert not summary["mission_completed"]


def test_bad_input_to_the_executor_raises_and_leaves_its_state_alone():
    flight, _, _ = fly(0, max_s=3.0)
    executor = flight.executor
    history_length = len(executor.history)
    records = len(executor.scheduler.records)
    bad = body_pose(np.zeros(3), 0.0)
    bad[:3, :3] *= 1.1
    with pytest.raises(NotRotationError):
        executor.on_pose(flight.now_s + 0.01, bad)
    assert len(executor.history) == history_length
    with pytest.raises(OutOfRangeError):
        executor.on_frame(flight.now_s, flight.now_s - 1000.0, None)  # capture long before the history
    assert len(executor.scheduler.records) == records


def test_an_estimate_jump_holds_where_the_new_estimate_is():
    from diffwam_exec.estimation.state_estimation import StateEstimate

    flight, _, recorder = fly(0, max_s=6.0)
    executor = flight.executor
    now = flight.now_s + TICK_S
    moved = executor.scheduler.committed.evaluate(now)[0:9].copy()
    moved[0:3] += [0.0, 3.0, 0.0]  # the local frame moved 3 m east under the vehicle
    entered = executor.on_estimate_jump(now, StateEstimate(now, moved, np.eye(9) * 1e-4), 0.0)
    assert entered.reason == "estimate jumped"
    tick = executor.on_tick(now + 10.0)  # braked and holding
    np.testing.assert_allclose(tick.setpoint.v_ned, 0.0, atol=1e-9)
    assert np.linalg.norm(tick.setpoint.p_ned[:2] - moved[:2]) < 2.0  # near the new estimate, not the old plan


def test_a_late_tick_before_a_fallback_entered_at_its_wake_up_sends_the_fallbacks_start():
    """The control loop woke 30 ms late for its tick at t, lost telemetry there and entered the
    fallback at its wake-up time; its next tick (t + 20 ms) is scheduled before that plan starts
    (a PX4 SIH flight on a stolen machine crashed here with OutOfRangeError)."""
    from diffwam_exec.scheduling.executor import LATE_TICK_TOLERANCE_S

    flight, _, _ = fly(0, max_s=6.0)
    executor = flight.executor
    t_tick = flight.now_s + TICK_S
    t_wake = t_tick + 0.03
    entered = executor.on_estimate_lost(t_wake, "telemetry lost")
    assert executor.scheduler.committed.start_s == pytest.approx(t_wake)
    reference, t_sample, _ = executor.on_tick_reference(t_tick + TICK_S)
    assert reference is executor.scheduler.committed and reference.start_s == pytest.approx(t_wake)
    assert t_sample == reference.start_s
    tick = executor.on_tick(t_tick + TICK_S)
    np.testing.assert_array_equal(tick.setpoint.p_ned, reference.evaluate(reference.start_s)[0:3])
    assert entered.plan_id == executor.scheduler.committed_plan_id
    with pytest.raises(OutOfRangeError, match="no committed reference"):
        executor.on_tick_reference(reference.start_s - LATE_TICK_TOLERANCE_S - 0.01)


@pytest.mark.parametrize("corrupt", ["nan_pose", "not_rotation", "delta_not_increasing", "wrong_count", "not_a_result"])
def test_a_source_returning_garbage_is_a_recorded_failure_and_the_flight_goes_on(corrupt):
    from diffwam_exec.sources.proposal import Proposal
    from diffwam_exec.sources import STATUS_OK, ProposalResult

    class Corrupting:
        def __init__(self):
            self.inner = ScriptedStageSource(ScriptedSource(2))
            self.calls = 0

        def request(self, image, t_capture_s, condition):
            self.calls += 1
            result = self.inner.request(image, t_capture_s, condition)
            if self.calls > 2:
                return result
            poses, delta = result.proposal.poses_cn_ck.copy(), result.proposal.delta_s.copy()
            if corrupt == "nan_pose":
                poses[10, 0, 3] = np.nan
            elif corrupt == "not_rotation":
                poses[5, :3, :3] *= 1.01
            elif corrupt == "delta_not_increasing":
                delta[20] = delta[19]
            elif corrupt == "wrong_count":
                delta = delta[:20]  # 39 poses, 20 offsets
            else:
                return {"poses": poses}
            return ProposalResult(STATUS_OK, Proposal(poses, delta), t_capture_s, result.latency_s,
                                  result.stage_timings_s)

    recorder = MemoryRecorder()
    flight = MissionFlight(pass_then_land(), Corrupting(), tick_s=TICK_S, recorder=recorder)
    summary = flight.run(60.0)
    first_two = [m for _, m in recorder.on(REQUEST)][:2]
    assert [r["outcome"] for r in first_two] in (["unfinished", "unfinished"], ["rejected", "rejected"])
    assert all(("Error" in r["reason"]) or ("source" in r["reason"]) for r in first_two), first_two
    assert summary["mission_completed"]  # later, good proposals fly the mission


def test_a_source_silent_for_longer_than_the_hold_leaves_the_vehicle_holding():
    from diffwam_exec.record.recorder import FALLBACK

    flight, summary, recorder = fly(3, latency=LatencyDistribution(timeout_probability=1.0),
                                    stages=[Stage("forward", {"distance_m": 5.0})], max_s=100.0)
    extended = [m for _, m in recorder.on(FALLBACK) if m["event"] == "extended"]
    assert len(extended) >= 2  # the 30 s hold was renewed, never run out
    p = flight.log.positions_ned()
    np.testing.assert_allclose(p, np.broadcast_to([0.0, 0.0, -2.0], p.shape), atol=1e-9)


@pytest.mark.parametrize("east_m", [4.0, -2.5], ids=["tree-4m-right", "tree-2.5m-left-of-a-left-pass"])
def test_a_pass_whose_line_is_far_from_the_tree_still_completes_within_the_band(east_m):
    # Issue 19 item 3: the scripted pass moved sideways only when the line came closer than the
    # clearance, the mission manager counts a crossing 1.5 +- 1 m off: a tree 4 m to the right of
    # the line was passed 4 m off, and the stage never completed. Now the pass comes in to it.
    tree = (8.0, east_m, -2.0)
    stages = [Stage("pass_object", {"target_w": tree, "target_id": "tree", "side": "left"})]
    flight, summary, recorder = fly(0, Imperfections(), stages=stages, max_s=40.0)
    assert summary["mission_completed"], [m for _, m in recorder.on(STAGE)]
    crossings = [m for _, m in recorder.on(STAGE) if m["event"] == "crossed"]
    assert crossings and crossings[-1]["counted"] and 0.5 <= crossings[-1]["offset_m"] <= 2.5
    p = flight.log.positions_ned()
    assert np.min(np.hypot(p[:, 0] - tree[0], p[:, 1] - tree[1])) >= 1.5 - 0.05


def test_the_executor_says_which_captures_its_pose_history_covers():
    """covers_capture: what a shell asks before it hands a frame over (the telemetry for its
    capture time in), instead of reading the pose history and its tolerance itself."""
    stages = [Stage("forward", {"distance_m": 5.0})]
    flight = MissionFlight(stages, ScriptedStageSource(ScriptedSource(0)))
    core = flight.executor
    tolerance = core.history_tolerance_s
    assert core.covers_capture(0.0) and core.covers_capture(tolerance - 1e-6)
    assert not core.covers_capture(tolerance + 1e-3)
    core.on_pose(0.5, body_pose(np.array([0.0, 0.0, -2.0]), 0.0))
    assert core.covers_capture(0.5) and not core.covers_capture(0.5 + tolerance + 1e-3)
    assert core.covers_capture(-10.0)  # older than the history: on_frame refuses it (OutOfRangeError)
    with pytest.raises(OutOfRangeError):
        core.on_frame(1.0, -10.0, None)
