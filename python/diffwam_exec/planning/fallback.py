"""The validated fallback (brake and hold) and ruckig's lower bound on transition durations.

Both come from ruckig (time-optimal, jerk-limited, per-axis box limits of ``MotionLimits``) in 4
degrees of freedom: north, east, down (m, NED) and unwrapped yaw (rad). Times are seconds on the
executor's clock.

* ``brake_and_hold``: from the current reference state, ruckig's velocity interface to zero
  velocity and acceleration, then a hover (constant position and yaw). The brake duration is the
  reserve R the scheduler keeps; ``reserve_s`` gives it without building the reference.
* ``minimum_duration``: the shortest synchronized state-to-state transition under the same
  limits, so that no transition duration below what is physically possible is tried.

The brake is written into a ``Reference`` exactly, not fitted: ruckig's profiles have piecewise
constant jerk, so every axis is piecewise cubic between the union of the axes' phase boundaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ruckig

from diffwam_exec.checks import real_scalar, real_vector
from diffwam_exec.core import SAMPLE, Reference
from diffwam_exec.errors import InternalError, InvalidArgumentError
from diffwam_exec.planning.limits import MotionLimits

DOFS = 4
"""north, east, down, yaw: the order of ``MotionLimits.velocity`` and of a reference's axes."""

