"""Motion limits of the vehicle's references, per NED axis and for yaw.

Per-axis (box) limits, as the autopilots' own position controllers and ruckig use them; the
defaults suit a small multirotor and belong in the mission configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from diffwam_exec.errors import InvalidArgumentError

MAX_TRACKING_DELAY_S = 2.0
"""A vehicle more than this late behind its setpoints is not tracking them (s): the bound of a
tracking model's delay and of the setpoint lead that compensates it."""


@dataclass(frozen=True)
class MotionLimits:
    """|v|, |a|, |j| per axis north, east, down (m/s, m/s^2, m/s^3) and for yaw (rad/s, rad/s^2,
    rad/s^3)."""

    max_velocity_m_s: tuple[float, float, float] = (5.0, 5.0, 2.0)
    max_acceleration_m_s2: tuple[float, float, float] = (3.0, 3.0, 2.0)
    max_jerk_m_s3: tuple[float, float, float] = (10.0, 10.0, 10.0)
    max_yaw_rate_rad_s: float = 1.5
    max_yaw_acceleration_rad_s2: float = 3.0
    max_yaw_jerk_rad_s3: float = 10.0

    def __post_init__(self) -> None:
        for name in ("max_velocity_m_s", "max_acceleration_m_s2", "max_jerk_m_s3"):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.shape != (3,) or not np.all(np.isfinite(values)) or np.any(values <= 0):
                raise InvalidArgumentError(f"MotionLimits.{name} must be 3 finite values > 0, got {getattr(self, name)}")
            object.__setattr__(self, name, tuple(float(v) for v in values))
        for name in ("max_yaw_rate_rad_s", "max_yaw_acceleration_rad_s2", "max_yaw_jerk_rad_s3"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InvalidArgumentError(f"MotionLimits.{name} must be finite and > 0, got {value}")

    @property
    def velocity(self) -> np.ndarray:
        """(4,): north, east, down, yaw."""
        return np.array([*self.max_velocity_m_s, self.max_yaw_rate_rad_s])

    @property
    def acceleration(self) -> np.ndarray:
        """(4,): north, east, down, yaw."""
        return np.array([*self.max_acceleration_m_s2, self.max_yaw_acceleration_rad_s2])

    @property
    def jerk(self) -> np.ndarray:
        """(4,): north, east, down, yaw."""
        return np.array([*self.max_jerk_m_s3, self.max_yaw_jerk_rad_s3])


ARDUPILOT_SHAPING_PARAMETERS = ("WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "WPNAV_ACCEL", "WPNAV_ACCEL_Z",
                                "PSC_JERK_XY", "PSC_JERK_Z")
"""ArduCopter parameters that bound how its GUIDED mode shapes a setpoint (WPNAV_* in cm/s and
cm/s^2, PSC_JERK_* in m/s^3)."""


def within_ardupilot_shaping(limits: MotionLimits, parameters: dict[str, float], margin: float = 0.9) -> MotionLimits:
    """``limits`` tightened to ``margin`` times ArduCopter's GUIDED shaping limits, axis by axis,
    where those are tighter: horizontal speed WPNAV_SPEED, vertical speed the slower of
    WPNAV_SPEED_UP and _DN (one limit for both directions), acceleration WPNAV_ACCEL and
    WPNAV_ACCEL_Z, jerk PSC_JERK_XY and PSC_JERK_Z. A parameter missing or not > 0 leaves its
    limit alone. ArduCopter flies a reference beyond them late and then overshoots it."""
    def bound(name: str, scale: float) -> float:
        value = parameters.get(name, 0.0)
        return margin * scale * value if value > 0.0 else math.inf

    vertical_speed = min(bound("WPNAV_SPEED_UP", 0.01), bound("WPNAV_SPEED_DN", 0.01))
    horizontal = {"max_velocity_m_s": bound("WPNAV_SPEED", 0.01), "max_acceleration_m_s2": bound("WPNAV_ACCEL", 0.01),
                  "max_jerk_m_s3": bound("PSC_JERK_XY", 1.0)}
    vertical = {"max_velocity_m_s": vertical_speed, "max_acceleration_m_s2": bound("WPNAV_ACCEL_Z", 0.01),
                "max_jerk_m_s3": bound("PSC_JERK_Z", 1.0)}
    changes = {}
    for name in horizontal:
        north, east, down = getattr(limits, name)
        changes[name] = (min(north, horizontal[name]), min(east, horizontal[name]), min(down, vertical[name]))
    return replace(limits, **changes)
