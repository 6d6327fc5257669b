"""consensus.consensus_with against closed-form cases: straight and curved paths whose offset to
the previous proposal is known, timing offsets that must give no correction, and the handoff
planner and scheduler passing the previous proposal on only within a stage."""

from __future__ import annotations

import numpy as np
import pytest

from diffwam_exec.planning.consensus import (ConsensusConfig, closest_on_polyline, consensus_with, no_retreat_after_rest,
                                    stop_not_pulled_back)
from diffwam_exec.core import Reference
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.planning.lifting import LiftedProposal
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.sim.mission_flight import MissionFlight
from diffwam_exec.mission.builtin import BUILT_IN_MISSIONS
from diffwam_exec.record.recorder import MemoryRecorder
from diffwam_exec.sources import Imperfections, ScriptedSource

DELTA = np.linspace(0.0, 5.0, 39)


def lifted_along(t_capture_s: float, path) -> LiftedProposal:
    """A proposal whose body positions at t_n + delta are ``path(t)`` (N, 3), yaw 0."""
    times = t_capture_s + DELTA
    p = path(times)
    T = np.tile(np.eye(4), (len(times), 1, 1))
    T[:, :3, 3] = p
    for array in (times, T):
        array.setflags(write=False)
    yaw = np.zeros(len(times))
    yaw.setflags(write=False)
    return LiftedProposal(t_capture_s, times, T.copy(), T, yaw)


def reference_along(t_from: float, t_to: float, path) -> Reference:
    t = np.linspace(t_from, t_to, 60)
    return Reference.cubic_spline(t, path(t), np.zeros_like(t))


def north(offset_east_m: float = 0.0, speed: float = 1.0, delay_s: float = 0.0, down_m: float = -2.0):
    return lambda t: np.column_stack([speed * (t - delay_s), np.full_like(t, offset_east_m), np.full_like(t, down_m)])


def test_closest_point_on_a_polyline_respects_the_segment_window():
    line = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    points = np.array([[1.5, 0.4, 0.0], [2.5, -0.2, 0.0], [5.0, 0.0, 0.0]])
    closest, segment, fraction = closest_on_polyline(points, line, np.array([0, 0, 0]), np.array([3, 1, 3]))
    np.testing.assert_allclose(closest, [[1.5, 0, 0], [1.0, 0, 0], [3.0, 0, 0]])
    assert segment.tolist() == [1, 0, 2] and fraction.tolist() == pytest.approx([0.5, 1.0, 1.0])


def test_a_proposal_beside_the_previous_path_moves_that_share_of_the_offset_across():
    previous = reference_along(9.0, 14.0, north(0.0))
    lifted = lifted_along(10.0, north(0.4))  # 0.4 m east of the previous path, same timing
    agreed = consensus_with(lifted, lifted.times_s, previous, ConsensusConfig(weight=0.5))
    assert agreed.applied and agreed.disagreement_m == pytest.approx(0.4, abs=1e-9)
    correction = agreed.lifted.p_w_bk - lifted.p_w_bk
    # Every sample moves 0.2 m west, those past the previous path's end too (the fit's value).
    np.testing.assert_allclose(correction, np.tile([0.0, -0.2, 0.0], (39, 1)), atol=1e-9)
    np.testing.assert_array_equal(agreed.lifted.times_s, lifted.times_s)
    np.testing.assert_allclose(agreed.lifted.T_w_ck[:, :3, 3] - lifted.T_w_ck[:, :3, 3], correction, atol=1e-12)
    assert not agreed.lifted.T_w_bk.flags.writeable


@pytest.mark.parametrize("delay_s", [-0.8, 0.3, 1.5])
def test_a_proposal_early_or_late_along_the_same_path_is_not_corrected(delay_s):
    previous = reference_along(9.0, 14.0, north(0.0))
    lifted = lifted_along(10.0, north(0.0, delay_s=delay_s))
    agreed = consensus_with(lifted, lifted.times_s, previous)
    assert agreed.disagreement_m == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(agreed.lifted.p_w_bk, lifted.p_w_bk, atol=1e-9)


