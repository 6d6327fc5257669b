"""Mission manager and prompt rewriting (paper sec:direct, eq:prompt_rewrite: c_n = Q(I_n, I, h_n)).

A mission is a sequence of ``Stage``s written in WORLD NED (x north, y east, z down, metres). The
``MissionManager`` holds them and the *verified* progress: it is fed the executed motion
(``update(t_s, p_ned, yaw_rad)``) and advances only on what that motion shows, never on elapsed
time (hovering for an hour completes nothing). It alone declares stages and the mission complete.
A ``PromptRewriter`` turns the active stage into the local ``Condition`` c_n of one request; the
rule-based one keeps target identity, side, distance, altitude, direction and the remaining
repetitions, moves world targets into the capture camera frame and never marks anything done.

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

import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol, runtime_checkable

import numpy as np

from diffwam_exec.errors import (
    EmptyError,
    InvalidArgumentError,
    InvalidSizeError,
    NonFiniteError,
    NotIncreasingError,
    NotRotationError,
)
from diffwam_exec.checks import ROTATION_TOLERANCE, count, non_negative  # the tolerance: also |det R - 1| of a capture pose
from diffwam_exec.planning.lifting import LiftedProposal
from diffwam_exec.sources import CLIMB_M, DOWN_C, MANEUVERS, Condition, ParamValue, ProposalResult, ProposalSource


REPETITIONS_REMAINING = "repetitions_remaining"
"""Condition key of the repetitions the active stage still needs (the rewriter's temporal
constraint)."""

# Keys every stage accepts: which object it is about, and a flight altitude (m above the NED
# origin) the rewriter passes on. A stage's own criterion keys are listed in _KINDS.
_COMMON_KEYS = frozenset({"target_id", "altitude_m"})
_ORBIT_KINDS = frozenset({"orbit", "half_orbit"})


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
# Stages


@dataclass(frozen=True)
class _Kind:
    required: frozenset[str]
    optional: frozenset[str]  # criterion keys beyond the scripted maneuver's own parameters
    repeatable: bool


_KINDS: Mapping[str, _Kind] = MappingProxyType({
    "forward": _Kind(frozenset({"distance_m"}), frozenset(), True),
    "s_shape": _Kind(frozenset({"distance_m", "direction"}), frozenset({"distance_m"}), True),
    "lateral": _Kind(frozenset({"distance_m", "direction"}), frozenset(), True),
    "ascend": _Kind(frozenset(), frozenset(), True),  # distance_m xor altitude_m, checked below
    "descend": _Kind(frozenset(), frozenset(), True),
    "rotate_in_place": _Kind(frozenset({"angle_rad", "direction"}), frozenset(), True),
    "forward_turn": _Kind(frozenset({"angle_rad", "direction"}), frozenset({"angle_rad"}), True),
    "orbit": _Kind(frozenset({"target_w", "direction"}), frozenset({"target_w"}), True),
    "half_orbit": _Kind(frozenset({"target_w", "direction"}), frozenset({"target_w"}), True),
    "pass_object": _Kind(frozenset({"target_w", "side"}), frozenset({"target_w"}), False),
    "approach": _Kind(frozenset({"target_w"}), frozenset({"target_w"}), False),
    "land": _Kind(frozenset({"target_w"}), frozenset({"target_w", "pad_radius_m", "touchdown_height_m"}), False),
})


@dataclass(frozen=True)
class Stage:
    """One subtask of a mission, in WORLD NED.

    ``maneuver``: a name of ``sources.MANEUVERS``. ``params``: that maneuver's parameters, except
    that a target is ``target_w`` (3,), world NED metres, instead of ``target_c``; plus
    ``target_id`` (str, the object's identity), ``altitude_m`` (m above the NED origin) and the
    criterion keys of the module docstring (``distance_m``, ``angle_rad``, ``pad_radius_m``,
    ``touchdown_height_m``). ``"left"``/``"right"`` strings for ``side`` and ``direction``.
    Values are normalised as in ``Condition`` (numbers to float, vectors to tuples, read-only).
    ``repetitions``: how often the criterion must be met (1 for pass_object, approach, land).
    """

    maneuver: str
    params: Mapping[str, ParamValue] = field(default_factory=dict)
    repetitions: int = 1

    def __post_init__(self) -> None:
        kind = _KINDS.get(self.maneuver) if isinstance(self.maneuver, str) else None
        if kind is None:
            raise InvalidArgumentError(f"unknown maneuver {self.maneuver!r}; known: {sorted(_KINDS)}")
        params = Condition(self.maneuver, self.params).params  # type and finiteness checks
        allowed = (MANEUVERS[self.maneuver].parameters - {"target_c"}) | kind.optional | _COMMON_KEYS
        if "target_c" in params:
            raise InvalidArgumentError(f"{self.maneuver}: a stage names its target in the world frame (target_w), not target_c")
        unknown = sorted(set(params) - allowed)
        if unknown:
            raise InvalidArgumentError(f"{self.maneuver}: unknown stage parameters {unknown}; allowed {sorted(allowed)}")
        missing = sorted(kind.required - set(params))
        if missing:
            raise InvalidArgumentError(f"{self.maneuver}: stage needs {missing} to know when it is done")
        if self.maneuver in ("ascend", "descend") and ("distance_m" in params) == ("altitude_m" in params):
            raise InvalidArgumentError(f"{self.maneuver}: give exactly one of distance_m and altitude_m")
        for key in ("side", "direction"):
            if key in params and params[key] not in ("left", "right"):
                raise InvalidArgumentError(f"{self.maneuver}: {key} must be 'left' or 'right', got {params[key]!r}")
        if "target_w" in params and not isinstance(params["target_w"], tuple):
            raise InvalidArgumentError(f"{self.maneuver}: target_w must be a 3-vector, got {params['target_w']!r}")
        if "target_id" in params and not isinstance(params["target_id"], str):
            raise InvalidArgumentError(f"{self.maneuver}: target_id must be a string, got {params['target_id']!r}")
        for key in ("distance_m", "angle_rad", "radius_m", "clearance_m", "pad_radius_m", "touchdown_height_m"):
            if key in params and not (isinstance(params[key], float) and params[key] > 0.0):
                raise InvalidArgumentError(f"{self.maneuver}: {key} must be a number > 0, got {params[key]!r}")
        if "altitude_m" in params and not isinstance(params["altitude_m"], float):
            raise InvalidArgumentError(f"{self.maneuver}: altitude_m must be a number, got {params['altitude_m']!r}")
        if "standoff_m" in params and not (isinstance(params["standoff_m"], float) and params["standoff_m"] >= 0.0):
            raise InvalidArgumentError(f"{self.maneuver}: standoff_m must be a number >= 0, got {params['standoff_m']!r}")
        count("repetitions", self.repetitions, 1)
        # Reaching a place twice needs leaving it in between, which no criterion here verifies.
        if self.repetitions > 1 and (not kind.repeatable or "altitude_m" in params and self.maneuver in ("ascend", "descend")):
            raise InvalidArgumentError(f"{self.maneuver}: a target-reaching stage has exactly 1 repetition, got {self.repetitions}")
        object.__setattr__(self, "params", params)
        object.__setattr__(self, "repetitions", int(self.repetitions))

    @property
    def target_w(self) -> np.ndarray | None:
        """The target (3,), world NED metres, or None for a stage without one."""
        value = self.params.get("target_w")
        return None if value is None else np.array(value)


@dataclass(frozen=True)
class StageCompletion:
    """A stage the mission manager verified: its index, maneuver and the time (s, executor clock)
    of the sample that completed it."""

    stage_index: int
    maneuver: str
    t_s: float


@dataclass(frozen=True)
class PassCrossing:
    """The vehicle crossed a pass_object stage's line through the object (perpendicular to the
    pass axis) going forwards: ``offset_m`` from the object on the side the stage asks for
    (negative: the wrong side), ``counted`` whether that is inside ``band_m`` (m)."""

    offset_m: float
    band_m: tuple[float, float]
    counted: bool


# --------------------------------------------------------------------------------------------
# Progress trackers: each turns executed samples into a count of verified repetitions.


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _sign(word: ParamValue) -> float:
    return 1.0 if word == "right" else -1.0


def _heading_ned(yaw_rad: float) -> np.ndarray:
    """Horizontal unit vector (3,) of NED yaw ``yaw_rad`` (0 = north, pi/2 = east)."""
    return np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])


class _AngleTracker:
    """Net signed angle, per ``unit_rad`` one repetition: about a target (bearing) or in yaw."""

    def __init__(self, stage: Stage, config: CompletionConfig, p: np.ndarray, yaw_rad: float) -> None:
        self.config = config
        if stage.maneuver in _ORBIT_KINDS:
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


class _DistanceTracker:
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


class _PassTracker:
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


class _ReachTracker:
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


_TRACKERS = {
    **dict.fromkeys(("orbit", "half_orbit", "rotate_in_place", "forward_turn"), _AngleTracker),
    **dict.fromkeys(("forward", "s_shape", "lateral", "ascend", "descend"), _DistanceTracker),
    "pass_object": _PassTracker,
    "approach": _ReachTracker,
    "land": _ReachTracker,
}


# --------------------------------------------------------------------------------------------
# Mission manager


class MissionManager:
    """The stages of one mission and their verified progress (the task context h_n).

    ``update`` feeds executed motion samples; stage 0 becomes active with the first sample, each
    later stage with the sample that completed the one before. Only the motion moves progress on.
    """

    def __init__(self, stages: Sequence[Stage], mission_id: str = "", config: CompletionConfig | None = None) -> None:
        stages = tuple(stages)
        if not stages:
            raise EmptyError("a mission needs at least one stage")
        for i, stage in enumerate(stages):
            if not isinstance(stage, Stage):
                raise InvalidArgumentError(f"stages[{i}] is a {type(stage).__name__}, not a Stage")
        if not isinstance(mission_id, str):
            raise InvalidArgumentError(f"mission_id must be a string, got {mission_id!r}")
        self.stages = stages
        self.mission_id = mission_id
        self.config = CompletionConfig() if config is None else config
        self._index = 0
        self._repetitions_done = 0
        self._tracker: _AngleTracker | _DistanceTracker | _PassTracker | _ReachTracker | None = None
        self._t_last_s: float | None = None
        self._recent: deque[tuple[float, np.ndarray]] = deque()  # (t, p) of the last VELOCITY_WINDOW_S
        self._history: list[StageCompletion] = []
        self.start_ned: np.ndarray | None = None  # the first sample's position: the cruise altitude is its

    @property
    def active_index(self) -> int:
        """Index of the active stage; ``len(stages)`` once the mission is complete."""
        return self._index

    @property
    def active_stage(self) -> Stage | None:
        return self.stages[self._index] if self._index < len(self.stages) else None

    @property
    def completed(self) -> bool:
        return self._index >= len(self.stages)

    @property
    def repetitions_done(self) -> int:
        """Verified repetitions of the active stage (0 once the mission is complete)."""
        return self._repetitions_done

    @property
    def repetitions_remaining(self) -> int:
        stage = self.active_stage
        return 0 if stage is None else stage.repetitions - self._repetitions_done

    @property
    def history(self) -> tuple[StageCompletion, ...]:
        """Completed stages in order, with the times that completed them."""
        return tuple(self._history)

    @property
    def pass_crossing(self) -> PassCrossing | None:
        """The active pass_object stage's latest forward crossing of the object's line (a new
        object for each crossing), None before one or in another kind of stage."""
        return getattr(self._tracker, "crossing", None)

    def remaining(self, p_ned) -> dict[str, float]:
        """The active stage's parameters that say how much of it is left, seen from ``p_ned``
        (world NED): ``distance_m`` of a forward, lateral, ascend or descend stage (given by
        distance, or the height still to go to its ``altitude_m``), ``angle_rad`` of a rotation
        in place, ``radius_m`` of an orbit once known; empty for other stages, or before the
        stage's first sample."""
        stage = self.active_stage
        remaining = getattr(self._tracker, "remaining", None)
        if stage is None or remaining is None:
            return {}
        return remaining(stage.repetitions, np.asarray(p_ned, dtype=np.float64), self.velocity_ned())

    def velocity_ned(self) -> np.ndarray:
        """The executed samples' mean velocity (3,) over the last ``VELOCITY_WINDOW_S`` (m/s: the
        shortest span of the latest samples that covers it; zero before two samples)."""
        if len(self._recent) < 2 or self._recent[-1][0] <= self._recent[0][0]:
            return np.zeros(3)
        (t0, p0), (t1, p1) = self._recent[0], self._recent[-1]
        return (p1 - p0) / (t1 - t0)

    def update(self, t_s: float, p_ned, yaw_rad: float) -> tuple[StageCompletion, ...]:
        """Feed one executed sample: time ``t_s`` (s, strictly increasing), position ``p_ned``
        (3,) world NED metres, yaw ``yaw_rad`` (NED, rad). Returns the stage completed by this
        sample, if any. After completion samples are still checked and otherwise ignored."""
        t_s = float(t_s)
        yaw_rad = float(yaw_rad)
        p = np.array(p_ned, dtype=np.float64)
        if p.shape != (3,):
            raise InvalidSizeError(f"p_ned must be (3,), got shape {p.shape}")
        if not (math.isfinite(t_s) and math.isfinite(yaw_rad) and np.all(np.isfinite(p))):
            raise NonFiniteError(f"sample has NaN or Inf: t_s={t_s}, p_ned={p}, yaw_rad={yaw_rad}")
        if self._t_last_s is not None and t_s <= self._t_last_s:
            raise NotIncreasingError(f"sample time {t_s} s is not after the previous {self._t_last_s} s")
        self._t_last_s = t_s
        self._recent.append((t_s, p))
        while len(self._recent) > 2 and self._recent[-1][0] - self._recent[1][0] >= VELOCITY_WINDOW_S:
            self._recent.popleft()  # the oldest is not needed to span the window
        if self.start_ned is None:
            self.start_ned = p
        stage = self.active_stage
        if stage is None:
            return ()
        if self._tracker is None:
            self._tracker = _TRACKERS[stage.maneuver](stage, self.config, p, yaw_rad)
            return ()
        self._repetitions_done = min(stage.repetitions, max(self._repetitions_done, self._tracker.step(p, yaw_rad)))
        if self._repetitions_done < stage.repetitions:
            return ()
        completion = self._advance(t_s)
        following = self.active_stage
        self._tracker = None if following is None else _TRACKERS[following.maneuver](following, self.config, p, yaw_rad)
        return (completion,)

    def confirm_touchdown(self, t_s: float) -> tuple[StageCompletion, ...]:
        """The autopilot's land detector reports the vehicle on the ground at ``t_s`` after a
        hand-over over the pad (MAV_CMD_NAV_LAND): that completes an active land stage, whatever
        the estimate's height above the pad says. The pad's height is the home position's, and an
        autopilot's barometric altitude drifts decimetres from it over a flight (PX4 SIH: 0.4 m),
        so the touchdown-height criterion can miss a vehicle standing on the ground. Returns the
        completion (none if the active stage is not a land stage)."""
        stage = self.active_stage
        if stage is None or stage.maneuver != "land":
            return ()
        completion = self._advance(float(t_s))
        self._tracker = None  # the next stage's tracker starts with its first sample
        return (completion,)

    def _advance(self, t_s: float) -> StageCompletion:
        """The active stage is complete at ``t_s``: recorded, and the next one becomes active
        (its tracker is the caller's to start)."""
        completion = StageCompletion(self._index, self.stages[self._index].maneuver, t_s)
        self._history.append(completion)
        self._index += 1
        self._repetitions_done = 0
        return completion


