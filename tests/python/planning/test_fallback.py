"""The brake-and-hold fallback and ruckig's minimum duration, against ruckig's own trajectories
(computed here, separately), closed-form jerk-limited profiles and the limits themselves."""

from __future__ import annotations

import math

import numpy as np
import pytest
import ruckig

from diffwam_exec.planning import fallback
from diffwam_exec.core import Reference
from diffwam_exec.errors import (
    InternalError,
    InvalidArgumentError,
    InvalidSizeError,
    NonFiniteError,
    OutOfRangeError,
)
from diffwam_exec.planning.fallback import MotionState, brake_and_hold, minimum_duration, reserve_s
from diffwam_exec.planning.limits import MotionLimits

LIMITS = MotionLimits()
T0_S = 100.0


def wrap(angle):
    return np.angle(np.exp(1j * np.asarray(angle)))


def ruckig_brake(state: MotionState, limits: MotionLimits) -> ruckig.Trajectory:
    """The brake as the fallback's docstring specifies it, set up here independently."""
    inp = ruckig.InputParameter(4)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.synchronization = ruckig.Synchronization.No
    inp.current_position = [*state.p_ned, state.yaw_rad]
    inp.current_velocity = [*state.v_ned, state.yaw_rate_rad_s]
    inp.current_acceleration = [*state.a_ned, state.yaw_acceleration_rad_s2]
    inp.target_velocity = [0.0] * 4
    inp.target_acceleration = [0.0] * 4
    inp.max_velocity = [*limits.max_velocity_m_s, limits.max_yaw_rate_rad_s]
    inp.max_acceleration = [*limits.max_acceleration_m_s2, limits.max_yaw_acceleration_rad_s2]
    inp.max_jerk = [*limits.max_jerk_m_s3, limits.max_yaw_jerk_rad_s3]
    trajectory = ruckig.Trajectory(4)
    assert ruckig.Ruckig(4).calculate(inp, trajectory) == ruckig.Result.Working
    return trajectory


def brakeable_state(rng) -> MotionState:
    """A random state within the limits from which a brake can stay within them:
    |v0 + a0 |a0| / (2 j)| <= v_max on every axis."""
    v_max, a_max, j_max = LIMITS.velocity, LIMITS.acceleration, LIMITS.jerk
    a0 = rng.uniform(-1, 1, 4) * a_max
    margin = v_max - a0**2 / (2 * j_max)
    v0 = rng.uniform(-1, 1, 4) * margin
    return MotionState(rng.uniform(-50, 50, 3), v0[:3], a0[:3], rng.uniform(-4, 4), v0[3], a0[3])


def at_time(trajectory, tau_s: float) -> np.ndarray:
    """(3, 4): ruckig's p, v, a of the 4 DOFs at tau_s."""
    return np.array(trajectory.at_time(tau_s))


def sample_rows(sample: np.ndarray) -> np.ndarray:
    """A core sample's p, v, a as (3, 4) with yaw (wrapped), yaw rate and NaN yaw acceleration."""
    return np.array([[*sample[0:3], sample[12]], [*sample[3:6], sample[13]], [*sample[6:9], np.nan]])


BRAKE_STATES = {
    "within limits": lambda rng: brakeable_state(rng),
    "beyond limits": lambda rng: MotionState(rng.uniform(-5, 5, 3), [8.0, -6.0, 3.5], [4.5, 1.0, -3.0], 1.0, 2.5, -4.0),
}


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("kind", BRAKE_STATES)
def test_reference_is_ruckigs_trajectory(kind, seed):
    rng = np.random.default_rng(seed)
    state = BRAKE_STATES[kind](rng)
    plan = brake_and_hold(state, T0_S, LIMITS)
    trajectory = ruckig_brake(state, LIMITS)
    assert trajectory.duration > 0.3  # a brake worth the name: several phases per axis
    tau = np.sort(rng.uniform(0, trajectory.duration, 500))
    samples = plan.reference.evaluate_many(T0_S + tau)
    h = 1e-5
    kinks = 0
    for tau_i, sample in zip(tau, samples):
        expected = at_time(trajectory, tau_i)
        actual = sample_rows(sample)
        np.testing.assert_allclose(actual[:, :3], expected[:, :3], rtol=0, atol=1e-9)
        assert abs(wrap(actual[0, 3] - expected[0, 3])) <= 1e-9
        assert abs(actual[1, 3] - expected[1, 3]) <= 1e-9
        # Jerk: ruckig's acceleration is piecewise linear, so a central difference is exact (up
        # to rounding) unless a phase boundary lies within h, where the one-sided ones disagree.
        a_minus, a_plus = at_time(trajectory, tau_i - h)[2, :3], at_time(trajectory, tau_i + h)[2, :3]
        backward, forward = (expected[2, :3] - a_minus) / h, (a_plus - expected[2, :3]) / h
        smooth = np.abs(forward - backward) < 1e-4
        kinks += np.count_nonzero(~smooth)
        np.testing.assert_allclose(sample[9:12][smooth], ((a_plus - a_minus) / (2 * h))[smooth], rtol=0, atol=1e-9)
    assert kinks < 10  # the jerk was compared almost everywhere