def test_a_circle_of_another_radius_is_corrected_radially_without_an_acceleration():
    centre = np.array([5.0, 0.0])

    def circle(radius):
        return lambda t: np.column_stack([centre[0] + radius * np.cos(0.3 * t), centre[1] + radius * np.sin(0.3 * t),
                                          np.full_like(t, -2.0)])

    previous = reference_along(9.0, 14.0, circle(3.0))
    lifted = lifted_along(10.0, circle(3.3))
    agreed = consensus_with(lifted, lifted.times_s, previous, ConsensusConfig(weight=0.5))
    assert agreed.disagreement_m == pytest.approx(0.3, abs=2e-3)
    correction = agreed.lifted.p_w_bk - lifted.p_w_bk
    # A straight line in time (no acceleration added) wherever it is within the bound of w times
    # the largest offset measured; shortened to that bound beyond.
    length = np.linalg.norm(correction, axis=1)
    assert np.max(length) <= 0.5 * agreed.disagreement_m + 1e-12
    inside = length < 0.5 * agreed.disagreement_m - 1e-9
    triples = inside[:-2] & inside[1:-1] & inside[2:]
    assert triples.sum() >= 10
    np.testing.assert_allclose(np.diff(correction, 2, axis=0)[triples], 0.0, atol=1e-12)
    # Over the compared stretch the corrected path is nearer the previous circle than before.
    radius = np.linalg.norm(agreed.lifted.p_w_bk[:, :2] - centre, axis=1)
    inside = lifted.times_s <= 14.0
    assert np.all(np.abs(radius[inside] - 3.0) < 0.3)
    assert np.median(np.abs(radius[inside] - 3.15)) < 0.05


def test_a_short_overlap_moves_no_sample_further_than_the_offset_measured():
    # The previous proposal overlaps the new one briefly and veers off it: a line fitted over
    # that and extended over 5 s would move the last sample metres. No sample moves further
    # than w x the largest offset measured, however the stretch is fitted.
    previous = reference_along(9.0, 10.5, lambda t: np.column_stack([t - 10.0, 0.45 + (t - 10.0), np.full_like(t, -2.0)]))
    lifted = lifted_along(10.0, north(0.0, delay_s=10.0))  # north from 0 at t = 10
    agreed = consensus_with(lifted, lifted.times_s, previous, ConsensusConfig(weight=0.5))
    assert agreed.applied and 0.45 <= agreed.disagreement_m <= 1.5
    for config in (ConsensusConfig(weight=0.5), ConsensusConfig(weight=0.5, min_span_s=0.1),
                   ConsensusConfig(weight=0.5, min_span_s=10.0)):
        agreed = consensus_with(lifted, lifted.times_s, previous, config)
        correction = agreed.lifted.p_w_bk - lifted.p_w_bk
        assert agreed.applied
        assert np.max(np.linalg.norm(correction, axis=1)) <= 0.5 * agreed.disagreement_m + 1e-12
    # Over a stretch shorter than min_span_s: the mean offset, the same for every sample.
    np.testing.assert_allclose(correction, np.tile(correction[0], (39, 1)), atol=1e-12)


def test_a_change_of_mind_and_a_proposal_beside_nothing_are_left_alone():
    previous = reference_along(9.0, 14.0, north(0.0))
    far = lifted_along(10.0, north(2.0))
    agreed = consensus_with(far, far.times_s, previous)
    assert not agreed.applied and agreed.disagreement_m == pytest.approx(2.0)
    assert agreed.lifted is far
    later = lifted_along(20.0, north(0.3))  # nothing of the previous proposal at these times
    assert consensus_with(later, later.times_s, previous).lifted is later
    off = consensus_with(far, far.times_s, previous, ConsensusConfig(weight=0.0))
    assert off.lifted is far and not off.applied


def test_bad_configurations_and_times_are_refused():
    for bad in ({"weight": 1.0}, {"weight": -0.1}, {"max_disagreement_m": 0.0}, {"window_s": float("nan")},
                {"step_s": 1e-6}, {"min_span_s": 0.0}):
        with pytest.raises(InvalidArgumentError):
            ConsensusConfig(**bad)
    previous = reference_along(9.0, 14.0, north(0.0))
    lifted = lifted_along(10.0, north(0.1))
    with pytest.raises(InvalidArgumentError):
        consensus_with(lifted, lifted.times_s[:-1], previous)


