"""Transition QPs and whole handoffs: continuity, limits, timing, rejections with their reasons."""

from __future__ import annotations

import math

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from diffwam_exec import CameraExtrinsic, Pose, Proposal, core, lift_proposal
from diffwam_exec.core import Reference
from diffwam_exec.errors import InfeasibleError, OutOfRangeError
from diffwam_exec.planning.fallback import MotionState, brake_and_hold
from diffwam_exec.planning.handoff import plan_handoff
from diffwam_exec.planning.handoff_config import (
    BELOW_FLOOR,
    NO_FEASIBLE_TRANSITION,
    PLAN_SUPERSEDED,
    TRACKING_ERROR,
    HandoffConfig,
)
from diffwam_exec.planning.limits import MotionLimits
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import TrackingModel, reference_from_lifted_proposal
from handoff_scenario import T_CAPTURE, T_HANDOFF, arc_proposal, scenario, settings_for, straight_committed

def test_accepted_handoff_is_continuous_within_limits_and_keeps_the_proposal():
    committed, lifted, estimate = scenario()
    config = HandoffConfig()
    plan = plan_handoff(committed, 7, 7, lifted, T_HANDOFF, estimate, TrackingModel.second_order(), config)
    assert plan.accepted, plan.detail
    new = plan.reference
    assert new.start_s == T_HANDOFF
    old_h, new_h = committed.evaluate(T_HANDOFF), new.evaluate(T_HANDOFF)
    np.testing.assert_allclose(new_h[:9], old_h[:9], rtol=0, atol=1e-9)  # p, v, a continuous at t_h
    assert plan.acceleration_continuous
    assert max(plan.residuals["handoff"]) < 1e-9 and max(plan.residuals["connection"]) < 1e-9
    # The duration is never below ruckig's physical lower bound.
    assert plan.transition_duration_s >= plan.minimum_duration_s
    # After the connection the plan is the proposal's own spline, moved by the timing shift.
    proposal = reference_from_lifted_proposal(lifted)
    t_connection = T_HANDOFF + plan.transition_duration_s
    # until its terminal tail: from the proposal's end, a ruckig brake to rest, then a hover.
    assert plan.tail_start_s == pytest.approx(proposal.expiry_s + plan.timing_shift_s, abs=1e-9)
    times = np.linspace(t_connection, plan.tail_start_s, 200, endpoint=False)  # jerk steps at the tail
    np.testing.assert_allclose(new.evaluate_many(times)[:, :12],
                               proposal.evaluate_many(times - plan.timing_shift_s)[:, :12], atol=1e-9)
    end = new.evaluate(new.expiry_s)
    np.testing.assert_allclose(end[3:12], 0.0, atol=1e-9)  # at rest: v, a, j
    tail = brake_and_hold(MotionState.from_reference(proposal, proposal.expiry_s), plan.tail_start_s, config.limits,
                          config.tail_hold_s).reference
    tail_times = np.linspace(plan.tail_start_s, new.expiry_s, 100)
    expected = tail.evaluate_many(tail_times)
    expected[:, 0:3] += new.evaluate(plan.tail_start_s)[0:3] - tail.evaluate(plan.tail_start_s)[0:3]
    np.testing.assert_allclose(new.evaluate_many(tail_times)[:, :12], expected[:, :12], atol=1e-9)
    # The connection keeps the order: it lies after the prefix the executed motion covered.
    assert plan.connection_index > plan.covered_index >= 1
    # Every limit holds on the assembled plan, densely.
    samples = np.abs(new.evaluate_many(np.linspace(new.start_s, new.expiry_s, 2000)))
    limits = config.limits
    assert np.all(samples[:, 3:6] <= np.array(limits.max_velocity_m_s) * (1 + 1e-6))
    assert np.all(samples[:, 6:9] <= np.array(limits.max_acceleration_m_s2) * (1 + 1e-6))
    assert np.all(samples[:, 9:12] <= np.array(limits.max_jerk_m_s3) * (1 + 1e-6))


def test_a_plan_that_would_go_below_the_floor_is_rejected_and_one_above_it_accepted():
    """The ground is never commanded: the floor (NED down) is checked on the assembled plan."""
    committed, lifted, estimate = scenario()  # level at 10 m up, NED z = -10
    model = TrackingModel.second_order()
    above = plan_handoff(committed, 7, 7, lifted, T_HANDOFF, estimate, model, HandoffConfig(floor_down_m=-9.9))
    assert above.accepted, above.detail
    lowest = above.reference.evaluate_many(np.linspace(above.reference.start_s, above.reference.expiry_s, 500))[:, 2]
    assert lowest.max() <= -9.9
    below = plan_handoff(committed, 7, 7, lifted, T_HANDOFF, estimate, model, HandoffConfig(floor_down_m=-10.5))
    assert not below.accepted and below.reason == BELOW_FLOOR and below.reference is None
    assert "below the floor at -10.500 m" in below.detail


def test_a_result_planned_against_another_plan_never_activates():
    committed, lifted, estimate = scenario()
    plan = plan_handoff(committed, 8, 7, lifted, T_HANDOFF, estimate, TrackingModel.second_order())
    assert not plan.accepted and plan.reason == PLAN_SUPERSEDED and plan.reference is None


def test_a_vehicle_far_from_its_reference_is_rejected_with_its_reason():
    committed, lifted, estimate = scenario(estimate_offset=3.0)
    plan = plan_handoff(committed, 1, 1, lifted, T_HANDOFF, estimate, TrackingModel.second_order())
    assert not plan.accepted and plan.reason == TRACKING_ERROR
    assert "position error" in plan.detail