def test_a_late_clock_costs_only_its_resolution():
    """At t = 1e7 s (116 days of uptime) a knot is rounded by up to 1e-9 s: still validated, and
    ruckig's trajectory to within what that rounding allows (v_max x 1e-9 s in position)."""
    rng = np.random.default_rng(5)
    state = BRAKE_STATES["beyond limits"](rng)
    t0 = 1e7 + 0.123456789
    plan = brake_and_hold(state, t0, LIMITS)
    trajectory = ruckig_brake(state, LIMITS)
    times = t0 + np.sort(rng.uniform(0, trajectory.duration, 200))
    for t, sample in zip(times, plan.reference.evaluate_many(times)):
        np.testing.assert_allclose(sample_rows(sample)[:, :3], at_time(trajectory, t - t0)[:, :3], rtol=0, atol=1e-7)


@pytest.mark.parametrize("seed", range(3))
def test_starts_on_the_state_and_ends_at_rest_then_holds(seed):
    rng = np.random.default_rng(10 + seed)
    state = brakeable_state(rng)
    plan = brake_and_hold(state, T0_S, LIMITS, hold_s=12.0)
    trajectory = ruckig_brake(state, LIMITS)

    first = plan.reference.evaluate(T0_S)
    assert plan.reference.start_s == plan.t_start_s == T0_S
    np.testing.assert_allclose(first[0:9], np.concatenate([state.p_ned, state.v_ned, state.a_ned]), rtol=0, atol=1e-9)
    assert abs(wrap(first[12] - state.yaw_rad)) <= 1e-9 and abs(first[13] - state.yaw_rate_rad_s) <= 1e-9
    h = 1e-6  # yaw rate is quadratic: its forward difference is off by yaw jerk x h / 2
    yaw_acceleration = (plan.reference.evaluate(T0_S + h)[13] - first[13]) / h
    assert yaw_acceleration == pytest.approx(state.yaw_acceleration_rad_s2, abs=LIMITS.max_yaw_jerk_rad_s3 * h)

    assert plan.brake_duration_s == trajectory.duration
    assert reserve_s(state, LIMITS) == trajectory.duration
    assert plan.t_rest_s == pytest.approx(T0_S + trajectory.duration, abs=1e-12)
    assert plan.reference.expiry_s == pytest.approx(plan.t_rest_s + 12.0, abs=1e-12)
    rest = at_time(trajectory, trajectory.duration)
    np.testing.assert_allclose(plan.hold_position_ned, rest[0, :3], rtol=0, atol=1e-9)
    assert plan.hold_yaw_rad == pytest.approx(rest[0, 3], abs=1e-9)

    hover = plan.reference.evaluate_many(np.linspace(plan.t_rest_s, plan.reference.expiry_s, 50))
    assert np.all(hover[:, 0:3] == plan.hold_position_ned)  # exactly: a constant segment
    assert np.all(hover[:, 3:12] == 0.0) and np.all(hover[:, 13] == 0.0)
    assert np.all(hover[:, 12] == wrap(plan.hold_yaw_rad))
    # and the brake arrives there: just before t_rest it is at rest too
    before = plan.reference.evaluate(plan.t_rest_s - 1e-9)
    np.testing.assert_allclose(before[0:3], plan.hold_position_ned, rtol=0, atol=1e-9)
    np.testing.assert_allclose(before[3:9], 0.0, rtol=0, atol=1e-7)


