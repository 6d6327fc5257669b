"""Flight-quality metrics of a flown reference: what a pilot would call smooth, measured.

The waiting fraction says whether the vehicle had a plan; these say whether the plan was worth
flying. All are computed from the setpoints (times ``t_s`` on the executor clock, NED velocity
and jerk), with the mission stage in force at each setpoint:

* **near-stops** (``near_stop_episodes``): in a cruise stage (``CRUISE_MANEUVERS``), the
  horizontal speed dips below ``NEAR_STOP_FRACTION`` (40 %) of that stage's median horizontal
  speed *and comes back above it within the same stage*. A stage that starts from or ends in a
  hover (the square's corners are turned in place) slows down at its ends by design; a dip in the
  middle is a handoff that braked.
* **reversals** (``reversal_episodes``): the horizontal velocity's direction turns by more than
  120 degrees within 1 s while the speed is above 0.2 m/s at both ends.
* **jerk energy**: the integral of |j|^2 dt (m^2/s^5), trapezoidal over the setpoints.
* **path length** (m): the sum of the horizontal-and-vertical steps between setpoints.
* **orbit radius spread**: the standard deviation of the horizontal distance to the orbit's
  target over the orbit stage (m), without the stage's first ``ORBIT_SETTLE_FRACTION`` of time,
  in which the vehicle joins the circle from the pass.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

CRUISE_MANEUVERS = frozenset({"pass_object", "orbit", "half_orbit", "forward", "forward_turn", "s_shape", "lateral"})
"""Stages in which the vehicle is meant to keep moving, so that a dip of speed is a defect."""

NEAR_STOP_FRACTION = 0.4
REVERSAL_ANGLE_RAD = np.radians(120.0)
REVERSAL_WINDOW_S = 1.0
REVERSAL_MIN_SPEED_M_S = 0.2
ORBIT_SETTLE_FRACTION = 0.25


@dataclass(frozen=True)
class Episode:
    """[t_start_s, t_end_s] of a near-stop or a reversal, and the stage it happened in."""

    t_start_s: float
    t_end_s: float
    stage_index: int


@dataclass(frozen=True)
class FlightQuality:
    """The metrics of one flight (see the module doc). ``orbit_radius_std_m`` is None without an
    orbit stage with a target."""

    near_stops: tuple[Episode, ...]
    reversals: tuple[Episode, ...]
    jerk_energy: float
    path_length_m: float
    duration_s: float
    orbit_radius_std_m: float | None
    extra: dict = field(default_factory=dict)

    def row(self) -> dict:
        return {"near_stops": len(self.near_stops), "reversals": len(self.reversals),
                "jerk_energy": self.jerk_energy, "path_length_m": self.path_length_m,
                "duration_s": self.duration_s, "orbit_radius_std_m": self.orbit_radius_std_m, **self.extra}


def horizontal_speed(v_ned: np.ndarray) -> np.ndarray:
    return np.hypot(v_ned[:, 0], v_ned[:, 1])


def reversal_episodes(t_s: np.ndarray, v_ned: np.ndarray, window_s: float = REVERSAL_WINDOW_S,
                      min_speed_m_s: float = REVERSAL_MIN_SPEED_M_S,
                      angle_rad: float = REVERSAL_ANGLE_RAD) -> list[tuple[float, float]]:
    """[start, end] times of each episode where the horizontal velocity turns by more than
    ``angle_rad`` within ``window_s`` while faster than ``min_speed_m_s``; the next episode is
    searched from the end of the previous one."""
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(v_ned, dtype=np.float64)
    heading = np.arctan2(v[:, 1], v[:, 0])
    moving = horizontal_speed(v) > min_speed_m_s
    episodes, k, n = [], 0, t.shape[0]
    while k < n:
        if moving[k]:
            later = np.arange(k + 1, min(int(np.searchsorted(t, t[k] + window_s, side="right")), n))
            later = later[moving[later]]
            turned = np.abs(np.angle(np.exp(1j * (heading[later] - heading[k])))) > angle_rad
            if np.any(turned):
                end = int(later[np.argmax(turned)])
                episodes.append((float(t[k]), float(t[end])))
                k = end + 1
                continue
        k += 1
    return episodes


def near_stop_episodes(t_s: np.ndarray, v_ned: np.ndarray, stage_index: np.ndarray,
                       maneuvers: Sequence[str]) -> list[Episode]:
    """Dips below ``NEAR_STOP_FRACTION`` of the stage's median horizontal speed that recover
    within the same cruise stage (see the module doc)."""
    t = np.asarray(t_s, dtype=np.float64)
    speed = horizontal_speed(np.asarray(v_ned, dtype=np.float64))
    stage_index = np.asarray(stage_index)
    episodes = []
    for index, maneuver in enumerate(maneuvers):
        if maneuver not in CRUISE_MANEUVERS:
            continue
        inside = np.flatnonzero(stage_index == index)
        if inside.size < 3:
            continue
        threshold = NEAR_STOP_FRACTION * float(np.median(speed[inside]))
        slow = speed[inside] < threshold
        fast = np.flatnonzero(~slow)
        if fast.size == 0:
            continue
        # Only dips between the first and the last fast sample: not the stage's start or end.
        k = int(fast[0])
        last_fast = int(fast[-1])
        while k < last_fast:
            if slow[k]:
                end = k
                while slow[end]:
                    end += 1
                episodes.append(Episode(float(t[inside[k]]), float(t[inside[end]]), index))
                k = end
            k += 1
    return episodes


def finite_difference_jerk(t_s: np.ndarray, a_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The jerk between consecutive acceleration samples (setpoints carry no jerk): for each pair
    more than 1 us apart, the index of the later sample (m,) and (a_later - a_earlier) / dt (m, 3)."""
    t = np.asarray(t_s, dtype=np.float64)
    a = np.asarray(a_ned, dtype=np.float64)
    dt = np.diff(t)
    pairs = np.flatnonzero(dt > 1e-6)
    return pairs + 1, (a[pairs + 1] - a[pairs]) / dt[pairs, None]