def test_limits_that_the_current_motion_already_breaks_give_no_feasible_transition():
    committed, lifted, estimate = scenario()
    tight = HandoffConfig(limits=MotionLimits(max_velocity_m_s=(2.0, 2.0, 2.0)))  # flying at 3 m/s
    plan = plan_handoff(committed, 1, 1, lifted, T_HANDOFF, estimate, TrackingModel.second_order(), tight)
    assert not plan.accepted and plan.reason in (NO_FEASIBLE_TRANSITION,)
    assert plan.candidates_tried > 0


def test_a_too_fast_proposal_is_slowed_along_its_own_path():
    committed, lifted, estimate = scenario(proposal_speed=8.0)  # 8 m/s proposed, 5 m/s allowed
    plan = plan_handoff(committed, 1, 1, lifted, T_HANDOFF, estimate, TrackingModel.second_order())
    assert plan.accepted, plan.detail
    assert plan.proposal_speed_factor < 5.0 / 8.0 + 1e-9
    speeds = np.abs(plan.reference.evaluate_many(np.linspace(plan.reference.start_s, plan.reference.expiry_s, 500))[:, 3])
    assert speeds.max() <= 5.0 * (1 + 1e-6)


def test_a_proposal_far_outside_the_limits_is_refused_not_slowed():
    from diffwam_exec.planning.handoff_config import LIMITS

    committed, lifted, estimate = scenario(proposal_speed=30.0)  # 6x the 5 m/s allowed
    plan = plan_handoff(committed, 1, 1, lifted, T_HANDOFF, estimate, TrackingModel.second_order())
    assert not plan.accepted and plan.reason == LIMITS and "6.0x as fast" in plan.detail


def test_transition_qp_matches_osqp_on_the_same_matrices():
    committed, lifted, _ = scenario()
    proposal = reference_from_lifted_proposal(lifted)
    settings = settings_for()
    solved = infeasible = 0
    for duration in (0.5, 0.8, 1.2, 1.6, 2.4):
        for shift in (-0.3, 0.0, 0.4):
            shifted = proposal.shifted(shift)
            for axis in range(4):
                qp = core.transition_qp(committed, shifted, T_HANDOFF, duration, settings, axis)
                solver = osqp.OSQP()
                solver.setup(sp.csc_matrix(np.triu(qp.P)), qp.q,
                             sp.csc_matrix(np.vstack([qp.A_eq, qp.A_in])),
                             np.concatenate([qp.b_eq, qp.l_in]), np.concatenate([qp.b_eq, qp.u_in]),
                             eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=200000, verbose=False)
                reference = solver.solve(raise_error=False)
                try:
                    x, _ = core.qp_solve(qp.P, qp.q, qp.A_eq, qp.b_eq, qp.A_in, qp.l_in, qp.u_in)
                except InfeasibleError:
                    assert reference.info.status == "primal infeasible"
                    infeasible += 1
                    continue
                assert reference.info.status == "solved"
                ours = 0.5 * x @ qp.P @ x + qp.q @ x
                assert ours == pytest.approx(reference.info.obj_val, rel=1e-6, abs=1e-6)
                solved += 1
    assert solved >= 20 and infeasible >= 1  # both outcomes exercised


def test_transition_segment_joins_both_ends():
    committed, lifted, _ = scenario()
    proposal = reference_from_lifted_proposal(lifted).shifted(0.1)
    segment, info = core.plan_transition(committed, proposal, T_HANDOFF, 1.2, settings_for())
    assert info.status == "solved" and info.acceleration_continuous
    np.testing.assert_allclose(segment.evaluate(T_HANDOFF)[:9], committed.evaluate(T_HANDOFF)[:9], atol=1e-9)
    np.testing.assert_allclose(segment.evaluate(T_HANDOFF + 1.2)[:9], proposal.evaluate(T_HANDOFF + 1.2)[:9], atol=1e-9)
    assert (segment.start_s, segment.expiry_s) == (T_HANDOFF, T_HANDOFF + 1.2)


def polynomial_reference(t0, t1, north_coefficients):
    coefficients = np.zeros((1, 4, 3))
    coefficients[0, 0] = north_coefficients
    coefficients[0, 2, 0] = -10.0
    return Reference.from_polynomials([t0, t1], coefficients)


def test_acceleration_continuity_falls_back_to_position_and_velocity_where_limits_forbid_it():
    # At t_h = 3 the committed plan brakes at -0.9 m/s^2 (p = 13.95, v = 3.3); the proposal,
    # joined 0.5 s later, accelerates at +0.9. Swinging the acceleration by 1.8 m/s^2 within
    # 0.5 s needs 3.6 m/s^3 on average, beyond a 2 m/s^3 jerk limit; a straight segment at
    # 3.3 m/s still joins position and velocity at both ends.
    committed = polynomial_reference(0.0, 10.0, [0.0, 6.0, -0.45])
    proposal = polynomial_reference(3.5, 8.0, [15.6, 3.3, 0.45])
    limits = MotionLimits(max_velocity_m_s=(10, 10, 10), max_acceleration_m_s2=(5, 5, 5), max_jerk_m_s3=(2.0, 10, 10))
    segment, info = core.plan_transition(committed, proposal, 3.0, 0.5, settings_for(limits))
    assert not info.acceleration_continuous and info.status == "solved"
    np.testing.assert_allclose(segment.evaluate(3.0)[:6], committed.evaluate(3.0)[:6], atol=1e-9)
    np.testing.assert_allclose(segment.evaluate(3.5)[:6], proposal.evaluate(3.5)[:6], atol=1e-9)
    jerk = segment.evaluate_many(np.linspace(3.0, 3.5, 200))[:, 9]
    assert np.abs(jerk).max() <= 2.0 * (1 + 1e-6) + 1e-9  # bounded at the QP's samples, and here the optimum is a line
    # With a jerk limit that allows the swing, acceleration stays continuous.
    relaxed = MotionLimits(max_velocity_m_s=(10, 10, 10), max_acceleration_m_s2=(5, 5, 5), max_jerk_m_s3=(30.0, 10, 10))
    segment, info = core.plan_transition(committed, proposal, 3.0, 0.5, settings_for(relaxed))
    assert info.acceleration_continuous
    np.testing.assert_allclose(segment.evaluate(3.0)[:9], committed.evaluate(3.0)[:9], atol=1e-9)
    # Velocity beyond the limit at t_h leaves no transition at all.
    slow = MotionLimits(max_velocity_m_s=(3.0, 10, 10), max_acceleration_m_s2=(5, 5, 5), max_jerk_m_s3=(30.0, 10, 10))
    with pytest.raises(InfeasibleError) as raised:
        core.plan_transition(committed, proposal, 3.0, 0.5, settings_for(slow))
    assert raised.value.info.status == "infeasible" and raised.value.info.failed_axis == 0


