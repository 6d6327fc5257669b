"""Continuous references and the state at the scheduled handoff (paper sec:formulation and
sec:handoff, "Scheduled-state prediction").

A proposal is 39 poses at nominal times t_n + delta_k; the executor flies a *reference*: a C2
function of absolute time built from the lifted body positions and yaws. The spline is a cubic
with not-a-knot end conditions:
  * C2 (continuous acceleration), the least the setpoint stream needs, through every sample;
  * not-a-knot invents no end condition: a natural spline would force zero acceleration at the
    capture time and at the horizon, a clamped one needs end velocities the proposal does not
    carry; not-a-knot reproduces any cubic motion exactly;
  * it is what scipy's CubicSpline does by default, an independent reference for the tests.
Overshoot bound (tested on square corners, Z and S turns flown at constant speed): the spline
stays within 0.12 x (speed x sample interval) of the polyline through the samples; measured
worst 0.114 (0.085 with the corner on a sample). At the DiffWAM spacing (5 s / 38) and 5 m/s
that is 8 cm.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from diffwam_exec import core
from diffwam_exec.core import SAMPLE, Reference
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.planning.lifting import LiftedProposal
from diffwam_exec.planning.limits import MAX_TRACKING_DELAY_S

AUTOPILOT_TRACKING: dict[str, dict] = {
    "ardupilot": {"delay_s": 0.046},
    "px4": {"delay_s": 0.30},
}
"""Per autopilot, the ``second_order`` arguments identified with tools/identify_tracking_model.py
on the three SITL flights of tests/python/sim/test_sitl_e2e.py each (square, demo killed mid-orbit,
demo; perfect proposals; ArduCopter V4.7.0-dev SITL, PX4 v1.14 SIH). Each vehicle follows its
setpoints late by a near constant time: 46 ms on ArduCopter (GUIDED's input shaping), 0.30 s on
PX4 SIH (its position loop). The loop fitted behind the delay predicted the vehicle no better
than the generic loop at any horizon from 0.05 to 1 s (PX4, position RMS at 0.5 s: 0.099 m
fitted, 0.099 generic, 0.085 generic + delay; at 1 s 0.206 / 0.220 / 0.160; ArduCopter within
3 mm of each other throughout), and ArduCopter's vertical fit ran to its bounds, so the generic
loop is kept and only the delay shipped. README, "Flying a real autopilot", has the command."""

SPLINE_OVERSHOOT_BOUND = 0.12
"""Largest distance of the reference from the samples' polyline, in units of the distance flown
between neighbouring samples, on sharp (90 degree) turns at constant speed."""


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one time: NED position (m), velocity (m/s), acceleration (m/s^2), jerk
    (m/s^3), yaw (rad, in (-pi, pi]) and yaw rate (rad/s)."""

    t_s: float
    p_ned: np.ndarray
    v_ned: np.ndarray
    a_ned: np.ndarray
    j_ned: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float

    @classmethod
    def from_array(cls, t_s: float, sample: np.ndarray) -> ReferenceSample:
        return cls(t_s, sample[SAMPLE.p], sample[SAMPLE.v], sample[SAMPLE.a], sample[SAMPLE.j], float(sample[SAMPLE.yaw]), float(sample[SAMPLE.yaw_rate]))


def sample_reference(reference: Reference, t_s: float) -> ReferenceSample:
    return ReferenceSample.from_array(t_s, reference.evaluate(t_s))


@dataclass(frozen=True)
class ContinuityTolerance:
    """Largest jumps a join of two references may have (m, m/s, m/s^2, rad, rad/s)."""

    position_m: float = 1e-6
    velocity_m_s: float = 1e-6
    acceleration_m_s2: float = 1e-6
    yaw_rad: float = 1e-6
    yaw_rate_rad_s: float = 1e-6


def concatenate(first: Reference, second: Reference, tolerance: ContinuityTolerance = ContinuityTolerance()) -> Reference:
    """``first`` then ``second`` (a transition, then the retained proposal part); a jump at the
    join raises ``DiscontinuityError`` saying which derivative jumps and by how much."""
    return Reference.concatenate(first, second, tolerance.position_m, tolerance.velocity_m_s,
                                 tolerance.acceleration_m_s2, tolerance.yaw_rad, tolerance.yaw_rate_rad_s)


def reference_from_lifted_proposal(lifted: LiftedProposal) -> Reference:
    """The C2 reference through the body positions and yaws at t_n + delta_k."""
    return Reference.cubic_spline(lifted.times_s, lifted.p_w_bk, lifted.yaw_ned_rad)


@dataclass(frozen=True)
class TrackingModel:
    """How the vehicle tracks a reference: per-axis (north, east, down) linear error dynamics
    de/dt = A e + (0, 0, w), e = (p - p_ref, v - v_ref, a - a_ref), w white jerk noise of PSD
    ``jerk_noise_psd`` (m^2/s^5).

    ``second_order`` builds the default family: a position loop of natural frequency omega and
    damping zeta whose commanded acceleration the vehicle reaches with a first-order lag; the
    defaults (2 rad/s, 0.8, 0.1 s; 3 rad/s, 0.9, 0.05 s vertically, no delay) are the built-in
    simulated vehicle's. ``delay_s`` is a pure delay in front of that loop: the vehicle follows
    the reference ``delay_s`` late, e = s - s_ref(t - delay_s) (a real autopilot's setpoint
    shaping and estimator latency). ``for_autopilot`` gives the models identified on the SITL
    flights; identify a vehicle of your own with ``tools/identify_tracking_model.py``.
    """

    error_dynamics: np.ndarray = field(repr=False)
    jerk_noise_psd: np.ndarray
    omega_rad_s: np.ndarray | None = None
    zeta: np.ndarray | None = None
    accel_lag_s: np.ndarray | None = None
    delay_s: float = 0.0

    @classmethod
    def second_order(cls, omega_rad_s=(2.0, 2.0, 3.0), zeta=(0.8, 0.8, 0.9), accel_lag_s=(0.1, 0.1, 0.05),
                     jerk_noise_psd=(0.5, 0.5, 0.5), delay_s: float = 0.0) -> TrackingModel:
        if not (np.isfinite(delay_s) and 0.0 <= delay_s <= MAX_TRACKING_DELAY_S):
            raise InvalidArgumentError(f"tracking delay {delay_s} s must be in [0, {MAX_TRACKING_DELAY_S}] s")
        A, q = core.tracking_model_second_order(omega_rad_s, zeta, accel_lag_s, jerk_noise_psd)
        as3 = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (3,)).copy()  # noqa: E731
        return cls(A, q, as3(omega_rad_s), as3(zeta), as3(accel_lag_s), float(delay_s))

    @classmethod
    def for_autopilot(cls, kind: str) -> TrackingModel:
        """The model identified for ``kind`` ("px4", "ardupilot"; "generic": ``second_order()``'s
        defaults). See ``AUTOPILOT_TRACKING`` for where the numbers come from."""
        if kind == "generic":
            return cls.second_order()
        if kind not in AUTOPILOT_TRACKING:
            raise InvalidArgumentError(f"no identified tracking model for autopilot {kind!r}; "
                                            f"known: generic, {', '.join(AUTOPILOT_TRACKING)}")
        return cls.second_order(**AUTOPILOT_TRACKING[kind])

    def led_by(self, lead_s: float) -> TrackingModel:
        """This model against the reference when the setpoints sent lead it by ``lead_s``
        (``mavlink.link.AutopilotLink.setpoint_lead_s``: p + lead v, v + lead a, the reference
        ``lead_s`` ahead to first order): the same loop, ``lead_s`` less delay (never below 0)."""
        if not (np.isfinite(lead_s) and 0.0 <= lead_s <= MAX_TRACKING_DELAY_S):
            raise InvalidArgumentError(f"setpoint lead {lead_s} s must be in [0, {MAX_TRACKING_DELAY_S}] s")
        return replace(self, delay_s=max(0.0, self.delay_s - float(lead_s)))

    def reference_time_s(self, t_s: float, committed: Reference) -> float:
        """The reference time the vehicle is following at ``t_s``: t_s - delay_s, not before the
        plan's start (before it, the plan's start state stands in for the older plans)."""
        return max(t_s - self.delay_s, committed.start_s)