def dense_brake(plan, step_s=1e-3):
    """Samples every ms over the brake, and the yaw acceleration by central difference."""
    t = np.arange(plan.t_start_s + step_s, plan.t_rest_s - step_s, step_s)
    h = 1e-6
    samples = plan.reference.evaluate_many(t)
    yaw_rate_plus = plan.reference.evaluate_many(t + h)[:, 13]
    yaw_rate_minus = plan.reference.evaluate_many(t - h)[:, 13]
    return samples, (yaw_rate_plus - yaw_rate_minus) / (2 * h)


@pytest.mark.parametrize("seed", range(6))
def test_limits_hold_densely(seed):
    rng = np.random.default_rng(20 + seed)
    state = brakeable_state(rng)
    plan = brake_and_hold(state, T0_S, LIMITS)
    samples, yaw_acceleration = dense_brake(plan)
    slack = 1 + 1e-9
    assert np.all(np.abs(samples[:, 3:6]) <= LIMITS.velocity[:3] * slack)
    assert np.all(np.abs(samples[:, 13]) <= LIMITS.max_yaw_rate_rad_s * slack)
    assert np.all(np.abs(samples[:, 6:9]) <= LIMITS.acceleration[:3] * slack)
    assert np.all(np.abs(yaw_acceleration) <= LIMITS.max_yaw_acceleration_rad_s2 + 1e-6)
    assert np.all(np.abs(samples[:, 9:12]) <= LIMITS.jerk[:3] * slack)


def test_a_state_beyond_the_limits_is_braked_without_growing():
    """ruckig's velocity interface brakes a velocity beyond its limit (a0 = 0: |v| only falls)
    and first brings an acceleration beyond its limit back at full jerk."""
    state = MotionState([0, 0, 0], [9.0, 0.5, 0.0], [0.0, 5.0, -4.0], 0.0, 3.0, 0.0)
    plan = brake_and_hold(state, T0_S, LIMITS)
    samples, _ = dense_brake(plan)
    assert np.all(np.abs(samples[:, 3]) <= 9.0) and np.all(np.diff(np.abs(samples[:, 3])) <= 1e-12)
    assert np.all(np.abs(samples[:, 13]) <= 3.0)
    assert np.all(np.abs(samples[:, 7]) <= 5.0) and np.all(np.abs(samples[:, 8]) <= 4.0)
    assert np.all(np.abs(samples[:, 9:12]) <= LIMITS.jerk[:3] * (1 + 1e-9))
    # within 0.2 s (2 / 10 m/s^3) the east acceleration is back within its 3 m/s^2
    late = plan.reference.evaluate_many(np.arange(T0_S + 0.2 + 1e-9, plan.t_rest_s, 1e-3))
    assert np.all(np.abs(late[:, 7]) <= LIMITS.max_acceleration_m_s2[1] * (1 + 1e-9))
    assert np.all(plan.reference.evaluate(plan.t_rest_s)[3:12] == 0.0)


@pytest.mark.parametrize(
    ("v0", "expected_s"),
    [
        (0.5, 2 * math.sqrt(0.5 / 10.0)),  # v0 <= a_max^2 / j_max = 0.9: jerk down, jerk up
        (4.0, 4.0 / 3.0 + 3.0 / 10.0),  # else: ramp to a_max, hold it, ramp back
    ],
)
def test_one_axis_brake_matches_the_closed_form(v0, expected_s):
    state = MotionState([1.0, 2.0, 3.0], [v0, 0, 0], [0, 0, 0], 0.5, 0.0)
    plan = brake_and_hold(state, T0_S, LIMITS)
    assert plan.brake_duration_s == pytest.approx(expected_s, rel=1e-12)
    # The velocity is point-symmetric about (T/2, v0/2): the stopping distance is v0 T / 2.
    np.testing.assert_allclose(plan.hold_position_ned, [1.0 + v0 * expected_s / 2, 2.0, 3.0], rtol=0, atol=1e-12)
    peak_deceleration = min(math.sqrt(v0 * 10.0), 3.0)
    middle = plan.reference.evaluate(T0_S + expected_s / 2)
    assert middle[6] == pytest.approx(-peak_deceleration, abs=1e-12)
    assert middle[4] == middle[5] == 0.0