START = np.array([0.0, 0.0, -2.0])


def test_the_scheduler_passes_the_previous_proposal_on_only_within_a_stage():
    calls = []
    recorder = MemoryRecorder()
    stages = BUILT_IN_MISSIONS["pass-and-land"](START, 0.0, 0.0)
    flight = MissionFlight(stages, ScriptedStageSource(ScriptedSource(1, None, Imperfections.model_like())),
                           start_ned=START, tick_s=0.02, recorder=recorder, mission_id="consensus")
    scheduler = flight.executor.scheduler
    planner = scheduler._planner

    def spy(*args, previous_proposal=None, **kwargs):
        plan = planner(*args, previous_proposal=previous_proposal, **kwargs)
        calls.append((scheduler.stage_index, previous_proposal, scheduler._committed_stage, plan))
        return plan

    scheduler._planner = spy
    assert flight.run(150.0)["mission_completed"]
    assert calls[0][1] is None  # the first plan follows the initial hover: nothing to agree with
    with_previous = [call for call in calls if call[1] is not None]
    assert len(with_previous) >= 0.6 * len(calls)
    # Right after a stage change the first proposal of the new stage is planned on its own.
    changes = [i for i in range(1, len(calls)) if calls[i][0] != calls[i - 1][0]]
    assert changes and all(calls[i][1] is None for i in changes)
    measured = [plan.disagreement_m for _, previous, _, plan in calls if previous is not None and plan.accepted]
    assert all(d is not None and d >= 0.0 for d in measured) and max(measured) > 0.1


@pytest.mark.parametrize("mission", ["pass-and-land", "square"])
def test_model_like_flights_are_smoother_with_the_consensus_than_without(mission):
    """Same proposals (same seeds, same cadence), with and without the consensus: the integral
    of |j|^2 falls by more than a quarter (seeds 0-9: 1.5-4.6x less on the square, 1.8-3.6x on
    pass-and-land; 2.1-5.3x before transitions could delay the proposal, which smooth both)."""
    from diffwam_exec.planning.handoff_config import HandoffConfig
    from diffwam_exec.scheduling.scheduler import SchedulerConfig

    energies = {}
    for name, handoff in (("with", HandoffConfig()), ("without", HandoffConfig(consensus=ConsensusConfig(weight=0.0),
                                                                                disagreement_threshold_m=np.inf))):
        stages = BUILT_IN_MISSIONS[mission](START, 0.0, 0.0)
        flight = MissionFlight(stages, ScriptedStageSource(ScriptedSource(2, None, Imperfections.model_like())),
                               start_ned=START, tick_s=0.02, config=SchedulerConfig(tick_period_s=0.02, handoff=handoff),
                               mission_id=mission)
        assert flight.run(150.0)["mission_completed"]
        energies[name] = flight.quality().jerk_energy
    assert energies["with"] < 0.75 * energies["without"], energies


# --- a stop is never pulled back behind the committed one -------------------------------------

def braking_north(stop_m: float, t_from: float = 0.0, speed: float = 1.0):
    """North at ``speed`` from 0 at ``t_from``, braking smoothly (cubic ease) to rest at
    ``stop_m`` and resting there: positions (N, 3) at t."""
    brake_s = 2.0 * stop_m / speed  # the ease covers stop_m at a mean speed of speed / 2
    def path(t):
        u = np.clip((t - t_from) / brake_s, 0.0, 1.0)
        north_m = stop_m * (2.0 * u - u**2)  # v = speed (1 - u): rest at u = 1
        return np.column_stack([north_m, np.full_like(t, 0.3), np.full_like(t, -2.0)])
    return path