def jerk_energy(t_s: np.ndarray, j_ned: np.ndarray) -> float:
    """The integral of |j|^2 dt (m^2/s^5), trapezoidal."""
    t = np.asarray(t_s, dtype=np.float64)
    squared = np.sum(np.asarray(j_ned, dtype=np.float64) ** 2, axis=1)
    return float(np.sum(0.5 * (squared[1:] + squared[:-1]) * np.diff(t)))


def polyline_deviation_m(p_ne: np.ndarray, corners_ne: np.ndarray) -> float:
    """The largest distance (m) of the horizontal points ``p_ne`` (n, 2) from the polyline
    through ``corners_ne`` (k, 2): each point's distance to its nearest segment."""
    a, b = np.asarray(corners_ne, dtype=np.float64)[:-1], np.asarray(corners_ne, dtype=np.float64)[1:]
    p = np.asarray(p_ne, dtype=np.float64)[:, None, :2]
    u = np.clip(np.einsum("nij,ij->ni", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + u[..., None] * (b - a)), axis=2).min(axis=1).max())


def path_length_m(p_ned: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(p_ned, dtype=np.float64), axis=0), axis=1)))


def orbit_radius_std_m(t_s: np.ndarray, p_ned: np.ndarray, stage_index: np.ndarray, maneuvers: Sequence[str],
                       targets_w: Sequence[np.ndarray | None]) -> float | None:
    """The horizontal radius's standard deviation about the target of the first orbit stage (m),
    after its settling part (module doc); None without one."""
    t = np.asarray(t_s, dtype=np.float64)
    for index, (maneuver, target) in enumerate(zip(maneuvers, targets_w)):
        if maneuver not in ("orbit", "half_orbit") or target is None:
            continue
        inside = np.flatnonzero(np.asarray(stage_index) == index)
        if inside.size < 3:
            return None
        t0, t1 = t[inside[0]], t[inside[-1]]
        inside = inside[t[inside] >= t0 + ORBIT_SETTLE_FRACTION * (t1 - t0)]
        radius = np.hypot(*(np.asarray(p_ned)[inside, :2] - np.asarray(target)[:2]).T)
        return float(np.std(radius))
    return None


def flight_quality(t_s, p_ned, v_ned, j_ned, stage_index, maneuvers: Sequence[str],
                   targets_w: Sequence[np.ndarray | None] | None = None, extra: Mapping | None = None) -> FlightQuality:
    """All metrics of a flight from its setpoints: times (m,) s, NED position, velocity and jerk
    (m, 3), the index of the stage in force at each (m,) (len(maneuvers) once the mission is
    complete), each stage's maneuver and target in W (or None)."""
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(v_ned, dtype=np.float64)
    stage_index = np.asarray(stage_index)
    near = near_stop_episodes(t, v, stage_index, maneuvers)
    reversals = [Episode(a, b, int(stage_index[np.searchsorted(t, a)])) for a, b in reversal_episodes(t, v)]
    targets = list(targets_w) if targets_w is not None else [None] * len(maneuvers)
    return FlightQuality(tuple(near), tuple(reversals), jerk_energy(t, j_ned), path_length_m(p_ned),
                         float(t[-1] - t[0]), orbit_radius_std_m(t, p_ned, stage_index, maneuvers, targets),
                         dict(extra or {}))