def test_at_rest_the_plan_is_a_hover_from_now():
    state = MotionState([1.0, 2.0, -3.0], [0, 0, 0], [0, 0, 0], -2.0, 0.0)
    plan = brake_and_hold(state, T0_S, LIMITS, hold_s=5.0)
    assert plan.brake_duration_s == 0.0 and plan.t_rest_s == T0_S and reserve_s(state, LIMITS) == 0.0
    assert plan.reference.segment_count == 1 and plan.reference.expiry_s == T0_S + 5.0
    np.testing.assert_array_equal(plan.reference.evaluate(T0_S + 2.5)[0:3], [1.0, 2.0, -3.0])


def test_yaw_through_pi_stays_continuous_while_samples_wrap():
    state = MotionState([0, 0, 0], [0, 0, 0], [0, 0, 0], math.pi - 0.05, 1.4, 0.5)
    plan = brake_and_hold(state, T0_S, LIMITS)
    trajectory = ruckig_brake(state, LIMITS)
    t = np.linspace(T0_S, plan.reference.expiry_s, 2000)
    yaw = plan.reference.evaluate_many(t)[:, 12]
    assert np.all(yaw > -math.pi) and np.all(yaw <= math.pi)
    assert np.any(yaw < -math.pi / 2)  # it did turn through pi, and the sample wrapped
    # unwrapped, the samples are ruckig's continuous yaw through pi, and the hold continues it
    expected = [at_time(trajectory, tau)[0, 3] for tau in t - T0_S]
    np.testing.assert_allclose(np.unwrap(yaw), expected, rtol=0, atol=1e-9)
    assert plan.hold_yaw_rad > math.pi
    assert plan.hold_yaw_rad == pytest.approx(expected[-1], abs=1e-9)
    yaw_rate = plan.reference.evaluate_many(t)[:, 13]
    assert np.max(np.abs(np.diff(yaw_rate))) < LIMITS.max_yaw_acceleration_rad_s2 * (t[1] - t[0]) * 1.01


def test_state_from_a_reference_keeps_unwrapped_yaw_and_its_acceleration():
    coefficients = np.zeros((3, 4, 4))  # the state is read in the middle segment, x = 0.5 s in
    coefficients[:, :, 0] = [1.0, 0.0, -5.0, 3.0]
    coefficients[1, :, :] = [[1.0, 2.0, 0.5, 0.1], [0.0, -1.0, 0.0, 0.0], [-5.0, 0.0, 0.3, 0.0], [3.0, 0.5, 0.2, 0.05]]
    reference = Reference.from_polynomials([9.0, 10.0, 11.0, 12.0], coefficients)
    state = MotionState.from_reference(reference, 10.5)
    x = 0.5
    np.testing.assert_allclose(state.p_ned, [1 + 2 * x + 0.5 * x**2 + 0.1 * x**3, -x, -5 + 0.3 * x**2], atol=1e-14)
    np.testing.assert_allclose(state.v_ned, [2 + x + 0.3 * x**2, -1.0, 0.6 * x], atol=1e-14)
    np.testing.assert_allclose(state.a_ned, [1 + 0.6 * x, 0.0, 0.6], atol=1e-14)
    assert state.yaw_rad == pytest.approx(3.0 + 0.5 * x + 0.2 * x**2 + 0.05 * x**3, abs=1e-14)  # > pi: unwrapped
    assert state.yaw_rate_rad_s == pytest.approx(0.5 + 0.4 * x + 0.15 * x**2, abs=1e-14)
    assert state.yaw_acceleration_rad_s2 == pytest.approx(0.4 + 0.3 * x, abs=1e-14)
    with pytest.raises(OutOfRangeError):
        MotionState.from_reference(reference, 12.5)
    # the fallback leaves the reference continuously, in every derivative it has
    plan = brake_and_hold(state, 10.5, LIMITS)
    np.testing.assert_allclose(plan.reference.evaluate(10.5)[0:9], reference.evaluate(10.5)[0:9], rtol=0, atol=1e-12)


def rest(p, yaw=0.0) -> MotionState:
    return MotionState(p, [0, 0, 0], [0, 0, 0], yaw, 0.0)