def describe_tracking(model: TrackingModel) -> str:
    """One line: the model's parameters per axis (north, east, down) and its delay."""
    if model.omega_rad_s is None:
        return f"custom error dynamics, delay {model.delay_s:.3g} s"
    listed = lambda values: "/".join(f"{v:.3g}" for v in values)  # noqa: E731
    return (f"omega {listed(model.omega_rad_s)} rad/s, zeta {listed(model.zeta)}, acceleration lag "
            f"{listed(model.accel_lag_s)} s, delay {model.delay_s:.3g} s")


@dataclass(frozen=True)
class PredictedState:
    """``s`` (9,) = p, v, a in NED at ``t_s``, with covariance ``P`` (9, 9). ``lag`` (9,): where
    the tracking model expects the vehicle against the reference at ``t_s`` when it tracks it
    well, s_ref(t_s - delay) - s_ref(t_s) (zeros without a delay); ``tracking_mismatch`` judges
    s - lag against the reference."""

    t_s: float
    s: np.ndarray
    P: np.ndarray
    lag: np.ndarray = field(default_factory=lambda: np.zeros(9))

    @property
    def p_ned(self) -> np.ndarray:
        return self.s[SAMPLE.p]

    @property
    def v_ned(self) -> np.ndarray:
        return self.s[SAMPLE.v]

    @property
    def a_ned(self) -> np.ndarray:
        return self.s[SAMPLE.a]


def phi(s_estimate, P_estimate, t_estimate_s: float, committed: Reference, model: TrackingModel,
        t_handoff_s: float) -> PredictedState:
    """eq:prospective_state: s~_h = Phi(s(t_s), tau^-, t_h - t_s), propagated from the estimate's
    own time t_s (not the capture time) to the handoff t_h >= t_s, both inside ``committed``.

    With a delay d (``model.delay_s``) the error is taken against the reference d earlier:
    s~_h = s_ref(t_h - d) + Phi_A(t_h - t_s) (s(t_s) - s_ref(t_s - d)). The core propagates
    against s_ref(t); shifting its input and output by s_ref(t - d) - s_ref(t) gives exactly that."""
    def lag_at(t_s: float) -> np.ndarray:
        return committed.evaluate(model.reference_time_s(t_s, committed))[SAMPLE.state] - committed.evaluate(t_s)[SAMPLE.state]

    delayed = model.delay_s > 0.0
    s = np.asarray(s_estimate, dtype=float)
    s, P = core.propagate_state(committed, model.error_dynamics, model.jerk_noise_psd, t_estimate_s,
                                s - lag_at(t_estimate_s) if delayed else s, P_estimate, t_handoff_s - t_estimate_s)
    if not delayed:
        return PredictedState(t_handoff_s, s, P)
    lag = lag_at(t_handoff_s)
    return PredictedState(t_handoff_s, s + lag, P, lag)