def test_transition_arguments_are_checked():
    committed, lifted, _ = scenario()
    proposal = reference_from_lifted_proposal(lifted)
    with pytest.raises(OutOfRangeError, match="connection time"):
        core.plan_transition(committed, proposal, T_HANDOFF, 30.0, settings_for())
    with pytest.raises(OutOfRangeError, match="handoff time"):
        core.plan_transition(committed, proposal, 20.0, 1.0, settings_for())


def test_yaw_acceleration_and_jerk_limits_hold_on_the_assembled_plan():
    """A proposal whose yaw swings sharply after the connection is slowed until yaw rate,
    acceleration and jerk are all inside the limits (found by review: the retained part's yaw
    derivatives were not checked)."""
    committed, _, estimate = scenario()
    poses = arc_proposal(yaw_rate=1e-3)
    for k in (31, 33):  # a 0.25 rad yaw blip late in the proposal
        c, s = math.cos(0.25), math.sin(0.25)
        poses[k, :3, :3] = poses[k, :3, :3] @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    T_w_b = np.eye(4)
    T_w_b[:3, 3] = committed.evaluate(T_CAPTURE)[:3]
    lifted = lift_proposal(Proposal(poses), CameraExtrinsic(), Pose(T_w_b), T_CAPTURE)
    # Slowed to 0.19x, this proposal can only be joined by braking past the connection and coming
    # back, which the reversal check refuses (REVERSAL); off here, to reach the limit checks.
    config = HandoffConfig(reversal_speed_m_s=math.inf)
    assert not plan_handoff(committed, 1, 1, lifted, T_HANDOFF, estimate, TrackingModel.second_order()).accepted
    plan = plan_handoff(committed, 1, 1, lifted, T_HANDOFF, estimate, TrackingModel.second_order(), config)
    assert plan.accepted, plan.detail
    assert plan.proposal_speed_factor < 1.0
    times = np.linspace(plan.reference.start_s, plan.reference.expiry_s, 4000)
    yaw = np.abs(plan.reference.axis_derivatives_many(times, 3))
    limits = config.limits
    assert yaw[:, 1].max() <= limits.max_yaw_rate_rad_s * (1 + 1e-6)
    assert yaw[:, 2].max() <= limits.max_yaw_acceleration_rad_s2 * (1 + 1e-3)  # between the 10 ms checks
    assert yaw[:, 3].max() <= limits.max_yaw_jerk_rad_s3 * (1 + 1e-3)


def test_refused_transition_arguments_report_no_qp_status():
    committed, lifted, _ = scenario()
    proposal = reference_from_lifted_proposal(lifted)
    from diffwam_exec.errors import InvalidArgumentError

    with pytest.raises(InvalidArgumentError) as raised:
        core.plan_transition(committed, proposal, T_HANDOFF, -1.0, settings_for())
    with pytest.raises(InvalidArgumentError, match="bound_samples"):
        core.transition_settings(np.ones(4), np.ones(4), np.ones(4), bound_samples=-3)
    assert not hasattr(raised.value, "info") or raised.value.info.status == "not_run"


# ---------------------------------------------------------------------------------------------
# A capture older than the committed plan: the executed motion spans the plans in force


def split_at(plan: Reference, t_split_s: float) -> tuple[Reference, Reference]:
    """``plan`` as two plans: the first committed until ``t_split_s``, the second from then on
    (the same motion, as when a handoff re-commits what the vehicle is flying anyway)."""
    return plan, plan.sliced(t_split_s, plan.expiry_s)


def test_a_capture_before_the_committed_plan_reads_the_earlier_plan_and_plans_the_same():
    committed, lifted, estimate = scenario()
    model, config = TrackingModel.second_order(), HandoffConfig()
    whole = plan_handoff(committed, 7, 7, lifted, T_HANDOFF, estimate, model, config)
    earlier, later = split_at(committed, 2.5)  # activated after the capture at 2.0 s
    split = plan_handoff(later, 8, 8, lifted, T_HANDOFF, estimate, model, config, earlier_plans=(earlier,))
    assert whole.accepted and split.accepted, (whole.detail, split.detail)
    assert split.covered_index == whole.covered_index and split.connection_index == whole.connection_index
    times = np.linspace(T_HANDOFF, whole.reference.expiry_s, 100)
    np.testing.assert_allclose(split.reference.evaluate_many(times), whole.reference.evaluate_many(times), atol=1e-9)


def test_a_capture_before_every_plan_kept_is_rejected_not_raised():
    from diffwam_exec.planning.handoff_config import CAPTURE_UNCOVERED

    committed, lifted, estimate = scenario()
    _, later = split_at(committed, 2.5)
    plan = plan_handoff(later, 8, 8, lifted, T_HANDOFF, estimate, TrackingModel.second_order(), HandoffConfig())
    assert not plan.accepted and plan.reason == CAPTURE_UNCOVERED