def test_a_stop_nearer_than_the_committed_one_is_moved_up_to_it_along_the_motion():
    """The committed plan brakes to rest 4 m north; the new proposal stops 0.4 m short of that
    (0.3 m east of it, as the model sees it). Stretched along its path: it now stops 4 m north,
    its start is where it was, it still comes to rest there, and nothing moved east-west."""
    committed = reference_along(0.0, 10.0, braking_north(4.0))
    # The new proposal from the committed plan's pose at capture, stopping at 3.6 m north.
    start_north = committed.evaluate(1.0)[0]
    lifted = lifted_along(1.0, lambda t: np.column_stack([
        start_north + (3.6 - start_north) * np.clip((t - 1.0) / 4.0, 0, 1) * (2 - np.clip((t - 1.0) / 4.0, 0, 1)),
        np.full_like(t, 0.3), np.full_like(t, -2.0)]))
    kept = stop_not_pulled_back(lifted, committed, 2.0, 0.2, 1.5)
    assert kept.moved_m == pytest.approx(4.0 - 3.6, abs=2e-3)
    p, p0 = kept.lifted.p_w_bk, lifted.p_w_bk
    assert p[-1, 0] == pytest.approx(committed.evaluate(committed.expiry_s)[0], abs=2e-3)
    np.testing.assert_array_equal(p[0], p0[0])                  # the start stays
    np.testing.assert_array_equal(p[:, 1:], p0[:, 1:])          # nothing across the motion, nor up or down
    assert np.all(np.diff(p[:, 0]) >= 0.0)                      # still only forward
    assert p[-1, 0] - p[-2, 0] < 1e-3                           # still at rest at its end
    # Moved in proportion to the distance along the path: a stretch, not a shift.
    fraction = (p0[:, 0] - p0[0, 0]) / (p0[-1, 0] - p0[0, 0])
    np.testing.assert_allclose(p[:, 0] - p0[:, 0], kept.moved_m * fraction, atol=1e-12)
    np.testing.assert_array_equal(kept.lifted.times_s, lifted.times_s)


def test_a_stop_further_on_far_behind_or_while_hovering_is_left_alone():
    committed = reference_along(0.0, 10.0, braking_north(4.0))
    start_north = committed.evaluate(1.0)[0]

    def stopping_at(stop_m, rest=True):
        def path(t):
            u = np.clip((t - 1.0) / 4.0, 0, 1)
            ease = u * (2 - u) if rest else (t - 1.0) / 5.0  # else still moving at the horizon's end
            return np.column_stack([start_north + (stop_m - start_north) * ease, np.full_like(t, 0.3),
                                    np.full_like(t, -2.0)])
        return lifted_along(1.0, path)

    for lifted, t_h in [(stopping_at(4.5), 2.0),              # further on: flown to
                        (stopping_at(2.2), 2.0),              # 1.8 m back: a change of mind
                        (stopping_at(3.6, rest=False), 2.0),  # does not come to rest
                        (stopping_at(3.6), 8.5)]:             # the vehicle is at rest already
        kept = stop_not_pulled_back(lifted, committed, t_h, 0.2, 1.5)
        assert kept.moved_m == 0.0 and kept.lifted is lifted
    # A committed plan that does not come to rest itself (cruising on at its end).
    cruising = reference_along(0.0, 10.0, north())
    lifted = stopping_at(3.6)
    assert stop_not_pulled_back(lifted, cruising, 2.0, 0.2, 1.5).lifted is lifted


# --- no creeping back after coming to rest ----------------------------------------------------

def stop_then_drift(back_m: float, east_m: float = 0.2):
    """North at 1 m/s, braking (cubic ease) to rest 2 m on at 3 s, then drifting ``back_m``
    south and ``east_m`` east by the horizon's end, at most about 0.3 m/s, as a model's growing
    error moves a stopped leg."""
    def path(t):
        u = np.clip(t / 4.0, 0.0, 1.0)
        north_m = 2.0 * (2.0 * u - u**2)
        drift = np.clip((t - 4.0) / 1.0, 0.0, 1.0)  # the last second
        return np.column_stack([north_m - back_m * drift, east_m * drift, np.full_like(t, -2.0)])
    return lifted_along(0.0, path)


def test_a_proposal_creeping_back_after_its_stop_is_held_there_across_unchanged():
    lifted = stop_then_drift(0.3)
    held = no_retreat_after_rest(lifted, 0.2, 1.5)
    p, p0 = held.lifted.p_w_bk, lifted.p_w_bk
    speed = np.linalg.norm(np.diff(p0[:, :2], axis=0), axis=1) / np.diff(lifted.times_s)
    stop = int(np.nonzero(speed < 0.2)[0][0])  # the first slow step begins here (moving before it)
    assert held.moved_m == pytest.approx(0.3 + (p0[stop, 0] - 2.0), abs=1e-9)
    np.testing.assert_array_equal(p[:stop + 1], p0[:stop + 1])   # up to the stop, as it was
    assert np.all(p[stop + 1:, 0] >= p0[stop, 0] - 1e-12)      # never behind the stop along north
    np.testing.assert_array_equal(p[:, 1:], p0[:, 1:])          # east drift, height: unchanged
    np.testing.assert_array_equal(held.lifted.times_s, lifted.times_s)
    np.testing.assert_array_equal(held.lifted.yaw_ned_rad, lifted.yaw_ned_rad)