def test_minimum_duration_rest_to_rest_with_only_the_jerk_limit_active():
    """Jerk +j, -j, +j for tau, 2 tau, tau: the peak velocity j tau^2 is reached at T / 2 after
    j tau^3 (tau^3 j / 6 + 5 tau^3 j / 6), so d = 2 j tau^3 and T = 4 tau = (32 d / j)^(1/3)."""
    limits = MotionLimits(max_velocity_m_s=(100.0, 100.0, 100.0), max_acceleration_m_s2=(100.0, 100.0, 100.0),
                          max_jerk_m_s3=(10.0, 8.0, 6.0))
    for axis, d in ((0, 1.0), (1, 2.5), (2, -0.7)):
        target = np.zeros(3)
        target[axis] = d
        expected = (32 * abs(d) / limits.max_jerk_m_s3[axis]) ** (1 / 3)
        assert minimum_duration(rest([0, 0, 0]), rest(target), limits) == pytest.approx(expected, rel=1e-9)
    # and the slowest axis sets the synchronized duration
    both = minimum_duration(rest([0, 0, 0]), rest([1.0, 2.5, 0.0]), limits)
    assert both == pytest.approx((32 * 2.5 / 8.0) ** (1 / 3), rel=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_minimum_duration_is_symmetric_in_time_reversal(seed):
    """Flown backwards, a transition goes from the target to the start with v negated (a and the
    box limits unchanged): the same minimum duration."""
    rng = np.random.default_rng(30 + seed)
    start, target = brakeable_state(rng), brakeable_state(rng)

    def reversed_state(s):
        return MotionState(s.p_ned, -s.v_ned, s.a_ned, s.yaw_rad, -s.yaw_rate_rad_s, s.yaw_acceleration_rad_s2)

    forward = minimum_duration(start, target, LIMITS)
    backward = minimum_duration(reversed_state(target), reversed_state(start), LIMITS)
    assert forward > 0.5
    assert backward == pytest.approx(forward, rel=1e-6)
    assert minimum_duration(rest(start.p_ned), rest(target.p_ned), LIMITS) == pytest.approx(
        minimum_duration(rest(target.p_ned), rest(start.p_ned), LIMITS), rel=1e-9)


def test_minimum_duration_turns_the_short_way():
    # 0.2 rad, jerk-limited only (peak 2.2 rad/s^2 < 3, 0.46 rad/s < 1.5): T = (32 d / j)^(1/3)
    short = (32 * 0.2 / LIMITS.max_yaw_jerk_rad_s3) ** (1 / 3)
    for start, target in ((math.pi - 0.1, -math.pi + 0.1), (0.0, 2 * math.pi - 0.2), (0.1 + 6 * math.pi, 0.3)):
        duration = minimum_duration(rest([0, 0, 0], start), rest([0, 0, 0], target), LIMITS)
        assert duration == pytest.approx(short, rel=1e-9)


def test_minimum_duration_reports_ruckigs_refusal():
    target = MotionState([1, 0, 0], [9.0, 0, 0], [0, 0, 0], 0.0, 0.0)  # 9 m/s > 5 m/s north
    with pytest.raises(InvalidArgumentError, match="ruckig.*exceeds its maximum velocity"):
        minimum_duration(rest([0, 0, 0]), target, LIMITS)


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"p_ned": [0.0, np.nan, 0.0]}, NonFiniteError),
        ({"v_ned": [0.0, np.inf, 0.0]}, NonFiniteError),
        ({"a_ned": [0.0, 0.0]}, InvalidSizeError),
        ({"p_ned": np.zeros((1, 3))}, InvalidSizeError),
        ({"v_ned": [1j, 0, 0]}, InvalidArgumentError),
        ({"yaw_rad": np.nan}, NonFiniteError),
        ({"yaw_rate_rad_s": [0.0]}, InvalidArgumentError),
        ({"yaw_acceleration_rad_s2": True}, InvalidArgumentError),
    ],
)
def test_bad_states_raise_typed_errors(kwargs, error):
    fields = {"p_ned": [0, 0, 0], "v_ned": [0, 0, 0], "a_ned": [0, 0, 0], "yaw_rad": 0.0, "yaw_rate_rad_s": 0.0}
    with pytest.raises(error):
        MotionState(**{**fields, **kwargs})