@pytest.mark.parametrize("seed", [1033, 1, 2, 3, 4, 5])
def test_an_accepted_plan_never_exceeds_a_limit_between_samples(seed):
    """Found by an independent check: the retiming factor and the acceptance check used peaks
    sampled every 10 ms, while a cubic spline's acceleration peaks sit on its knots, so a plan
    could be accepted with its down acceleration at -2.0189 m/s^2 against a 2 m/s^2 limit. The
    committed reference flies north at 2 m/s, 10 m up, on [0, 12] s; t_n = 4, t_h = 5, the
    estimate exact at 4.95 s; the proposal flies forward at 2 m/s from a forward camera with
    per-pose jitter sigma = 25.7 mm. The checks are now exact: no accepted plan exceeds a limit
    anywhere, here judged by numpy's roots (test_reference.numpy_extrema) and a 0.1 ms grid."""
    from reference import numpy_extrema

    t = np.linspace(0.0, 12.0, 49)
    committed = Reference.cubic_spline(t, np.column_stack([2.0 * t, np.zeros_like(t), np.full_like(t, -10.0)]),
                                       np.zeros_like(t))
    rng = np.random.default_rng(seed)
    poses = np.repeat(np.eye(4)[None], 39, axis=0)
    poses[1:, :3, 3] = np.column_stack([np.zeros(38), np.zeros(38), 2.0 * np.linspace(0, 5, 39)[1:]]) \
        + rng.normal(0.0, 0.0257, (38, 3))
    T_w_b = np.eye(4)
    T_w_b[:3, 3] = committed.evaluate(4.0)[:3]
    lifted = lift_proposal(Proposal(poses), CameraExtrinsic(), Pose(T_w_b), 4.0)
    estimate = StateEstimate(4.95, committed.evaluate(4.95)[:9], np.eye(9) * 1e-4)
    # The reversal check (tested elsewhere) would refuse the slowed proposal's joins: off, to reach
    # the limit checks.
    config = HandoffConfig(reversal_speed_m_s=math.inf)
    plan = plan_handoff(committed, 1, 1, lifted, 5.0, estimate, TrackingModel.second_order(), config)
    assert plan.accepted, plan.detail
    assert plan.proposal_speed_factor < 1.0
    limits = np.array([config.limits.velocity, config.limits.acceleration, config.limits.jerk])
    peaks, _, _ = numpy_extrema(plan.reference)
    assert np.all(peaks <= limits * (1 + 1e-6)), peaks / limits
    dense = plan.reference.evaluate_many(np.arange(plan.reference.start_s, plan.reference.expiry_s, 1e-4))
    assert np.all(np.abs(dense[:, 3:12]).reshape(-1, 3, 3).max(axis=0) <= limits[:, :3] * (1 + 1e-6))


# --- reversals and the peers' policies ------------------------------------------------------


def north_then(velocity_ne, t0=3.0, t1=6.0):
    """A reference at 2 m/s north on [0, t0], then a linear blend of its velocity to
    ``velocity_ne`` by t1 (and that velocity after)."""
    t = np.linspace(0.0, t1, 61)
    v = np.array([2.0, 0.0]) + np.clip((t - t0) / (t1 - t0), 0.0, 1.0)[:, None] * (np.asarray(velocity_ne) - [2.0, 0.0])
    p = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t)[:, None], axis=0)])
    return Reference.cubic_spline(t, np.column_stack([p, np.full(t.shape, -10.0)]), np.zeros_like(t))


def test_a_transition_that_flies_backwards_while_the_proposal_goes_on_is_refused():
    from diffwam_exec.planning.reversal import MotionAtHandoff, turns_back

    committed = straight_committed(2.0)
    backwards = north_then([-1.0, 0.0])       # turns back to 1 m/s south within 3 s
    forward = straight_committed(2.0)
    motion = MotionAtHandoff.of(committed, 3.0)  # t_h = 3 s
    refused, _ = turns_back(motion, backwards, forward, 6.0, 0.2)
    assert "backwards" in refused
    assert turns_back(motion, committed, forward, 6.0, 0.2) == ("", "")
    # The proposal itself turning back (its velocity at the connection 180 deg away) is followed.
    assert turns_back(motion, backwards, north_then([-2.0, 0.0], 0.0, 0.01).shifted(5.99), 6.0, 0.2)[0] == ""


def velocity_path(t, v_ne, p0_ne=(0.0, 0.0)) -> Reference:
    """The path integrating the horizontal velocity samples ``v_ne`` (n, 2) at times ``t``."""
    v = np.asarray(v_ne, dtype=float)
    p = np.asarray(p0_ne) + np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t)[:, None], axis=0)])
    return Reference.cubic_spline(t, np.column_stack([p, np.full(t.shape, -10.0)]), np.zeros_like(t))


def test_a_connection_behind_the_vehicle_is_refused_and_a_sharp_turn_flagged():
    from diffwam_exec.planning.reversal import MotionAtHandoff, turns_back

    committed = straight_committed(2.0)            # at 6 m north at t_h = 3 s
    behind = straight_committed(2.0).shifted(2.5)  # at 3 m north at t = 4 s, flying on north
    motion = MotionAtHandoff.of(committed, 3.0)
    refused, _ = turns_back(motion, committed, behind, 4.0, 0.2)
    assert refused == "the connection lies 3.000 m behind the vehicle"
    assert turns_back(motion, committed, behind, 4.0, 0.2, behind_tolerance_m=3.5)[0] == ""
    # A transition from north that swings round to 150 degrees within 0.5 s and back to 90 (east
    # of north... to the left, west) at the connection: the proposal goes on at 90 degrees, the
    # transition turns by more than 120 within 1 s. Not refused, flagged.
    t = np.linspace(3.0, 4.0, 101)
    angle = np.radians(np.interp(t, [3.0, 3.5, 4.0], [0.0, 150.0, 90.0]))
    swing = velocity_path(t, 2.0 * np.column_stack([np.cos(angle), np.sin(angle)]), committed.evaluate(3.0)[0:2])
    t_after = np.linspace(4.0, 6.0, 21)
    after = velocity_path(t_after, np.tile([0.0, 2.0], (21, 1)), swing.evaluate(4.0)[0:2])
    refused, turn = turns_back(motion, swing, after, 4.0, 0.2)
    assert refused == "" and turn.startswith("the velocity turns by")
    # The same end at 90 degrees reached without the swing: neither.
    angle = np.radians(np.interp(t, [3.0, 4.0], [0.0, 90.0]))
    smooth = velocity_path(t, 2.0 * np.column_stack([np.cos(angle), np.sin(angle)]), committed.evaluate(3.0)[0:2])
    assert turns_back(motion, smooth, after, 4.0, 0.2) == ("", "")