def test_a_long_way_back_one_never_at_rest_or_one_going_on_are_left_alone():
    for lifted in (stop_then_drift(1.8),                                    # 1.8 m back: meant
                   lifted_along(0.0, north()),                              # never comes to rest
                   stop_then_drift(-0.3),                                   # moves on forward after it
                   lifted_along(0.0, lambda t: np.column_stack([0.02 * t, 0 * t, -2.0 + 0 * t]))):  # hovering
        held = no_retreat_after_rest(lifted, 0.2, 1.5)
        assert held.moved_m == 0.0 and held.lifted is lifted


def test_a_square_leg_whose_model_like_proposals_crept_back_turns_no_more():
    """Square, model-like proposals, seed 8: two leg proposals ended the fourth leg by drifting
    0.3-0.4 m back at 0.25-0.3 m/s, and the flight reversed at the corner (36.9 s). Held at
    their stops, the flight does not turn back. Flown with the timing cost of then (constant,
    launch delays of at most 1.2 s, no stop cost), under which the case arose: with today's the flight has
    other handoffs, and this one does not come up."""
    from diffwam_exec.planning.handoff_config import HandoffConfig
    from diffwam_exec.record.recorder import PLAN
    from diffwam_exec.scheduling.scheduler import SchedulerConfig

    results = {}
    then = dict(timing_speed_m_s=0.0, launch_delay_offsets_s=(), stop_jerk_weight=0.0)
    then = {**then, "terminal_tail": False}  # and then's plans (no tail) and margin (P95, not conformal)
    from diffwam_exec.scheduling.latency import LatencyModel
    for name, handoff in (("held", HandoffConfig(**then)), ("not held", HandoffConfig(rest_retreat_m=0.0, **then))):
        stages = BUILT_IN_MISSIONS["square"](START, 0.0, 0.0)
        recorder = MemoryRecorder()
        flight = MissionFlight(stages, ScriptedStageSource(ScriptedSource(8, None, Imperfections.model_like())),
                               start_ned=START, tick_s=0.02, config=SchedulerConfig(tick_period_s=0.02, handoff=handoff),
                               recorder=recorder, mission_id="square", latency=LatencyModel(miss_rate=None))
        assert flight.run(150.0)["mission_completed"]
        held = [m["retreat_cut_m"] for _, m in recorder.on(PLAN) if m["why"] == "handoff" and m["retreat_cut_m"] > 0]
        results[name] = (len(flight.quality().reversals), held)
    assert results["not held"][0] >= 1 and not results["not held"][1], results  # the premise
    assert results["held"][0] == 0 and results["held"][1], results


def test_a_stop_still_drifting_across_the_motion_is_moved_up_all_the_same():
    """As the first stop case, but the new proposal's error still moves it east at 0.3 m/s over
    its last second: at rest along the motion, so its stop is moved up north all the same, and
    its east drift is kept."""
    committed = reference_along(0.0, 10.0, braking_north(4.0))
    start_north = committed.evaluate(1.0)[0]
    lifted = lifted_along(1.0, lambda t: np.column_stack([
        start_north + (3.6 - start_north) * np.clip((t - 1.0) / 4.0, 0, 1) * (2 - np.clip((t - 1.0) / 4.0, 0, 1)),
        0.3 + 0.3 * np.clip(t - 5.0, 0, 1), np.full_like(t, -2.0)]))
    kept = stop_not_pulled_back(lifted, committed, 2.0, 0.2, 1.5)
    assert kept.moved_m == pytest.approx(4.0 - 3.6, abs=2e-3)
    np.testing.assert_array_equal(kept.lifted.p_w_bk[:, 1], lifted.p_w_bk[:, 1])