def test_bad_arguments_raise_typed_errors():
    state = MotionState([0, 0, 0], [1.0, 0, 0], [0, 0, 0], 0.0, 0.0)
    with pytest.raises(InvalidArgumentError):
        brake_and_hold(state, T0_S, LIMITS, hold_s=-1.0)
    with pytest.raises(InvalidArgumentError):
        brake_and_hold(state, T0_S, LIMITS, hold_s=0.0)
    with pytest.raises(NonFiniteError):
        brake_and_hold(state, T0_S, LIMITS, hold_s=np.nan)
    with pytest.raises(NonFiniteError):
        brake_and_hold(state, np.nan, LIMITS)
    with pytest.raises(InvalidArgumentError):
        brake_and_hold(state, T0_S, {"max_velocity_m_s": (5, 5, 2)})
    with pytest.raises(InvalidArgumentError):
        reserve_s((0, 0, 0), LIMITS)
    with pytest.raises(InvalidArgumentError):
        minimum_duration(state, None, LIMITS)


def test_the_state_is_a_copy():
    v = np.array([1.0, 0.0, 0.0])
    state = MotionState([0, 0, 0], v, [0, 0, 0], 0.0, 0.0)
    v[0] = 100.0
    assert state.v_ned[0] == 1.0
    with pytest.raises(ValueError):
        state.v_ned[0] = 2.0


def test_validation_rejects_a_plan_beyond_the_limits(monkeypatch):
    """The validation is no formality: with bounds below what the brake uses it fails loudly."""
    state = MotionState([0, 0, 0], [4.0, 0, 0], [0, 0, 0], 0.0, 0.0)
    brake_and_hold(state, T0_S, LIMITS)  # fine with the true bounds
    half = lambda s, limits: (limits.velocity, 0.5 * limits.acceleration)  # noqa: E731
    monkeypatch.setattr(fallback, "_brake_bounds", half)
    with pytest.raises(InternalError, match=r"\|a\[0\]\| reaches 3 > 1.5"):
        brake_and_hold(state, T0_S, LIMITS)


def test_validation_rejects_a_discontinuous_plan(monkeypatch):
    state = MotionState([0, 0, 0], [4.0, -2.0, 1.0], [1.0, 0, 0], 0.0, 0.5)
    true_state_at = fallback._state_at

    def wrong_jerk(phases, tau_s, within_s):  # a 1 % error in every phase's jerk
        p, v, a, j = true_state_at(phases, tau_s, within_s)
        return p, v, a, 1.01 * j

    monkeypatch.setattr(fallback, "_state_at", wrong_jerk)
    with pytest.raises(InternalError, match="jump at a knot"):
        brake_and_hold(state, T0_S, LIMITS)


def test_limits_within_ardupilot_shaping_take_the_tighter_of_each_axis():
    from diffwam_exec.planning.limits import MotionLimits, within_ardupilot_shaping

    ours = MotionLimits()  # 5/5/2 m/s, 3/3/2 m/s^2, 10 m/s^3
    # ArduCopter SITL's defaults: 10 m/s, up 2.5 / down 1.5 m/s, 2.5 / 1 m/s^2, 5 m/s^3.
    arducopter = {"WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0, "WPNAV_ACCEL": 250.0,
                  "WPNAV_ACCEL_Z": 100.0, "PSC_JERK_XY": 5.0, "PSC_JERK_Z": 5.0}
    fitted = within_ardupilot_shaping(ours, arducopter, 0.9)
    assert fitted.max_velocity_m_s == (5.0, 5.0, 0.9 * 1.5)  # ours horizontally, the slower vertical one
    assert fitted.max_acceleration_m_s2 == pytest.approx((2.25, 2.25, 0.9))
    assert fitted.max_jerk_m_s3 == pytest.approx((4.5, 4.5, 4.5))
    assert fitted.max_yaw_rate_rad_s == ours.max_yaw_rate_rad_s
    # Missing or unusable parameters leave their limits alone; looser ones never loosen ours.
    assert within_ardupilot_shaping(ours, {}, 0.9) == ours
    assert within_ardupilot_shaping(ours, {"WPNAV_ACCEL": 0.0, "PSC_JERK_XY": 50.0}, 0.9) == ours