@pytest.mark.parametrize("policy", ["progress", "replace", "elapsed", "ensemble"])
def test_every_policy_keeps_the_acceptance_checks(policy):
    committed, lifted, estimate = scenario()
    plan = plan_handoff(committed, 7, 7, lifted, T_HANDOFF, estimate, TrackingModel.second_order(),
                        HandoffConfig(policy=policy))
    assert plan.accepted, plan.detail
    assert max(plan.residuals["handoff"]) < 1e-9 and max(plan.residuals["connection"]) < 1e-9
    if policy == "replace":
        assert plan.covered_index == 0
    if policy in ("elapsed", "ensemble"):
        # (t_h - t_n) / delta = 1 s / (5 / 38 s): sample 7 (0.921 s) is the last elapsed.
        assert plan.covered_index == 7


def test_an_unknown_policy_is_an_error():
    from diffwam_exec.errors import InvalidArgumentError

    committed, lifted, estimate = scenario()
    with pytest.raises(InvalidArgumentError, match="policy"):
        plan_handoff(committed, 7, 7, lifted, T_HANDOFF, estimate, TrackingModel.second_order(),
                     HandoffConfig(policy="nearest"))


def test_ensembling_averages_with_the_committed_plan_and_ramps_out_at_its_expiry():
    from diffwam_exec.planning.handoff import ensembled
    from diffwam_exec.planning.handoff_config import ENSEMBLE_RAMP_S

    committed, lifted, _ = scenario()
    committed = committed.sliced(0.0, 5.0)
    out = ensembled(lifted, committed)
    t = lifted.times_s
    old = committed.evaluate_many(np.clip(t, committed.start_s, committed.expiry_s))[:, 0:3]
    weight = np.where(t <= committed.expiry_s, 0.5 * np.clip((committed.expiry_s - t) / ENSEMBLE_RAMP_S, 0.0, 1.0), 0.0)
    np.testing.assert_allclose(out.p_w_bk, (1 - weight[:, None]) * lifted.p_w_bk + weight[:, None] * old, atol=1e-12)
    assert np.all(out.p_w_bk[t > committed.expiry_s] == lifted.p_w_bk[t > committed.expiry_s])


def braking_then(t, v_after, t_brake=3.0, t_stop=4.5):
    """North at 1 m/s, braking linearly from ``t_brake`` to rest at ``t_stop``, then the north
    velocities ``v_after(t)`` (m/s) from there on."""
    v_north = np.where(t < t_brake, 1.0, np.where(t < t_stop, (t_stop - t) / (t_stop - t_brake), v_after(t)))
    return velocity_path(t, np.column_stack([v_north, np.zeros_like(t)]))


def test_a_plan_that_chases_a_stop_point_a_little_behind_is_refused_not_one_far_behind():
    """The committed plan brakes to rest; the new one turns back to a stop point a few decimetres
    behind, as a model disagreeing about a corner or a pad does: refused as a needless reversal
    (the committed plan already stops about there). A stop point 2 m behind is flown back to, a
    committed plan that turns back as well (as soon) makes the new one no worse, and one about to
    run out while still moving is not kept at the price of a fallback."""
    from diffwam_exec.record.flight_quality import reversal_episodes
    from diffwam_exec.planning.reversal import needless_reversal

    t = np.linspace(0.0, 10.0, 1001)
    committed = braking_then(t, lambda t: 0.0 * t)
    # From t_h = 3.5 s: through rest at 4.2 s to 0.5 m/s south, back to rest by 5.2 s.
    a_little = velocity_path(t, np.column_stack([np.interp(t, [0.0, 3.0, 4.0, 4.5, 4.9, 5.2, 10.0],
                                                           [1.0, 1.0, 1 / 3, -0.5, -0.5, 0.0, 0.0]), 0 * t]))
    far = velocity_path(t, np.column_stack([np.interp(t, [0.0, 3.0, 4.0, 4.5, 6.5, 7.0, 10.0],
                                                      [1.0, 1.0, 1 / 3, -1.0, -1.0, 0.0, 0.0]), 0 * t]))
    config = HandoffConfig()
    why = needless_reversal(committed, a_little, 3.5, config)
    assert why.startswith("the plan turns back between ") and "(under 1.5 m), where the committed plan does not" in why
    retreat = float(why.split(", ")[1].split(" m")[0])
    p_north = a_little.evaluate_many(np.linspace(3.5, 6.0, 251))[:, 0]
    assert retreat == pytest.approx(p_north.max() - p_north[-1], abs=0.01)  # about 0.36 m
    assert needless_reversal(committed, far, 3.5, config) == ""            # 2.1 m back: a real target behind
    assert needless_reversal(a_little, a_little, 3.5, config) == ""        # the committed plan turns back too
    assert needless_reversal(committed, committed, 3.5, config) == ""      # no reversal at all
    assert needless_reversal(committed, a_little, 3.5, HandoffConfig(reversal_retreat_m=0.3)) == ""
    # The committed plan ends 1.5 s after t_h, still at 0.8 m/s: refusing would leave no time for
    # the next request, and the fallback would brake from 0.8 m/s.
    ending_fast = braking_then(t, lambda t: 0.0 * t, t_brake=4.5, t_stop=7.0).sliced(0.0, 5.0)
    assert needless_reversal(ending_fast, a_little, 3.5, config) == ""
    # Ending as soon at rest (as the plan of a leg's or a landing's end does), a fallback from it
    # is no motion at all: refused still.
    assert needless_reversal(committed.sliced(0.0, 5.0), a_little, 3.5, config) != ""
    # A committed plan that turns back too, but later than the new one, does not excuse it: the
    # next handoff may yet avoid that one.
    turns_later = velocity_path(t, np.column_stack([np.interp(t, [0.0, 3.0, 5.4, 5.8, 6.0, 10.0],
                                                              [1.0, 1.0, 0.0, -0.5, 0.0, 0.0]), 0 * t]))
    (new_start, new_end), = [e for e in reversal_episodes(t[t >= 2.5], a_little.evaluate_many(t[t >= 2.5])[:, 3:6])]
    (old_start, _), = reversal_episodes(t[t >= 2.5], turns_later.evaluate_many(t[t >= 2.5])[:, 3:6])
    assert new_end < old_start < 3.5 + config.reversal_horizon_s  # the premise
    assert needless_reversal(turns_later, a_little, 3.5, config) != ""


