"""The simulated vehicle's motion: a per-axis position controller cascade with velocity,
acceleration and jerk limits, yaw at a limited rate, and the attitude a thrust vector implies."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from diffwam_exec.so3_numpy import matrix_to_quaternion
from diffwam_exec.sim.vehicle.config import GRAVITY_M_S2, VehicleConfig


def wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _clip(value: float, limit: float) -> float:
    return limit if value > limit else (-limit if value < -limit else value)


# ----------------------------------------------------------------------------------------------
# Dynamics


@dataclass
class Target:
    """What the position controller tracks: per axis position, velocity, acceleration (None:
    not controlled), yaw or yaw rate."""

    position: list = field(default_factory=lambda: [None, None, None])
    velocity: list = field(default_factory=lambda: [None, None, None])
    acceleration: list = field(default_factory=lambda: [None, None, None])
    yaw: Optional[float] = None
    yaw_rate: Optional[float] = None


class Dynamics:
    """The true state of a multirotor-like point mass with yaw, advanced in fixed steps.

    Per axis: v_cmd = v_sp + (kp / kd) (p_sp - p), clipped to the velocity limit; a_cmd = a_ff +
    kd (v_cmd - v), clipped to the acceleration limit; that is a_cmd = a_ff + kp (p_sp - p) +
    kd (v_sp - v) until the velocity limit is reached. A missing p_sp drops its term, a missing
    v_sp counts as 0; an axis with only an acceleration setpoint has no feedback. The true
    acceleration moves towards a_cmd by at most max_jerk dt per step. The ground (z = 0) stops
    the vehicle; it leaves it only when ``step`` is told it may and a_cmd points up. Disarmed in
    the air it falls freely.
    """

    def __init__(self, config: VehicleConfig) -> None:
        self.kp = [w * w for w in config.tracking_omega_rad_s]
        self.kd = [2.0 * z * w for z, w in zip(config.tracking_zeta, config.tracking_omega_rad_s)]
        self.v_max = list(config.max_velocity_m_s)
        self.a_max = list(config.max_acceleration_m_s2)
        self.j_max = list(config.max_jerk_m_s3)
        self.yaw_rate_max = config.max_yaw_rate_rad_s
        self.p = list(config.start_ned)
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]
        self.jerk = [0.0, 0.0, 0.0]
        self.yaw = wrap_pi(config.start_yaw_rad)
        self.yaw_rate = 0.0
        self.on_ground = not config.start_airborne

    def _rest_on_ground(self) -> None:
        self.p[2] = 0.0
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]
        self.jerk = [0.0, 0.0, 0.0]
        self.yaw_rate = 0.0

    def step(self, target: Optional[Target], dt: float, may_lift_off: bool) -> Optional[str]:
        """Advance by ``dt`` s towards ``target`` (None: motors off). Returns "touchdown",
        "liftoff" or None."""
        event = None
        if target is None:
            if self.on_ground:
                self._rest_on_ground()
                return None
            a_new = [0.0, 0.0, GRAVITY_M_S2]
        else:
            a_cmd = [0.0, 0.0, 0.0]
            for i in range(3):
                p_sp, v_sp, a_ff = target.position[i], target.velocity[i], target.acceleration[i]
                if p_sp is None and v_sp is None and a_ff is not None:
                    command = a_ff
                else:
                    v_cmd = (v_sp or 0.0) + (self.kp[i] / self.kd[i] * (p_sp - self.p[i]) if p_sp is not None else 0.0)
                    v_cmd = _clip(v_cmd, self.v_max[i])
                    command = (a_ff or 0.0) + self.kd[i] * (v_cmd - self.v[i])
                a_cmd[i] = _clip(command, self.a_max[i])
            if self.on_ground:
                if not (may_lift_off and a_cmd[2] < 0.0):
                    self._rest_on_ground()
                    return None
                self.on_ground = False
                event = "liftoff"
            a_new = [self.a[i] + _clip(a_cmd[i] - self.a[i], self.j_max[i] * dt) for i in range(3)]
            self._step_yaw(target, dt)
        for i in range(3):
            self.jerk[i] = (a_new[i] - self.a[i]) / dt
            self.p[i] += self.v[i] * dt + 0.5 * a_new[i] * dt * dt
            self.v[i] += a_new[i] * dt
            if target is not None:
                self.v[i] = _clip(self.v[i], self.v_max[i])
            self.a[i] = a_new[i]
        if self.p[2] >= 0.0 and not (event == "liftoff"):
            self.on_ground = True
            self._rest_on_ground()
            event = "touchdown"
        return event

    def _step_yaw(self, target: Target, dt: float) -> None:
        if target.yaw is not None:
            rate = _clip(wrap_pi(target.yaw - self.yaw) / dt, self.yaw_rate_max)
        elif target.yaw_rate is not None:
            rate = _clip(target.yaw_rate, self.yaw_rate_max)
        else:
            rate = 0.0
        self.yaw_rate = rate
        self.yaw = wrap_pi(self.yaw + rate * dt)


def attitude_of(acceleration_ned, yaw_rad: float, jerk_ned=(0.0, 0.0, 0.0), yaw_rate_rad_s: float = 0.0,
                tilt: bool = False) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """The attitude the vehicle reports: quaternion (w, x, y, z) rotating body FRD into NED, and
    body rates (rad/s, FRD). Level with yaw ``yaw_rad`` unless ``tilt``; with ``tilt`` the body z
    axis points along gravity minus the acceleration (the thrust points against it) and roll and
    pitch rates follow from the jerk (an approximation good for small yaw rates)."""
    if not tilt:
        half = 0.5 * yaw_rad
        return (math.cos(half), 0.0, 0.0, math.sin(half)), (0.0, 0.0, yaw_rate_rad_s)
    thrust = np.array([0.0, 0.0, GRAVITY_M_S2]) - np.asarray(acceleration_ned, dtype=float)
    norm = float(np.linalg.norm(thrust))
    if norm < 1e-6:  # free fall: no thrust direction, report level
        return attitude_of(acceleration_ned, yaw_rad, yaw_rate_rad_s=yaw_rate_rad_s)
    z_b = thrust / norm
    heading = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    y_b = np.cross(z_b, heading)
    y_norm = float(np.linalg.norm(y_b))
    if y_norm < 1e-6:
        return attitude_of(acceleration_ned, yaw_rad, yaw_rate_rad_s=yaw_rate_rad_s)
    y_b /= y_norm
    x_b = np.cross(y_b, z_b)
    rotation = np.column_stack([x_b, y_b, z_b])
    z_dot = -(np.asarray(jerk_ned, dtype=float) - z_b * float(z_b @ np.asarray(jerk_ned, dtype=float))) / norm
    omega_world = np.cross(z_b, z_dot) + yaw_rate_rad_s * np.array([0.0, 0.0, 1.0])
    rates = rotation.T @ omega_world
    w, x, y, z = (float(c) for c in matrix_to_quaternion(rotation))
    return (w, x, y, z), (float(rates[0]), float(rates[1]), float(rates[2]))
