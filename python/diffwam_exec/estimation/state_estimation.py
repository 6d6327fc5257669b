"""State estimation from autopilot telemetry: s(t_s) = (p, v, a) in NED with its covariance and
timestamp t_s for Phi, and the body-pose history W_T_B(t) for capture-time lifting.

A filterpy Kalman filter over position, velocity and acceleration per axis (a constant-
acceleration model driven by continuous white jerk, the same noise model as Phi), updated with
position + velocity measurements (MAVLink LOCAL_POSITION_NED or ODOMETRY). Attitude
(ATTITUDE_QUATERNION or ODOMETRY) is not filtered: it is paired with the filtered position to
form the pose samples. Every measurement is checked; rejected ones are counted by reason, never
silently dropped:

* ``non_finite``: NaN or Inf anywhere;
* ``out_of_order``: not after the filter's time (telemetry arrives unordered over UDP);
* ``stale``: older than ``max_latency_s`` when it arrived (or stamped in the future);
* a gap of more than ``max_gap_s`` between accepted measurements is an **estimate loss**: it is
  counted, reported by ``estimate_lost(now)``, and the filter restarts from the next
  measurement instead of predicting across the gap;
* ``jump``: a measurement that is not kinematically consistent with the previous one (its
  position differs from the previous position carried forward by the two measured velocities,
  or its velocity changed faster than any multirotor accelerates). A jump that the following
  ``jump_confirm_count`` measurements agree with is the autopilot's EKF resetting its local
  frame (``Reset``); one they disagree with was an outlier and is dropped.

Why that test and not the filter's innovation: the autopilot's EKF moves its position output
smoothly however hard the vehicle manoeuvres, and the measured velocities already say how far it
moved between two messages (to millimetres at 50 Hz), while the constant-acceleration model's
prediction errs by the unmodelled acceleration. An innovation gate tight enough to see a 0.3 m
reset fired on hard handoffs of a real PX4 (issue 21: four false "jumps" in 14 s).

A position reset moves the autopilot's local frame, not the vehicle. The estimator keeps the
executor's world frame continuous instead: measurements are taken in it as ``p - frame_offset_ned``
(the sum of the resets so far), so the estimate, the pose history, the committed plan and the
mission's targets never jump; the link adds the offset back to the setpoints it sends
(``AutopilotLink.setpoint_offset_ned``), so the autopilot's tracking error stays continuous. A
velocity reset has no such frame; it restarts the filter (counted in ``resets``), and the
executor brakes from the new estimate.

Times are seconds on the executor's clock (autopilot stamps already mapped onto it).
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from diffwam_exec import core
from diffwam_exec.core import PoseHistory
from diffwam_exec.errors import CoreError


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise and timing of the estimator (SI units)."""

    jerk_noise_psd: float = 2.0          # m^2/s^5, process noise of the constant-acceleration model
    position_std_m: float = 0.10         # default measurement noise when a message carries none
    velocity_std_m_s: float = 0.10
    initial_acceleration_std_m_s2: float = 3.0
    max_latency_s: float = 0.25          # older than this on arrival: stale
    max_future_s: float = 0.02           # stamped this far after its arrival: a clock error, rejected
    max_gap_s: float = 0.5               # longer without an accepted measurement: estimate lost
    attitude_max_age_s: float = 0.05     # attitude this close to a position sample forms a pose
    history_capacity: int = 4096
    history_tolerance_s: float = 0.02
    position_jump_m: float = 0.3         # position off the previous one carried by the velocities: a jump
    velocity_jump_m_s: float = 0.5       # velocity change beyond max_acceleration_m_s2 * dt plus this: a jump
    max_acceleration_m_s2: float = 15.0  # more than a multirotor does
    jump_confirm_count: int = 3          # this many measurements agreeing with a jump: a reset (else an outlier)

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not np.isfinite(value) or value < 0 or (value == 0 and name not in ("max_future_s", "jump_confirm_count")):
                raise ValueError(f"EstimatorConfig.{name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class Reset:
    """The autopilot's estimate reset at ``t_s``: its position jumped by ``delta_p_ned`` (m)
    and its velocity by ``delta_v_ned`` (m/s), in its own local frame."""

    t_s: float
    delta_p_ned: np.ndarray
    delta_v_ned: np.ndarray


@dataclass(frozen=True)
class StateEstimate:
    """``s`` (9,) = p, v, a in NED (m, m/s, m/s^2) at ``t_s``, with covariance ``P`` (9, 9)."""

    t_s: float
    s: np.ndarray
    P: np.ndarray


def _constant_acceleration_transition(dt: float) -> np.ndarray:
    I3 = np.eye(3)
    F = np.eye(9)
    F[0:3, 3:6] = dt * I3
    F[0:3, 6:9] = 0.5 * dt * dt * I3
    F[3:6, 6:9] = dt * I3
    return F


_H_POSITION_VELOCITY = np.hstack([np.eye(6), np.zeros((6, 3))])


class StateEstimator:
    """Feeds on timestamped telemetry; gives ``estimate()`` for Phi and ``pose_history`` for
    lifting. Not thread-safe: feed it from one thread."""

    def __init__(self, config: EstimatorConfig = EstimatorConfig()) -> None:
        self.config = config
        self.pose_history = PoseHistory(config.history_capacity, config.history_tolerance_s)
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.estimate_losses = 0
        self.resets = 0                      # velocity resets upstream: the filter restarted
        self.position_resets = 0             # position resets upstream: absorbed in frame_offset_ned
        self.frame_offset_ned = np.zeros(3)  # autopilot local frame - executor frame (sum of position resets)
        self.reset_log: list[Reset] = []
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None  # last accepted (t, p, v), autopilot frame
        self._pending: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []  # a jump and those agreeing
        self.pose_samples = 0
        self.pose_samples_without_attitude = 0
        self._filter: KalmanFilter | None = None
        self._t_s: float | None = None
        self._attitudes: deque[tuple[float, np.ndarray]] = deque(maxlen=64)  # (t, R_w_b)

    # -- measurements ---------------------------------------------------------------------------

    def update_position_velocity(self, t_s: float, p_ned, v_ned, t_received_s: float | None = None,
                                 position_covariance=None, velocity_covariance=None) -> bool:
        """A position (m) + velocity (m/s) measurement in NED taken at ``t_s``; ``t_received_s``
        is when it arrived (for the staleness check). Covariances (3, 3) default to the config's
        standard deviations. Returns whether it was accepted."""
        p = np.asarray(p_ned, dtype=float).reshape(3)
        v = np.asarray(v_ned, dtype=float).reshape(3)
        R = np.zeros((6, 6))
        R[0:3, 0:3] = (np.eye(3) * self.config.position_std_m**2 if position_covariance is None
                       else np.asarray(position_covariance, dtype=float).reshape(3, 3))
        R[3:6, 3:6] = (np.eye(3) * self.config.velocity_std_m_s**2 if velocity_covariance is None
                       else np.asarray(velocity_covariance, dtype=float).reshape(3, 3))
        if not self._admissible(t_s, t_received_s, p, v, R):
            return False
        last = self._last
        if last is not None and t_s - last[0] <= self.config.max_gap_s:
            if self._pending:
                return self._after_jump(t_s, p, v, R)
            if not self._consistent(last, t_s, p, v):
                self.rejected["jump"] += 1
                self._pending = [(t_s, p, v, R)]
                return False
        self._pending = []
        self._apply(t_s, p, v, R)
        return True

    def _consistent(self, earlier: tuple[float, np.ndarray, np.ndarray], t_s: float, p: np.ndarray,
                    v: np.ndarray) -> bool:
        """Whether (p, v) at ``t_s`` follows kinematically from ``earlier`` = (t, p, v)."""
        t0, p0, v0 = earlier
        dt = t_s - t0
        position_error = np.linalg.norm(p - (p0 + 0.5 * (v0 + v) * dt))
        velocity_change = np.linalg.norm(v - v0)
        config = self.config
        return (position_error <= config.position_jump_m
                and velocity_change <= config.velocity_jump_m_s + config.max_acceleration_m_s2 * dt)

    def _after_jump(self, t_s: float, p: np.ndarray, v: np.ndarray, R: np.ndarray) -> bool:
        """A measurement while a jump is pending: it agrees with the jump (a reset, once
        ``jump_confirm_count`` do), or with what came before it (the jump was an outlier)."""
        newest = self._pending[-1]
        if self._consistent(newest[:3], t_s, p, v):
            self._pending.append((t_s, p, v, R))
            if len(self._pending) <= self.config.jump_confirm_count:
                self.rejected["jump"] += 1
                return False
            self._reset()
            return True
        if self._consistent(self._last, t_s, p, v):
            self._pending = []  # the jump was one bad message, already counted
            self._apply(t_s, p, v, R)
            return True
        self.rejected["jump"] += 1  # agrees with neither: start over from this one
        self._pending = [(t_s, p, v, R)]
        return False

    def _reset(self) -> None:
        """The autopilot reset its estimate where the pending jump began: absorb a position
        reset in the frame offset, restart the filter on a velocity reset, and apply the
        measurements since."""
        t0, p0, v0 = self._last
        t_jump, p_jump, v_jump, _ = self._pending[0]
        delta_p = p_jump - (p0 + 0.5 * (v0 + v_jump) * (t_jump - t0))
        delta_v = v_jump - v0
        velocity_reset = np.linalg.norm(delta_v) > self.config.velocity_jump_m_s + \
            self.config.max_acceleration_m_s2 * (t_jump - t0)
        self.reset_log.append(Reset(t_jump, delta_p, delta_v))
        if np.linalg.norm(delta_p) > self.config.position_jump_m:
            self.position_resets += 1
            self.frame_offset_ned = self.frame_offset_ned + delta_p
        pending, self._pending = self._pending, []
        if velocity_reset:
            self.resets += 1
            self._filter = None  # starts again from the first measurement after the jump
        for t_s, p, v, R in pending:
            self._apply(t_s, p, v, R)

    def _apply(self, t_s: float, p: np.ndarray, v: np.ndarray, R: np.ndarray) -> None:
        """An accepted measurement (autopilot frame) into the filter, in the executor frame."""
        self._last = (t_s, p, v)
        z = np.concatenate([p - self.frame_offset_ned, v])
        if self._filter is None or t_s - self._t_s > self.config.max_gap_s:
            if self._filter is not None:
                self.estimate_losses += 1
            self._start(t_s, z, R)
        else:
            dt = t_s - self._t_s
            F = _constant_acceleration_transition(dt)
            Q = Q_continuous_white_noise(dim=3, dt=dt, spectral_density=self.config.jerk_noise_psd, block_size=3,
                                         order_by_dim=False)
            self._filter.predict(F=F, Q=Q)
            self._filter.update(z.reshape(6, 1), R=R, H=_H_POSITION_VELOCITY)
            self._t_s = t_s
        self.accepted += 1
        self._push_pose(t_s)

    def update_attitude(self, t_s: float, q_wxyz, t_received_s: float | None = None) -> bool:
        """Body FRD -> NED attitude as a Hamilton quaternion (w, x, y, z), as MAVLink's
        ATTITUDE_QUATERNION q1..q4. Returns whether it was accepted."""
        q = np.asarray(q_wxyz, dtype=float).reshape(4)
        if not (np.all(np.isfinite(q)) and np.isfinite(t_s)):
            self.rejected["non_finite"] += 1
            return False
        if t_received_s is not None and not self._fresh(t_s, t_received_s):
            return False
        if self._attitudes and t_s <= self._attitudes[-1][0]:
            self.rejected["out_of_order"] += 1
            return False
        try:
            R = core.so3_from_quaternion(q)
        except CoreError:
            self.rejected["invalid_attitude"] += 1
            return False
        self._attitudes.append((t_s, R))
        return True

    def update_odometry(self, t_s: float, p_ned, q_wxyz, v_ned, t_received_s: float | None = None,
                        position_covariance=None, velocity_covariance=None) -> bool:
        """MAVLink ODOMETRY (position, attitude, velocity in NED at one time)."""
        attitude_ok = self.update_attitude(t_s, q_wxyz, t_received_s)
        return self.update_position_velocity(t_s, p_ned, v_ned, t_received_s,
                                             position_covariance, velocity_covariance) and attitude_ok

    # -- outputs ----------------------------------------------------------------------------------

    def estimate(self) -> StateEstimate | None:
        """The latest posterior s(t_s), or None before the first accepted measurement."""
        if self._filter is None:
            return None
        return StateEstimate(self._t_s, self._filter.x.reshape(9).copy(), self._filter.P.copy())

    def estimate_lost(self, now_s: float) -> bool:
        """True when no measurement was accepted within ``max_gap_s`` before ``now_s``."""
        return self._t_s is None or now_s - self._t_s > self.config.max_gap_s

    # -- internals --------------------------------------------------------------------------------

    def _fresh(self, t_s: float, t_received_s: float) -> bool:
        latency = t_received_s - t_s
        if latency > self.config.max_latency_s or latency < -self.config.max_future_s:
            self.rejected["stale"] += 1
            return False
        return True

    def _admissible(self, t_s: float, t_received_s: float | None, p, v, R) -> bool:
        if not (np.isfinite(t_s) and np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(R))):
            self.rejected["non_finite"] += 1
            return False
        if t_received_s is not None and not self._fresh(t_s, t_received_s):
            return False
        if self._t_s is not None and t_s <= self._t_s:
            self.rejected["out_of_order"] += 1
            return False
        return True

    def _start(self, t_s: float, z: np.ndarray, R: np.ndarray) -> None:
        kf = KalmanFilter(dim_x=9, dim_z=6)
        kf.x = np.concatenate([z, np.zeros(3)]).reshape(9, 1)
        kf.P = np.zeros((9, 9))
        kf.P[0:6, 0:6] = R
        kf.P[6:9, 6:9] = np.eye(3) * self.config.initial_acceleration_std_m_s2**2
        self._filter = kf
        self._t_s = t_s

    def _push_pose(self, t_s: float) -> None:
        nearest = min(self._attitudes, key=lambda sample: abs(sample[0] - t_s), default=None)
        if nearest is None or abs(nearest[0] - t_s) > self.config.attitude_max_age_s:
            self.pose_samples_without_attitude += 1
            return
        T_w_b = np.eye(4)
        T_w_b[:3, :3] = nearest[1]
        T_w_b[:3, 3] = self._filter.x[0:3, 0]
        self.pose_history.push(t_s, T_w_b)
        self.pose_samples += 1