def braking_to_a_stop_a_little_behind():
    """The vehicle brakes from 1 m/s to rest by 5 s; the proposal, captured at 2 s, stops 0.3 m
    behind where the vehicle is at t_h = 3.4 s: (committed, lifted, estimate, t_h, the proposal's
    stop north, m)."""
    t = np.linspace(0.0, 10.0, 1001)
    committed = braking_then(t, lambda t: 0.0 * t, t_brake=3.0, t_stop=5.0)
    t_capture, t_h = 2.0, 3.4
    start = committed.evaluate(t_capture)
    stop_m = committed.evaluate(t_h)[0] - 0.3 - start[0]  # ahead of the capture pose
    # Forward along the optical axis (camera z: north for the default forward camera), braking
    # smoothly to rest at stop_m by 2.5 s.
    u = np.clip(np.linspace(0.0, 5.0, 39) / 2.5, 0.0, 1.0)
    poses = np.repeat(np.eye(4)[None], 39, axis=0)
    poses[:, 2, 3] = stop_m * (3 * u**2 - 2 * u**3)
    T_w_b = np.eye(4)
    T_w_b[:3, 3] = start[:3]
    lifted = lift_proposal(Proposal(poses), CameraExtrinsic(), Pose(T_w_b), t_capture)
    estimate = StateEstimate(t_h - 0.05, committed.evaluate(t_h - 0.05)[:9], np.eye(9) * 1e-4)
    return committed, lifted, estimate, t_h, float(start[0] + stop_m)


def test_the_planner_refuses_the_needless_reversal_and_the_peers_policies_fly_it():
    """A whole handoff: the vehicle brakes from 1 m/s to rest; the proposal (captured at 2 s)
    stops 0.3 m behind where the vehicle is at t_h, a model's disagreement about the stop. Ours
    refuses it with its reason; replace-at-arrival takes it and turns back."""
    from diffwam_exec.record.flight_quality import reversal_episodes
    from diffwam_exec.planning.handoff_config import REVERSAL

    committed, lifted, estimate, t_h, stop_north_m = braking_to_a_stop_a_little_behind()
    assert np.allclose(lifted.p_w_bk[-1, :2], [stop_north_m, 0.0], atol=1e-6)  # north, along the flight
    model = TrackingModel.second_order()
    ours = plan_handoff(committed, 3, 3, lifted, t_h, estimate, model, HandoffConfig())
    assert not ours.accepted and ours.reason == REVERSAL and "where the committed plan does not" in ours.detail
    replace = plan_handoff(committed, 3, 3, lifted, t_h, estimate, model, HandoffConfig(policy="replace"))
    assert replace.accepted, replace.detail
    times = np.arange(t_h - 1.0, t_h + 2.5, 0.02)
    flown = np.concatenate([committed.evaluate_many(times[times < t_h]),
                            replace.reference.evaluate_many(times[times >= t_h])])
    assert reversal_episodes(times, flown[:, 3:6])  # what ours refused: it turns back


def test_a_stop_a_little_behind_within_a_stage_is_flown_to_the_committed_stop_without_turning_back():
    """The handoff of the test above, within one mission stage (the committed plan's proposal is
    the previous one): the proposal's stop, 0.3 m behind the vehicle at t_h, is moved up to where
    the committed plan stops, and the plan is accepted. It brakes to rest there, never turning
    back. Before: refused as a needless reversal at best, or flown back to (the corners of the
    square and the landings with model-like proposals)."""
    from diffwam_exec.record.flight_quality import reversal_episodes

    committed, lifted, estimate, t_h, stop_north_m = braking_to_a_stop_a_little_behind()
    plan = plan_handoff(committed, 3, 3, lifted, t_h, estimate, TrackingModel.second_order(), HandoffConfig(),
                        previous_proposal=committed)
    assert plan.accepted, plan.detail
    committed_stop = committed.evaluate(committed.expiry_s)[0]
    assert plan.stop_moved_m == pytest.approx(committed_stop - stop_north_m, abs=0.02)
    times = np.arange(t_h - 1.0, plan.reference.expiry_s, 0.02)
    flown = np.concatenate([committed.evaluate_many(times[times < t_h]), plan.reference.evaluate_many(times[times >= t_h])])
    assert reversal_episodes(times, flown[:, 3:6]) == []
    assert np.all(flown[:, 3] >= -0.05)  # never back south beyond a creep
    assert flown[-1, 0] == pytest.approx(committed_stop, abs=0.05)
    # Without the rule the same handoff is refused as a needless reversal.
    off = plan_handoff(committed, 3, 3, lifted, t_h, estimate, TrackingModel.second_order(),
                       HandoffConfig(stop_pullback_m=0.0), previous_proposal=committed)
    assert not off.accepted and off.reason == "reversal"