LIMIT_CHECK_STEP_S = 0.005
"""Spacing of the dense limit check of a brake (s); the knots are checked as well."""
LIMIT_RELATIVE_SLACK = 1e-9
"""Relative slack of the limit check: ruckig's profiles touch their limits up to rounding."""
CONTINUITY_TOLERANCE = 1e-9
"""Largest mismatch of p, v, a (and yaw, yaw rate) at the start and end of a plan, relative to
max(1, |value|) in its unit (m, m/s, m/s^2, rad, rad/s)."""
MIN_SEGMENT_S = 1e-12
"""Phase boundaries of different axes closer than this (s) share one knot. A phase that short
changes the acceleration by at most 2 j_max x 1e-12 (2e-11 m/s^2 at 10 m/s^3) inside its
segment; the next segment is again ruckig's own piece, so nothing accumulates."""


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` wrapped to (-pi, pi], as the core wraps a sample's yaw."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return wrapped + 2.0 * math.pi if wrapped <= -math.pi else wrapped


def _check_limits(limits) -> None:
    if not isinstance(limits, MotionLimits):
        raise InvalidArgumentError(f"limits: expected a MotionLimits, got {type(limits).__name__}")


@dataclass(frozen=True)
class MotionState:
    """A reference state: NED position (m), velocity (m/s), acceleration (m/s^2), each (3,), and
    yaw (rad, any representative: unwrapped is kept as given), yaw rate (rad/s) and yaw
    acceleration (rad/s^2). Arrays are stored as read-only float64 copies."""

    p_ned: np.ndarray
    v_ned: np.ndarray
    a_ned: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float
    yaw_acceleration_rad_s2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p_ned", "v_ned", "a_ned"):
            object.__setattr__(self, name, real_vector(name, getattr(self, name)))
        for name in ("yaw_rad", "yaw_rate_rad_s", "yaw_acceleration_rad_s2"):
            object.__setattr__(self, name, real_scalar(name, getattr(self, name)))

    @classmethod
    def from_reference(cls, reference: Reference, t_s: float) -> MotionState:
        """The state of ``reference`` at ``t_s`` (inside its span, else ``OutOfRangeError``).

        Position, velocity, acceleration and yaw rate are the core's sample. Yaw and yaw
        acceleration are not all in a sample (it wraps yaw and has no yaw acceleration), so they
        come from the core's yaw polynomial itself (``axis_derivatives``): the unwrapped yaw keeps
        a fallback continuous with the reference it leaves.
        """
        t_s = real_scalar("t_s", t_s)
        sample = reference.evaluate(t_s)  # also checks the span
        yaw = reference.axis_derivatives(t_s, 3)  # unwrapped yaw, rate, acceleration, jerk
        return cls(sample[SAMPLE.p], sample[SAMPLE.v], sample[SAMPLE.a], float(yaw[0]), float(sample[SAMPLE.yaw_rate]), float(yaw[2]))

    def position(self) -> np.ndarray:
        """(4,): north, east, down (m), yaw (rad)."""
        return np.array([*self.p_ned, self.yaw_rad])

    def velocity(self) -> np.ndarray:
        """(4,): north, east, down (m/s), yaw rate (rad/s)."""
        return np.array([*self.v_ned, self.yaw_rate_rad_s])

    def acceleration(self) -> np.ndarray:
        """(4,): north, east, down (m/s^2), yaw acceleration (rad/s^2)."""
        return np.array([*self.a_ned, self.yaw_acceleration_rad_s2])


@dataclass(frozen=True)
class FallbackPlan:
    """Brake, then hover.

    ``reference``: the brake on [``t_start_s``, ``t_rest_s``] then the hold until its expiry;
    ``brake_duration_s``: ruckig's time to rest, the reserve R; ``t_rest_s`` = ``t_start_s`` +
    ``brake_duration_s`` rounded to the clock (``t_start_s`` for a brake under
    ``MIN_SEGMENT_S``, a state already at rest);
    ``hold_position_ned`` (3,) (m) and ``hold_yaw_rad`` (unwrapped, continuing the state's yaw):
    where the vehicle hovers.
    """

    reference: Reference
    t_start_s: float
    brake_duration_s: float
    t_rest_s: float
    hold_position_ned: np.ndarray
    hold_yaw_rad: float


def _calculate(inp: ruckig.InputParameter) -> ruckig.Trajectory:
    trajectory = ruckig.Trajectory(DOFS)
    try:
        result = ruckig.Ruckig(DOFS).calculate(inp, trajectory)
    except ruckig.RuckigError as error:  # the Python binding raises for invalid input
        raise InvalidArgumentError(f"ruckig rejected the input: {str(error).strip()}") from error
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise InternalError(f"ruckig failed: {result}")
    return trajectory


def _set_limits(inp: ruckig.InputParameter, limits: MotionLimits) -> None:
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()


def _input_from(state: MotionState, interface, limits: MotionLimits) -> ruckig.InputParameter:
    """ruckig input for the 4 DOFs starting at ``state``, each DOF time-optimal on its own."""
    inp = ruckig.InputParameter(DOFS)
    inp.control_interface = interface
    inp.synchronization = ruckig.Synchronization.No
    inp.current_position = state.position().tolist()
    inp.current_velocity = state.velocity().tolist()
    inp.current_acceleration = state.acceleration().tolist()
    _set_limits(inp, limits)
    return inp


def minimum_duration(start: MotionState, target: MotionState, limits: MotionLimits) -> float:
    """A lower bound (s) on any motion from ``start`` to ``target`` (position, velocity and
    acceleration of all 4 DOFs) within the limits: the slowest axis's own time-optimal,
    jerk-limited duration (ruckig, ``Synchronization.No``). A synchronized profile
    (``Synchronization.Time``) is not a lower bound: with non-zero target velocities some
    durations are blocked for an axis, so ruckig's synchronized duration can jump past durations
    that other motions (a transition polynomial) still achieve.

    The target yaw is taken at its equivalent angle nearest to ``start.yaw_rad``: the short way.
    A target state beyond the limits (ruckig: "exceeds its maximum velocity limit") raises
    ``InvalidArgumentError`` with ruckig's text; a failed calculation raises ``InternalError``.
    """
    _check_limits(limits)
    for name, state in (("start", start), ("target", target)):
        if not isinstance(state, MotionState):
            raise InvalidArgumentError(f"{name}: expected a MotionState, got {type(state).__name__}")
    target_position = target.position()
    target_position[3] = start.yaw_rad + wrap_angle(target.yaw_rad - start.yaw_rad)
    inp = _input_from(start, ruckig.ControlInterface.Position, limits)
    inp.target_position = target_position.tolist()
    inp.target_velocity = target.velocity().tolist()
    inp.target_acceleration = target.acceleration().tolist()
    return float(_calculate(inp).duration)


def _brake_trajectory(state: MotionState, limits: MotionLimits) -> ruckig.Trajectory:
    _check_limits(limits)
    if not isinstance(state, MotionState):
        raise InvalidArgumentError(f"state: expected a MotionState, got {type(state).__name__}")
    inp = _input_from(state, ruckig.ControlInterface.Velocity, limits)
    inp.target_velocity = [0.0] * DOFS
    inp.target_acceleration = [0.0] * DOFS
    return _calculate(inp)


def reserve_s(state: MotionState, limits: MotionLimits) -> float:
    """The reserve R (s): how long ``brake_and_hold`` from ``state`` takes to come to rest, for
    the scheduler's admission test (the same ruckig calculation, without the reference)."""
    return float(_brake_trajectory(state, limits).duration)


@dataclass(frozen=True)
class _Phase:
    """A constant-jerk piece of one DOF: from ``start_s`` (relative to the brake's start) on,
    p, v, a at its start and its jerk j."""

    start_s: float
    p: float
    v: float
    a: float
    j: float


def _phases(profile) -> list[_Phase]:
    """The constant-jerk pieces of a ruckig profile with positive duration, in order, read as
    ruckig's ``Trajectory.at_time`` reads them: up to 2 phases of the brake pre-trajectory (ruckig
    adds one when the initial state is beyond the limits), the 7 phases of the profile, then
    constant acceleration from its final state (jerk 0) for as long as other DOFs take."""
    brake = profile.brake
    phases = [_Phase(start, brake.p[i], brake.v[i], brake.a[i], brake.j[i])
              for i, start in enumerate((0.0, brake.t[0])) if brake.duration > 0 and brake.t[i] > 0]
    start = brake.duration  # 0 without a brake pre-trajectory
    for i in range(7):
        if profile.t[i] > 0:
            phases.append(_Phase(start, profile.p[i], profile.v[i], profile.a[i], profile.j[i]))
        start += profile.t[i]
    phases.append(_Phase(start, profile.p[7], profile.v[7], profile.a[7], 0.0))
    return phases


def _state_at(phases: list[_Phase], tau_s: float, within_s: float) -> tuple[float, float, float, float]:
    """(p, v, a, j) of one DOF at ``tau_s`` after the brake's start on the polynomial of the piece
    that holds ``within_s``, integrated like ruckig's ``integrate`` from the piece's start.

    Knots are rounded to the clock, so a segment's start can lie a hair outside the piece that
    covers the segment: the piece's own polynomial, extended there, keeps every segment exactly
    one of ruckig's pieces (what a neighbouring piece would give instead differs by j x rounding
    in acceleration, an error a long segment would integrate)."""
    phase = phases[0]
    for candidate in phases:
        if candidate.start_s <= within_s:
            phase = candidate
    t = tau_s - phase.start_s
    return (phase.p + t * (phase.v + t * (phase.a / 2 + t * phase.j / 6)),
            phase.v + t * (phase.a + t * phase.j / 2),
            phase.a + t * phase.j,
            phase.j)


def _knots(t_s: float, boundaries_s: np.ndarray, duration_s: float) -> np.ndarray:
    """Absolute knots (s) from t_s through the boundaries (s after t_s) to t_s + duration_s,
    strictly increasing: boundaries closer than ``MIN_SEGMENT_S`` merge (the clock's rounding of
    t_s + boundary included). A brake shorter than that is no segment: the knots are [t_s]."""
    knots = [t_s]
    end = t_s + duration_s
    for knot in np.sort(t_s + boundaries_s):
        if knot - knots[-1] >= MIN_SEGMENT_S and end - knot >= MIN_SEGMENT_S:
            knots.append(knot)
    if end - knots[-1] >= MIN_SEGMENT_S:
        knots.append(end)
    return np.array(knots)


def _violations(name: str, values: np.ndarray, bound: np.ndarray, rounding: np.ndarray) -> list[str]:
    """Messages for the DOFs of ``values`` (n, d) beyond ``bound`` (d,) with relative slack and
    the clock's ``rounding`` (d,)."""
    excess = np.abs(values) - bound * (1.0 + LIMIT_RELATIVE_SLACK) - rounding
    return [f"|{name}[{dof}]| reaches {np.max(np.abs(values[:, dof])):.12g} > {bound[dof]:.12g}"
            for dof in range(values.shape[1]) if np.max(excess[:, dof]) > 0]


def _close(actual: np.ndarray, expected: np.ndarray) -> bool:
    return bool(np.all(np.abs(actual - expected) <= CONTINUITY_TOLERANCE * np.maximum(1.0, np.abs(expected))))


def _brake_bounds(state: MotionState, limits: MotionLimits) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration bounds (4,) a brake from ``state`` can keep: the limits, or
    what the state forces beyond them. |a0| cannot drop faster than j_max, and the velocity
    keeps growing while a0 pushes it: it peaks at v0 + a0 |a0| / (2 j_max)."""
    v0, a0, jerk = state.velocity(), state.acceleration(), limits.jerk
    peak = np.abs(v0 + a0 * np.abs(a0) / (2.0 * jerk))
    return (np.maximum.reduce([limits.velocity, np.abs(v0), peak]),
            np.maximum(limits.acceleration, np.abs(a0)))


def _validate(plan: FallbackPlan, state: MotionState, limits: MotionLimits) -> None:
    """Raise ``InternalError`` unless ``plan`` starts on ``state``, is continuous in p, v, a at
    every knot, ends at rest and holds, and stays within the limits (or what ``state`` forces
    beyond them) when sampled densely."""
    reference = plan.reference
    problems = []
    first = reference.evaluate(plan.t_start_s)
    if not (_close(first[0:9], np.concatenate([state.p_ned, state.v_ned, state.a_ned]))
            and _close(np.array([wrap_angle(first[SAMPLE.yaw] - state.yaw_rad), first[SAMPLE.yaw_rate]]),
                       np.array([0.0, state.yaw_rate_rad_s]))):
        problems.append(f"it does not start on the state: sample {first.tolist()}")
    hold = np.concatenate([plan.hold_position_ned, np.zeros(9)])
    for t in (plan.t_rest_s, reference.expiry_s):
        sample = reference.evaluate(t)
        if not (_close(sample[0:12], hold) and _close(np.array([wrap_angle(sample[SAMPLE.yaw] - plan.hold_yaw_rad),
                                                                 sample[SAMPLE.yaw_rate]]), np.zeros(2))):
            problems.append(f"it is not at rest at the hold at t = {t!r} s: sample {sample.tolist()}")
    knots, coefficients = reference.polynomials()
    v_bound, a_bound = _brake_bounds(state, limits)
    # A knot is t_s + boundary rounded to the clock's resolution delta, so a jerk switch moves by
    # up to delta: jumps of up to 2 delta (v, a, j)_max in (p, v, a), and as much beyond the v
    # and a limits, are the representation's, not the brake's (2e-9 m/s^2 at t = 1e7 s, below
    # 1e-13 up to t = 1e3 s).
    delta = float(np.spacing(np.max(np.abs(knots))))
    rounding = 2.0 * delta * np.stack([v_bound, a_bound, limits.jerk])
    # Continuity at every knot, which a sample (the later segment's) cannot show: each segment's
    # p, v, a at its end against the next one's at its start.
    powers = np.arange(coefficients.shape[2])
    x_end = (knots[1:-1] - knots[:-2])[:, None, None] ** powers
    c = coefficients[:-1]
    ends = np.stack([np.sum(c * x_end, axis=2),
                     np.sum(c[:, :, 1:] * powers[1:] * x_end[:, :, :-1], axis=2),
                     np.sum(c[:, :, 2:] * powers[2:] * powers[1:-1] * x_end[:, :, :-2], axis=2)])
    starts = np.stack([coefficients[1:, :, 0], coefficients[1:, :, 1], 2.0 * coefficients[1:, :, 2]])
    allowed = CONTINUITY_TOLERANCE * np.maximum(1.0, np.abs(starts)) + rounding[:, None, :]
    if not np.all(np.abs(ends - starts) <= allowed):
        problems.append(f"p, v or a jump at a knot by up to {np.max(np.abs(ends - starts)):.3g}")
    times = np.union1d(np.arange(plan.t_start_s, plan.t_rest_s, LIMIT_CHECK_STEP_S), knots)
    samples = reference.evaluate_many(times)
    segments = np.minimum(np.searchsorted(knots, times, side="right") - 1, len(knots) - 2)
    x = times - knots[segments]
    yaw = coefficients[segments, 3, :]  # cubic: acceleration 2 c2 + 6 c3 x, jerk 6 c3
    yaw_acceleration = 2.0 * yaw[:, 2] + 6.0 * yaw[:, 3] * x
    problems += _violations("v", samples[:, [3, 4, 5, 13]], v_bound, rounding[1])
    problems += _violations("a", np.column_stack([samples[:, SAMPLE.a], yaw_acceleration]), a_bound, rounding[2])
    problems += _violations("j", np.column_stack([samples[:, SAMPLE.j], 6.0 * yaw[:, 3]]), limits.jerk, 0.0)
    if problems:
        raise InternalError("the brake-and-hold reference failed its validation: " + "; ".join(problems))


def brake_and_hold(state: MotionState, t_s: float, limits: MotionLimits, hold_s: float = 30.0) -> FallbackPlan:
    """The fallback from ``state`` at ``t_s`` (s): brake to rest, then hover for ``hold_s`` (s).

    The brake is ruckig's velocity interface to zero velocity and acceleration in all 4 DOFs,
    time-optimal and jerk-limited, with ``Synchronization.No``: every axis (and yaw) comes to
    rest as early as it can. Synchronizing (Time or Phase) would not shorten the brake, whose
    duration is the slowest axis's either way, but would stretch the other axes' brakes and
    with them, typically, their stopping distances; and it adds a synchronization calculation
    that can fail, which the last-resort path should not have. The price: the braking path is
    not a straight line when the axes stop at different times. An axis at rest before the
    others holds its position (ruckig's own continuation: constant state, jerk 0).

    The reference reproduces ruckig's trajectory exactly: one cubic per axis between the union
    of the axes' phase boundaries, each the polynomial of the ruckig phase it covers (p, v, a at
    its knot, the phase's jerk), then a hold segment of constant position and yaw (all
    derivatives 0). Knots are absolute times, rounded to the clock's resolution delta
    (1.9e-9 s at 1e7 s): a phase boundary moves by up to that much, nothing more.

    States beyond the limits: ruckig's velocity interface does not use the velocity limit, so
    a velocity beyond it is simply braked; an acceleration beyond its limit is first brought
    back within it at full jerk (ruckig's brake pre-trajectory). A velocity that the
    acceleration still increases peaks at v0 + a0 |a0| / (2 j_max) whatever the brake does;
    the validation then accepts that peak (and |a0|) as the bound, never more.

    Validated before it is returned, else ``InternalError``: it starts on ``state``, is
    continuous in p, v, a at every knot and ends at rest (p, v, a, yaw, yaw rate within
    ``CONTINUITY_TOLERANCE``), and |v|, |a|, |j| sampled every ``LIMIT_CHECK_STEP_S`` and at
    every knot stay within the limits (relative slack ``LIMIT_RELATIVE_SLACK``; plus, at the
    knots' rounding, 2 delta (a, j)_max on v and a, 2e-9 m/s^2 at 1e7 s). Bad input raises
    ``InvalidArgumentError``, ``InvalidSizeError`` or ``NonFiniteError``; ruckig's refusal
    ``InvalidArgumentError``, its failure ``InternalError``.
    """
    t_s = real_scalar("t_s", t_s)
    hold_s = real_scalar("hold_s", hold_s)
    if hold_s <= 0:
        raise InvalidArgumentError(f"hold_s must be > 0, got {hold_s}")
    trajectory = _brake_trajectory(state, limits)
    duration = float(trajectory.duration)
    (profiles,) = trajectory.profiles  # one section: no intermediate waypoints
    phases = [_phases(profile) for profile in profiles]
    boundaries = np.array([phase.start_s for dof in phases for phase in dof])
    knots = _knots(t_s, boundaries, duration)
    coefficients = np.zeros((len(knots), DOFS, 4))  # the brake's segments, then the hold
    for i in range(len(knots) - 1):
        tau = knots[i] - t_s  # the knot's own time: the clock's rounding of t_s + boundary included
        middle = 0.5 * (knots[i] + knots[i + 1]) - t_s  # inside the piece the segment covers
        for dof in range(DOFS):
            p, v, a, j = _state_at(phases[dof], tau, middle)
            coefficients[i, dof] = (p, v, a / 2.0, j / 6.0)
    # The hold starts where the last brake segment ends (at the start, for a brake of no segment).
    last = 0.5 * (knots[-2] + knots[-1]) - t_s if len(knots) > 1 else 0.0
    rest = np.array([_state_at(phases[dof], knots[-1] - t_s, last)[0] for dof in range(DOFS)])
    coefficients[-1, :, 0] = rest
    t_rest = float(knots[-1])
    plan = FallbackPlan(
        reference=Reference.from_polynomials(np.append(knots, t_rest + hold_s), coefficients),
        t_start_s=t_s,
        brake_duration_s=duration,
        t_rest_s=t_rest,
        hold_position_ned=rest[:3],  # ruckig's (north, east, down, yaw)
        hold_yaw_rad=float(rest[3]),
    )
    _validate(plan, state, limits)
    return plan
