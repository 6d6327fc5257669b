"""Stage completion, verified from the executed motion alone (``MissionManager`` feeds it):
one tracker per maneuver turns the samples into a count of verified repetitions.

Completion criteria (each sample is checked against the segment from the previous one; a stage
is first checked on the sample after the one that activated it, so one sample completes at most
one stage). ``repetitions`` counts how often the criterion must be met; progress already
verified stays verified, but motion backwards has to be made good before it counts again:

* ``orbit`` / ``half_orbit``: the net angle the vehicle turned about the vertical line through
  ``target_w``, from the unwrapped bearing atan2(east, north) of its horizontal offset, signed in
  the stage's ``direction``; 2 pi (half_orbit: pi) per repetition. Convention as in
  ``sources.maneuvers._orbit``: with the camera on the target, "left" is clockwise seen from above, i.e. the
  bearing increases. Only segments with both ends inside the orbit band count (horizontal
  distance within ``orbit_radius_tolerance_m`` of ``radius_m`` if given, else at least
  ``orbit_min_radius_m``), and a segment turning more than ``max_angle_step_rad`` is ambiguous and
  counts nothing.
* ``rotate_in_place`` / ``forward_turn``: net change of yaw (NED, "right" = yaw increasing, as
  ``sources`` turns right for psi > 0), ``angle_rad`` per repetition, same step limit.
* ``forward`` / ``s_shape`` / ``lateral``: the horizontal motion since activation along the
  vehicle's heading at each segment (forward: the yaw, the segment's mean; lateral: its
  ``direction`` side of it), summed; ``distance_m`` per repetition. Not the heading at
  activation: a stage begun while the vehicle still turns (after an orbit) would be measured
  along a direction its proposals, which fly where the camera looks, do not fly.
* ``ascend`` / ``descend``: with ``distance_m``, displacement up (-z) / down (+z) per
  repetition; with ``altitude_m`` (metres above the NED origin, -z), reaching it once.
* ``pass_object``: the pass axis is the horizontal direction from the activation position to
  ``target_w``. The vehicle must cross the line through the object perpendicular to that axis
  going forwards with its lateral offset on the required side and within ``clearance_m`` +-
  ``clearance_tolerance_m``, then get ``pass_beyond_m`` beyond it; the latest forward crossing
  decides, so turning back and passing again (on either side) replaces an earlier attempt.
  Convention as in ``sources.maneuvers._pass_object``: "pass left" = the vehicle goes by the object's left,
  the object is on its right. Once only.
* ``approach``: 3-D distance to ``target_w`` at most ``standoff_m`` (default 2 m, as the
  scripted source) + ``approach_tolerance_m``. Once only.
* ``land``: horizontally within ``pad_radius_m`` (default 0.5 m) of the pad ``target_w`` and at
  most ``touchdown_height_m`` (default 0.3 m) above it. Once only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diffwam_exec.checks import non_negative
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.sources import ParamValue
from diffwam_exec.mission.stages import ORBIT_KINDS, PassCrossing, Stage


@dataclass(frozen=True)
class CompletionConfig:
    """Tolerances of the completion criteria (SI units; see the module docstring).

    ``angle_tolerance_rad`` (0.02): how far short of a full repetition angle still counts; absorbs
    sampling of a path that closes its circle exactly, far below a tenth of a revolution.
    ``max_angle_step_rad`` (pi/2): a segment turning more than this about the target (or in yaw)
    cannot be unwrapped unambiguously and counts nothing: feed samples densely.
    ``orbit_min_radius_m`` (0.5): below it the bearing about the target is meaningless.
    ``orbit_radius_tolerance_m`` (1.0): the orbit band about a stage's ``radius_m``.
    ``orbit_entry_lookahead_s`` (1.2): until the vehicle has joined a circle, an orbit without
    ``radius_m`` is asked for the distance the vehicle will have this long after the stage's first
    request, moving on at its radial speed then: about when that request's plan starts flying
    (DiffWAM-Flash latency and margin; ``ORBIT_JOIN_RAD``).
    ``distance_tolerance_m`` (0.1): how far short of ``distance_m`` / ``altitude_m`` still counts.
    ``approach_tolerance_m`` (0.5): beyond the standoff that still counts as arrived.
    ``clearance_tolerance_m`` (1.0): half-width of the lateral band about ``clearance_m`` in a pass.
    ``pass_beyond_m`` (1.0): how far along the pass axis beyond the object the vehicle must get.
    """

    angle_tolerance_rad: float = 0.02
    max_angle_step_rad: float = math.pi / 2.0
    orbit_min_radius_m: float = 0.5
    orbit_radius_tolerance_m: float = 1.0
    orbit_entry_lookahead_s: float = 1.2
    distance_tolerance_m: float = 0.1
    approach_tolerance_m: float = 0.5
    clearance_tolerance_m: float = 1.0
    pass_beyond_m: float = 1.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            non_negative(f"CompletionConfig.{name}", getattr(self, name))
        if not 0.0 < self.max_angle_step_rad < math.pi:
            raise InvalidArgumentError(f"max_angle_step_rad must be in (0, pi) to unwrap, got {self.max_angle_step_rad}")


# --------------------------------------------------------------------------------------------
# Progress trackers: each turns executed samples into a count of verified repetitions.


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _sign(word: ParamValue) -> float:
    return 1.0 if word == "right" else -1.0


def _heading_ned(yaw_rad: float) -> np.ndarray:
    """Horizontal unit vector (3,) of NED yaw ``yaw_rad`` (0 = north, pi/2 = east)."""
    return np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])


class AngleTracker:
    """Net signed angle, per ``unit_rad`` one repetition: about a target (bearing) or in yaw."""

    def __init__(self, stage: Stage, config: CompletionConfig, p: np.ndarray, yaw_rad: float) -> None:
        self.config = config
        if stage.maneuver in ORBIT_KINDS:
            self.centre = stage.target_w
            self.radius_m = stage.params.get("radius_m")
            # The circle every proposal of the stage is asked to keep (``remaining``): the stage's
            # radius_m, else fixed in ``step`` once the vehicle has joined a circle. Each proposal
            # taking its own capture distance made them disagree by up to 1 m on PX4 SIH, and the
            # speed swing 0.4-1.7 m/s to meet each one's timing.
            self.circle_radius_m = self.radius_m
            self.entry_radius_m: float | None = None  # until joined: the distance ahead of the stage's first request
            self._swept_rad = 0.0  # bearing swept so far (rad), and the distance integrated over it
            self._swept_distance_m_rad = 0.0
            # "left" is clockwise from above: the bearing atan2(east, north) increases.
            self.sign = -_sign(stage.params["direction"])
            self.unit_rad = 2.0 * math.pi if stage.maneuver == "orbit" else math.pi
        else:
            self.centre = None
            self.sign = _sign(stage.params["direction"])
            self.unit_rad = float(stage.params["angle_rad"])
        self.previous = self._angle(p, yaw_rad)
        self.net_rad = 0.0

    def _angle(self, p: np.ndarray, yaw_rad: float) -> float | None:
        """The bearing about the centre (None outside the orbit band) or the yaw."""
        if self.centre is None:
            return yaw_rad
        offset = p[:2] - self.centre[:2]
        distance = math.hypot(offset[0], offset[1])
        if self.radius_m is not None:
            inside = abs(distance - self.radius_m) <= self.config.orbit_radius_tolerance_m
        else:
            inside = distance >= self.config.orbit_min_radius_m
        return math.atan2(offset[1], offset[0]) if inside and distance > 0.0 else None

    def step(self, p: np.ndarray, yaw_rad: float) -> int:
        angle = self._angle(p, yaw_rad)
        if angle is not None and self.previous is not None:
            change = _wrap(angle - self.previous)
            if abs(change) <= self.config.max_angle_step_rad:
                self.net_rad += self.sign * change
                if self.centre is not None and self.circle_radius_m is None:
                    self._swept_rad += abs(change)
                    self._swept_distance_m_rad += abs(change) * math.hypot(p[0] - self.centre[0], p[1] - self.centre[1])
                    if self.net_rad >= ORBIT_JOIN_RAD:  # then _swept_rad >= net_rad > 0
                        self.circle_radius_m = self._swept_distance_m_rad / self._swept_rad
        self.previous = angle
        return math.floor((self.net_rad + self.config.angle_tolerance_rad) / self.unit_rad)

    def remaining(self, repetitions: int, p: np.ndarray, v: np.ndarray) -> dict[str, float]:
        """What is left of a rotation in place, for the next proposal: ``angle_rad``; for an
        orbit, the circle to keep: ``radius_m`` (the stage's, else the one joined, else the
        distance ahead of the stage's first request, which the first call fixes: ``ORBIT_JOIN_RAD``)."""
        if self.centre is not None:
            if self.circle_radius_m is not None:
                return {"radius_m": float(self.circle_radius_m)}
            if self.entry_radius_m is None:
                # The distance then, moving on radially at the velocity's radial part (moving
                # along a circle keeps its radius).
                offset = p[:2] - self.centre[:2]
                distance = math.hypot(offset[0], offset[1])
                if distance < self.config.orbit_min_radius_m:
                    return {}  # at the target: no circle to keep yet
                radial_m_s = float(offset @ v[:2]) / distance
                self.entry_radius_m = max(self.config.orbit_min_radius_m,
                                          distance + self.config.orbit_entry_lookahead_s * radial_m_s)
            return {"radius_m": float(self.entry_radius_m)}
        return {"angle_rad": max(_MIN_REMAINING, repetitions * self.unit_rad - self.net_rad)}


class DistanceTracker:
    """Distance along the stage's direction: vertical for ascend/descend (displacement from the
    activation position); for forward, s_shape and lateral, the motion along the heading the
    vehicle has *while it moves* (lateral: its ``direction`` side of it), summed segment by
    segment. "Forward" is where the camera looks, and the proposals fly that way: a stage that
    becomes active while the vehicle still turns (an orbit's committed plan keeps turning it
    for a second or two, a rotation ends within its tolerance) would otherwise be measured
    along a heading nobody flies, and never complete."""

    def __init__(self, stage: Stage, config: CompletionConfig, p: np.ndarray, yaw_rad: float) -> None:
        self.tolerance_m = config.distance_tolerance_m
        self.start = p
        self.altitude_m = stage.params.get("altitude_m") if stage.maneuver in ("ascend", "descend") else None
        self.unit_m = stage.params.get("distance_m")
        self.vertical = stage.maneuver in ("ascend", "descend")
        self.side_rad = _sign(stage.params["direction"]) * math.pi / 2.0 if stage.maneuver == "lateral" else 0.0
        self.axis = np.array([0.0, 0.0, -1.0 if stage.maneuver == "ascend" else 1.0])
        self.previous = p
        self.previous_yaw_rad = yaw_rad
        self.travelled_m = 0.0  # along the stage's direction, up to ``previous``

    def _along(self, p: np.ndarray) -> float:
        """The stage's distance at ``p``, the last segment measured along the last heading."""
        if self.vertical:
            return float((p - self.start) @ self.axis)
        return self.travelled_m + float((p - self.previous) @ _heading_ned(self.previous_yaw_rad + self.side_rad))

    def remaining(self, repetitions: int, p: np.ndarray, _v: np.ndarray) -> dict[str, float]:
        """What is left of the stage's distance from ``p``, for the next proposal: ``distance_m``
        (so that a leg's proposals brake to a stop at its end instead of each flying the whole
        distance again from where it was captured). An ascend or descend to ``altitude_m``: the
        height still to go (without it each proposal climbed or sank for its whole horizon, and a
        descent 1 m above its altitude asked to go 1.5 m below the ground, refused by the floor
        at every handoff: found by the real-time soak)."""
        if self.altitude_m is not None:
            to_go_m = -self.axis[2] * (self.altitude_m + p[2])  # up for ascend, down for descend
            return {"distance_m": max(_MIN_REMAINING, float(to_go_m))}
        if self.unit_m is None:
            return {}
        return {"distance_m": max(_MIN_REMAINING, repetitions * self.unit_m - self._along(p))}

    def step(self, p: np.ndarray, yaw_rad: float) -> int:
        if self.altitude_m is not None:
            # Altitude above the NED origin is -z; the axis sign picks "at least" or "at most".
            return int(-self.axis[2] * (-p[2] - self.altitude_m) >= -self.tolerance_m)
        if not self.vertical:  # the segment along the heading halfway through it
            mid_yaw_rad = self.previous_yaw_rad + 0.5 * _wrap(yaw_rad - self.previous_yaw_rad)
            self.travelled_m += float((p - self.previous) @ _heading_ned(mid_yaw_rad + self.side_rad))
            self.previous, self.previous_yaw_rad = p, yaw_rad
        return math.floor((self._along(p) + self.tolerance_m) / self.unit_m)


VELOCITY_WINDOW_S = 0.3
"""``MissionManager.velocity_ned`` averages the executed samples' motion over this long."""

ORBIT_JOIN_RAD = 1.0
"""An orbit stage without ``radius_m`` keeps, once the vehicle has swept this much bearing about
the target (57 degrees), the mean distance over that arc: the circle it joined. Until then every
proposal is asked to keep the distance the vehicle will have when the stage's first plan starts
flying (``CompletionConfig.orbit_entry_lookahead_s`` ahead of its first request, at its radial
speed then). Each proposal taking its own capture distance instead (on the demo it joins from a pass
moving away from the tree: 1.8 m at the stage's start, 2.9 m a second later) made the first two
disagree by 0.9 m: a turn of 117 degrees at 1.8 m/s to meet the first, then a slowdown to
0.35 m/s to meet the second."""

_MIN_REMAINING = 0.01
"""The least distance (m) or angle (rad) a proposal is asked for (the maneuvers want > 0)."""


class PassTracker:
    """Crossing the object's perpendicular line forwards on the required side, then beyond it."""

    def __init__(self, stage: Stage, config: CompletionConfig, p: np.ndarray, yaw_rad: float) -> None:
        self.object = stage.target_w
        towards = self.object[:2] - p[:2]
        norm = math.hypot(towards[0], towards[1])
        # Starting on top of the object leaves no direction to it: the heading stands in.
        self.axis = np.append(towards / norm, 0.0) if norm > 0.0 else _heading_ned(yaw_rad)
        # Vehicle left of the object (object on its right) = positive: "pass left".
        self.side = -_sign(stage.params["side"])
        clearance = float(stage.params.get("clearance_m", 1.5))
        self.band_m = (clearance - config.clearance_tolerance_m, clearance + config.clearance_tolerance_m)
        self.beyond_m = config.pass_beyond_m
        self.previous = p
        self.crossed_correctly = False
        self.crossing: PassCrossing | None = None  # the latest forward crossing

    def _along_left(self, p: np.ndarray) -> tuple[float, float]:
        """Along-track (beyond the object > 0) and left-of-object (> 0) coordinates, metres."""
        offset = p - self.object
        along = float(offset[:2] @ self.axis[:2])
        left = float(self.axis[1] * offset[0] - self.axis[0] * offset[1])
        return along, left

    def step(self, p: np.ndarray, _yaw_rad: float) -> int:
        along0, left0 = self._along_left(self.previous)
        along1, left1 = self._along_left(p)
        self.previous = p
        if along0 < 0.0 <= along1:
            offset = self.side * (left0 + (left1 - left0) * (-along0) / (along1 - along0))
            # The latest forward crossing decides: going back and round again re-judges the side.
            self.crossed_correctly = self.band_m[0] <= offset <= self.band_m[1]
            self.crossing = PassCrossing(offset, self.band_m, self.crossed_correctly)
        return int(self.crossed_correctly and along1 >= self.beyond_m)


class ReachTracker:
    """Being at the target: approach (3-D standoff) or land (pad radius and touchdown height)."""

    def __init__(self, stage: Stage, config: CompletionConfig, _p: np.ndarray, _yaw_rad: float) -> None:
        self.target = stage.target_w
        self.land = stage.maneuver == "land"
        self.reach_m = float(stage.params.get("standoff_m", 2.0)) + config.approach_tolerance_m
        self.pad_radius_m = float(stage.params.get("pad_radius_m", 0.5))
        self.touchdown_height_m = float(stage.params.get("touchdown_height_m", 0.3))

    def step(self, p: np.ndarray, _yaw_rad: float) -> int:
        offset = p - self.target
        if self.land:
            # Height above the pad is pad z - vehicle z in NED (z down).
            return int(math.hypot(offset[0], offset[1]) <= self.pad_radius_m and -offset[2] <= self.touchdown_height_m)
        return int(float(np.linalg.norm(offset)) <= self.reach_m)


TRACKERS = {
    **dict.fromkeys(("orbit", "half_orbit", "rotate_in_place", "forward_turn"), AngleTracker),
    **dict.fromkeys(("forward", "s_shape", "lateral", "ascend", "descend"), DistanceTracker),
    "pass_object": PassTracker,
    "approach": ReachTracker,
    "land": ReachTracker,
}