def test_a_vehicle_behind_the_proposals_timing_delays_the_proposal_instead_of_surging_to_catch_up():
    """The vehicle flew on north at 1 m/s for 1.2 s after the capture, while the proposal (1 m/s
    too) turned right on a 2 m radius from the capture pose, as an orbit's first proposal does
    when the pass hands over. Keeping the proposal's timing makes the transition catch up: 1.55
    m/s, 55 % over the proposal's speed (the demo's orbit entry surged to 2 m/s). Transitions that
    may also delay the proposal (``delay_offsets_s``, the default) take their time instead:
    slower, and a third of the integral of |j|^2."""
    committed = straight_committed(1.0)
    T_w_b = np.eye(4)
    T_w_b[:3, 3] = committed.evaluate(2.0)[:3]
    lifted = lift_proposal(Proposal(arc_proposal(1.0, 0.5)), CameraExtrinsic(), Pose(T_w_b), 2.0)
    t_h = 3.2
    estimate = StateEstimate(t_h - 0.05, committed.evaluate(t_h - 0.05)[:9], np.eye(9) * 1e-4)
    flown = {}
    for name, delays in (("keeping its timing", ()), ("delayed", (0.4, 0.8, 1.2))):
        plan = plan_handoff(committed, 1, 1, lifted, t_h, estimate, TrackingModel.second_order(),
                            HandoffConfig(delay_offsets_s=delays, terminal_tail=False))
        assert plan.accepted, plan.detail
        assert max(max(v) for v in plan.residuals.values()) <= 1e-9  # continuity at t_h and the connection
        t = np.arange(t_h, plan.reference.expiry_s, 0.01)
        samples = plan.reference.evaluate_many(t)
        flown[name] = (plan.timing_shift_s, float(np.max(np.linalg.norm(samples[:, 3:5], axis=1))),
                       float(np.sum(samples[:, 9:12] ** 2) * 0.01))
    shift, peak, jerk = flown["keeping its timing"]
    assert shift == 0.0 and peak > 1.4  # the premise: it surges
    shift, peak_delayed, jerk_delayed = flown["delayed"]
    assert shift > 0.3 and peak_delayed < peak - 0.2 and jerk_delayed < 0.4 * jerk, flown


def hover_committed(t1: float = 10.0) -> Reference:
    """At rest 10 m up at the origin over [0, t1] s."""
    t = np.linspace(0.0, t1, 11)
    return Reference.cubic_spline(t, np.column_stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, -10.0)]),
                                  np.zeros_like(t))


def in_place_proposal(yaw_rate: float = 0.3) -> np.ndarray:
    """A camera turning right on the spot at ``yaw_rate`` (camera frame)."""
    poses = arc_proposal(1.0, yaw_rate)
    poses[:, :3, 3] = 0.0
    return poses


def launch_from_rest(config: HandoffConfig, proposal_poses: np.ndarray | None = None):
    """The vehicle hovers; the proposal, captured at 2.0 s, flies forward at 1 m/s from its first
    pose (as the scripted source's legs do); the handoff is at 3.2 s."""
    committed = hover_committed()
    T_w_b = np.eye(4)
    T_w_b[:3, 3] = committed.evaluate(2.0)[:3]
    poses = arc_proposal(1.0, 1e-3) if proposal_poses is None else proposal_poses
    lifted = lift_proposal(Proposal(poses), CameraExtrinsic(), Pose(T_w_b), 2.0)
    t_h = 3.2
    estimate = StateEstimate(t_h - 0.05, committed.evaluate(t_h - 0.05)[:9], np.eye(9) * 1e-4)
    plan = plan_handoff(committed, 1, 1, lifted, t_h, estimate, TrackingModel.second_order(), config)
    assert plan.accepted, plan.detail
    assert max(max(v) for v in plan.residuals.values()) <= 1e-9  # continuity at t_h and the connection
    t = np.arange(t_h, plan.reference.expiry_s, 0.01)
    samples = plan.reference.evaluate_many(t)
    return (plan.timing_shift_s, float(np.max(np.linalg.norm(samples[:, 3:5], axis=1))),
            float(np.sum(samples[:, 9:12] ** 2) * 0.01))


def test_a_launch_from_rest_takes_its_time_instead_of_surging_to_the_proposals_timing():
    """The square's legs: from a hover into a proposal that flies 1 m/s from its capture 1.2 s
    ago. With its timing kept as dear as at cruise and delays of at most 1.2 s, the launch
    overshoots to 1.51 m/s to catch up (the square's perfect flight: 0 -> 1.4 -> 0.7 m/s on every
    leg). The default (the timing cost scaled by the vehicle's speed, the launch delays) delays
    the proposal by 2.4 s and reaches the proposal's 1.00 m/s, with a ninth of the integral of
    |j|^2 (0.72 against 8.0 m^2/s^5)."""
    old = HandoffConfig(launch_delay_offsets_s=(), timing_speed_m_s=0.0, terminal_tail=False)
    shift, peak, jerk = launch_from_rest(old)
    assert shift <= 1.2 + 1e-9 and peak > 1.4, (shift, peak, jerk)  # the premise: it surges
    shift_now, peak_now, jerk_now = launch_from_rest(HandoffConfig(terminal_tail=False))
    assert shift_now >= 1.8 - 1e-9 and peak_now <= 1.05 and jerk_now < 0.25 * jerk, (shift_now, peak_now, jerk_now, jerk)