# --------------------------------------------------------------------------------------------
# Prompt rewriting


def _check_camera_pose(T_w_c) -> np.ndarray:
    T = np.asarray(T_w_c, dtype=np.float64)
    if T.shape != (4, 4):
        raise InvalidSizeError(f"T_w_c must be (4, 4), got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise NonFiniteError(f"T_w_c has NaN or Inf:\n{T}")
    if not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise InvalidArgumentError(f"T_w_c's last row must be [0, 0, 0, 1], got {T[3]}")
    R = T[:3, :3]
    if np.max(np.abs(R.T @ R - np.eye(3))) > ROTATION_TOLERANCE or abs(np.linalg.det(R) - 1.0) > ROTATION_TOLERANCE:
        raise NotRotationError(f"T_w_c's rotation is not orthonormal with det +1:\n{R}")
    return T


def world_to_camera(T_w_c, x_w) -> np.ndarray:
    """A world NED point (3,) in the capture camera frame (RDF): x_c = R^T (x_w - p), where
    ``T_w_c`` (4, 4) = [R p] is the camera pose in the world at capture."""
    T = _check_camera_pose(T_w_c)
    x = np.asarray(x_w, dtype=np.float64)
    if x.shape != (3,):
        raise InvalidSizeError(f"x_w must be (3,), got shape {x.shape}")
    return T[:3, :3].T @ (x - T[:3, 3])


@runtime_checkable
class PromptRewriter(Protocol):
    """Q in eq:prompt_rewrite: the local condition c_n for one request from the observation
    ``image`` (I_n), the mission (its stages are I, its verified progress h_n) and ``history``,
    the conditions sent earlier in this mission (oldest first). ``T_w_c`` (4, 4) is the camera
    pose in world NED at capture (camera RDF), which puts world targets into the capture frame.
    A rewriter reads the mission; it never advances or completes it."""

    def rewrite(self, image: object, mission: MissionManager, history: Sequence[Condition], T_w_c) -> Condition: ...


class RuleBasedRewriter:
    """The active stage as a Condition: its maneuver and parameters, ``target_w`` replaced by
    ``target_c`` (capture camera frame RDF, metres), ``repetitions_remaining`` added, and the
    mission id and stage index attached. Target identity, side, altitude and direction are copied
    unchanged; ``distance_m`` and a rotation's ``angle_rad`` become what is left of the stage
    (``MissionManager.remaining``), and an orbit gets the circle to keep, ``radius_m``: the
    stage's, else the circle the vehicle joined (``ORBIT_JOIN_RAD``). The
    image and history are not needed by the rules.

    ``land_handover_height_m`` > 0: a ``land`` stage's proposals aim that far above the pad, not
    at it: the autopilot does the touchdown (the MAVLink executor hands over with
    MAV_CMD_NAV_LAND there), so no setpoint is ever sent into the ground."""

    def __init__(self, land_handover_height_m: float = 0.0) -> None:
        self.land_handover_height_m = non_negative("land_handover_height_m", land_handover_height_m)

    def rewrite(self, image: object, mission: MissionManager, history: Sequence[Condition], T_w_c) -> Condition:
        if not isinstance(mission, MissionManager):
            raise InvalidArgumentError(f"mission must be a MissionManager, got {type(mission).__name__}")
        stage = mission.active_stage
        if stage is None:
            raise EmptyError(f"mission {mission.mission_id!r} is complete: there is no stage to rewrite")
        params: dict[str, ParamValue] = {key: value for key, value in stage.params.items() if key != "target_w"}
        T_w_c = _check_camera_pose(T_w_c)
        R_w_c = T_w_c[:3, :3]
        if stage.target_w is not None:
            target_w = np.array(stage.target_w, dtype=np.float64)
            if stage.maneuver == "land":
                target_w[2] -= self.land_handover_height_m
            params["target_c"] = tuple(float(v) for v in world_to_camera(T_w_c, target_w))
        # Where gravity points in the capture image (what a model reads from the horizon).
        params[DOWN_C] = tuple(float(v) for v in R_w_c[2, :])
        params[REPETITIONS_REMAINING] = float(mission.repetitions_remaining)
        # What is left of the stage from where the image was taken: a leg's proposals end at
        # the leg's end, a turn's at its angle (not the whole distance or angle every time).
        params.update(mission.remaining(T_w_c[:3, 3]))
        if mission.start_ned is not None:  # the cruise altitude is the mission's start altitude
            params[CLIMB_M] = float(T_w_c[2, 3] - mission.start_ned[2])
        return Condition(stage.maneuver, params, mission.mission_id, mission.active_index)


def scripted_condition(condition: Condition) -> Condition:
    """``condition`` with only the parameters ``sources.ScriptedSource`` accepts for its
    maneuver (it rejects the rest)."""
    if condition.maneuver not in MANEUVERS:
        raise InvalidArgumentError(f"unknown maneuver {condition.maneuver!r}; known: {sorted(MANEUVERS)}")
    accepted = set(MANEUVERS[condition.maneuver].parameters) | {DOWN_C, CLIMB_M}
    params = {key: value for key, value in condition.params.items() if key in accepted}
    return Condition(condition.maneuver, params, condition.mission_id, condition.stage_index)


class ScriptedStageSource:
    """A scripted source (``sources.ScriptedSource`` or anything with its contract) answering the
    rewriter's conditions: each condition goes through ``scripted_condition`` first, since the
    scripted maneuvers reject the rewriter's bookkeeping keys (``target_id``, ``altitude_m``,
    ``repetitions_remaining``, criterion keys)."""

    def __init__(self, source: ProposalSource) -> None:
        self.source = source

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult:
        return self.source.request(image, t_capture_s, scripted_condition(condition))


DESCENDS_ONLY = frozenset({"land"})
"""Maneuvers that only ever go down: the vehicle descends during the model's latency, and a
proposal made at the capture altitude (a landing's level move towards a pad it sees a little
elsewhere) would take it back up, by up to 0.85 m from under 1 m above the ground with model-like
proposals. Their proposals are lifted with ``LiftedProposal.descends_only``, and the handoff
planner keeps them below where the vehicle stops descending after t_h (``lifting.below_ceiling``)."""

TURNS_IN_PLACE = frozenset({"rotate_in_place"})
"""Maneuvers whose meaning holds the position: any translation in their proposals is the model's
error (a hover's noise of 0.25 m turns into 0.2-0.3 m/s of wandering, and reversals, at every
corner of the square), so only the proposal's yaw is flown."""


def held_in_place(stage: Stage | None, lifted: LiftedProposal, p_rest_w=None) -> LiftedProposal:
    """``lifted`` with every body position at one place when ``stage`` turns in place
    (``TURNS_IN_PLACE``); otherwise ``lifted`` itself. The yaws are the proposal's. The place is
    ``p_rest_w`` (world NED m: where the committed plan comes to rest, so a vehicle still braking
    from the stage before is not pulled back to where it was at capture), else the capture pose's."""
    if stage is None or stage.maneuver not in TURNS_IN_PLACE:
        return lifted
    T_w_bk = np.array(lifted.T_w_bk, copy=True)
    T_w_bk[:, :3, 3] = lifted.T_w_bk[0, :3, 3] if p_rest_w is None else np.asarray(p_rest_w, dtype=np.float64)
    T_w_bk.setflags(write=False)
    return dataclasses.replace(lifted, T_w_bk=T_w_bk)