def test_the_timing_cost_scales_with_the_speed_and_the_launch_delays_are_for_a_moving_proposal_from_rest():
    from diffwam_exec.planning.handoff import _timing_terms
    from diffwam_exec.planning.reversal import MotionAtHandoff

    config = HandoffConfig()
    hover = MotionAtHandoff.of(hover_committed(), 3.2)
    half = MotionAtHandoff.of(straight_committed(0.5), 3.2)
    fast = MotionAtHandoff.of(straight_committed(1.5), 3.2)
    T_w_b = np.eye(4)
    moving = lift_proposal(Proposal(arc_proposal(1.0, 1e-3)), CameraExtrinsic(), Pose(T_w_b), 2.0)
    turning = lift_proposal(Proposal(in_place_proposal()), CameraExtrinsic(), Pose(T_w_b), 2.0)
    launch = config.delay_offsets_s + config.launch_delay_offsets_s
    assert _timing_terms(hover, moving, config) == (0.0, launch)
    assert _timing_terms(half, moving, config) == (pytest.approx(config.timing_weight * 0.25), config.delay_offsets_s)
    assert _timing_terms(fast, moving, config) == (config.timing_weight, config.delay_offsets_s)
    # A turn in place: slowing it costs time and saves no jerk.
    assert _timing_terms(hover, turning, config) == (config.timing_weight, config.delay_offsets_s)
    off = HandoffConfig(timing_speed_m_s=0.0)
    assert _timing_terms(half, moving, off) == (off.timing_weight, off.delay_offsets_s)


def cruise_then_stop_proposal(speed: float = 1.0, cruise_m: float = 1.5, decel_m_s2: float = 0.5) -> np.ndarray:
    """A camera flying forward at ``speed``, then braking at a constant ``decel_m_s2`` to rest
    and staying there: the scripted source's leg end, an acceleration step where it stops."""
    delta = np.linspace(0.0, 5.0, 39)
    t_brake, t_stop = cruise_m / speed, cruise_m / speed + speed / decel_m_s2
    tau = np.clip(delta - t_brake, 0.0, t_stop - t_brake)
    z = speed * np.minimum(delta, t_brake) + speed * tau - 0.5 * decel_m_s2 * tau**2
    poses = np.repeat(np.eye(4)[None], 39, axis=0)
    poses[:, 2, 3] = z
    return poses


def test_a_join_just_before_a_proposals_stop_counts_the_stop_and_smooths_it():
    """The vehicle flies north at 1 m/s; the proposal brakes to rest 1.5 m on, ending in an
    acceleration step (-0.5 to 0 m/s^2, the scripted leg's end: 1.9 m^2/s^5 of jerk energy at
    every corner of the square's perfect flight). Judged on the transition alone, a short join
    won (sample 24, 1.96 s) and the plan flew the step as it is: 2.95 m^2/s^5, |j| up to 4.4
    m/s^3. With the stop's own jerk in the candidate cost (``stop_jerk_weight``), the transition
    reaches past it (sample 31, 2.88 s): 0.58 m^2/s^5, |j| up to 1.05 m/s^3."""
    committed = straight_committed(1.0)
    T_w_b = np.eye(4)
    T_w_b[:3, 3] = committed.evaluate(2.0)[:3]
    lifted = lift_proposal(Proposal(cruise_then_stop_proposal()), CameraExtrinsic(), Pose(T_w_b), 2.0)
    t_h = 3.2
    estimate = StateEstimate(t_h - 0.05, committed.evaluate(t_h - 0.05)[:9], np.eye(9) * 1e-4)
    flown = {}
    for name, weight in (("transition only", 0.0), ("stop counted", 1.0)):
        plan = plan_handoff(committed, 1, 1, lifted, t_h, estimate, TrackingModel.second_order(),
                            HandoffConfig(stop_jerk_weight=weight))
        assert plan.accepted, plan.detail
        assert max(max(v) for v in plan.residuals.values()) <= 1e-9
        t = np.arange(t_h, plan.reference.expiry_s, 0.01)
        samples = plan.reference.evaluate_many(t)
        jerk = np.linalg.norm(samples[:, 9:12], axis=1)
        flown[name] = (float(np.sum(jerk**2) * 0.01), float(np.max(jerk)), float(np.linalg.norm(samples[-1, 3:6])))
    energy, peak, end_speed = flown["transition only"]
    assert peak > 2.0, flown  # the premise: the step, flown as it is
    energy_now, peak_now, end_speed_now = flown["stop counted"]
    assert energy_now < 0.5 * energy and peak_now < 0.5 * peak and end_speed_now < 1e-6, flown


def test_the_stop_cost_counts_only_a_proposal_at_rest_by_the_horizons_end():
    from diffwam_exec.planning.handoff import _stop_jerk_energy

    T_w_b = np.eye(4)
    stopping = reference_from_lifted_proposal(
        lift_proposal(Proposal(cruise_then_stop_proposal()), CameraExtrinsic(), Pose(T_w_b), 0.0))
    cruising = reference_from_lifted_proposal(
        lift_proposal(Proposal(arc_proposal(1.0, 1e-3)), CameraExtrinsic(), Pose(T_w_b), 0.0))
    t = np.arange(0.5, 4.5, 1e-4)
    dense = np.sum(np.linalg.norm(stopping.evaluate_many(t)[:, 9:12], axis=1) ** 2) * 1e-4
    assert _stop_jerk_energy(stopping, 0.5, 4.5, 0.2) == pytest.approx(dense, rel=1e-3)  # at rest from 3.5 s
    assert _stop_jerk_energy(stopping, 0.5, 2.5, 0.2) == 0.0   # still braking at the horizon's end
    assert _stop_jerk_energy(cruising, 0.5, 4.5, 0.2) == 0.0   # never at rest
    assert _stop_jerk_energy(stopping, 4.5, 4.5, 0.2) == 0.0   # an empty window
