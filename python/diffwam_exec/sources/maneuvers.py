"""The scripted maneuver library: closed-form camera paths in the capture camera frame C0 (RDF),
and ``MANEUVERS``, their registry by name with the parameters each accepts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from diffwam_exec.checks import non_negative, positive
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.sources.contract import DOWN_C, Condition, ParamValue
from diffwam_exec.sources.proposal import check_time_offsets, default_time_offsets

# Every maneuver is written for a level camera, turning only about its own y axis (down). A yaw
# angle psi > 0 about +y turns the optical axis z towards +x: a right turn, clockwise seen from
# above, the same sense as NED yaw. Directions ("left"/"right") name where the vehicle goes as
# seen in the capture image. A tilted capture camera (a body pitched or rolled while it
# accelerates, a camera pitched down) gets the maneuver composed in its gravity-aligned frame
# G (``level_frame``) and expressed back in the camera frame, as a model that sees the horizon
# would: "forward" stays level in the world.


def level_frame(down_c) -> np.ndarray:
    """R_c_g (3, 3): the axes of the level frame G of a camera (x right, y down along gravity,
    z forward along the optical axis projected on the horizontal plane) as columns in camera
    coordinates, from ``down_c``, world down in camera coordinates. A camera looking straight up
    or down takes the image's up direction (camera -y) as its forward instead."""
    y = np.asarray(down_c, dtype=np.float64)
    norm = float(np.linalg.norm(y))
    if not (math.isfinite(norm) and norm > 0.0):
        raise InvalidArgumentError(f"{DOWN_C} must be a non-zero finite 3-vector, got {down_c!r}")
    y = y / norm
    z = np.array([0.0, 0.0, 1.0]) - y[2] * y
    if np.linalg.norm(z) < 1e-3:
        z = np.array([0.0, -1.0, 0.0]) + y[1] * y
    z /= np.linalg.norm(z)
    return np.column_stack([np.cross(y, z), y, z])


def _rot_y(psi_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about camera y (down) by psi (rad); psi > 0 turns right."""
    c, s = np.cos(psi_rad), np.sin(psi_rad)
    R = np.zeros((psi_rad.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 2] = c, s
    R[:, 1, 1] = 1.0
    R[:, 2, 0], R[:, 2, 2] = -s, c
    return R


def _poses(positions_c: np.ndarray, psi_rad: np.ndarray) -> np.ndarray:
    poses = np.repeat(np.eye(4)[np.newaxis], positions_c.shape[0], axis=0)
    poses[:, :3, :3] = _rot_y(psi_rad)
    poses[:, :3, 3] = positions_c
    return poses


def _smootherstep(u: np.ndarray) -> np.ndarray:
    """0 -> 1 on [0, 1] with zero first and second derivatives at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def _cruise_then_brake(t_s: np.ndarray, distance_m: float, speed_m_s: float, decel_m_s2: float) -> tuple[np.ndarray, float]:
    """Distance travelled (m) at times t_s: constant ``speed_m_s`` from t = 0, then a constant
    deceleration that stops exactly at ``distance_m`` (harder than ``decel_m_s2`` if the distance
    is too short to brake at that rate). Returns the distances and the stop time (s)."""
    if distance_m == 0.0:
        return np.zeros_like(t_s), 0.0
    if math.isinf(distance_m):
        return speed_m_s * t_s, math.inf
    decel = max(decel_m_s2, speed_m_s * speed_m_s / (2.0 * distance_m))
    braking_m = speed_m_s * speed_m_s / (2.0 * decel)
    t_brake = (distance_m - braking_m) / speed_m_s
    t_stop = t_brake + speed_m_s / decel
    tau = np.clip(t_s - t_brake, 0.0, t_stop - t_brake)
    cruising = speed_m_s * np.minimum(t_s, t_brake)
    return cruising + speed_m_s * tau - 0.5 * decel * tau * tau, t_stop


_Maneuver = Callable[["_Params", np.ndarray, "np.ndarray | None"], np.ndarray]
"""(params, delta_s (N,), target_c (3,) or None) -> (N, 4, 4) poses Cn_T_Ck."""


class _Params:
    """Typed access to a maneuver's parameters, rejecting keys the maneuver does not know."""

    def __init__(self, maneuver: str, params: Mapping[str, ParamValue], allowed: frozenset[str]) -> None:
        unknown = sorted(set(params) - allowed)
        if unknown:
            raise InvalidArgumentError(f"{maneuver}: unknown parameters {unknown}; allowed {sorted(allowed)}")
        self.maneuver = maneuver
        self.params = params

    def _get(self, key: str, default: ParamValue | None) -> ParamValue:
        if key in self.params:
            return self.params[key]
        if default is None:
            raise InvalidArgumentError(f"{self.maneuver}: parameter {key!r} is required")
        return default

    def number(self, key: str, default: float | None = None) -> float:
        value = self._get(key, default)
        if not isinstance(value, float):
            raise InvalidArgumentError(f"{self.maneuver}: {key} must be a number, got {value!r}")
        return value

    def positive(self, key: str, default: float | None = None) -> float:
        return positive(f"{self.maneuver}: {key}", self.number(key, default))

    def side(self, key: str) -> float:
        """+1 for "right" (camera +x), -1 for "left"."""
        value = self._get(key, None)
        if value not in ("left", "right"):
            raise InvalidArgumentError(f"{self.maneuver}: {key} must be 'left' or 'right', got {value!r}")
        return 1.0 if value == "right" else -1.0

    def vector(self, key: str) -> np.ndarray:
        value = self._get(key, None)
        if not isinstance(value, tuple):
            raise InvalidArgumentError(f"{self.maneuver}: {key} must be a 3-vector, got {value!r}")
        return np.array(value)

    def has(self, key: str) -> bool:
        return key in self.params


def _linear(axis_c: tuple[float, float, float], default_speed_m_s: float, sided: bool = False) -> _Maneuver:
    """Constant speed along a fixed camera axis (negated for ``direction`` "left" when ``sided``),
    optionally braking to a stop after ``distance_m``; no rotation."""

    def maneuver(p: _Params, delta_s: np.ndarray, _target_c: np.ndarray | None) -> np.ndarray:
        speed = p.positive("speed_m_s", default_speed_m_s)
        distance = p.positive("distance_m") if p.has("distance_m") else math.inf
        decel = p.positive("decel_m_s2", 0.5)
        direction = np.array(axis_c) * (p.side("direction") if sided else 1.0)
        travelled, _ = _cruise_then_brake(delta_s, distance, speed, decel)
        return _poses(travelled[:, None] * direction, np.zeros_like(delta_s))

    return maneuver


def _rotate_in_place(p: _Params, delta_s: np.ndarray, _target_c: np.ndarray | None) -> np.ndarray:
    """Yaw at ``yaw_rate_rad_s`` towards ``direction``, stopping after ``angle_rad`` if given."""
    rate = p.positive("yaw_rate_rad_s", 0.5)
    limit = p.positive("angle_rad") if p.has("angle_rad") else math.inf
    psi = p.side("direction") * np.minimum(rate * delta_s, limit)
    return _poses(np.zeros((delta_s.shape[0], 3)), psi)


def _forward_turn(p: _Params, delta_s: np.ndarray, _target_c: np.ndarray | None) -> np.ndarray:
    """A level arc of ``radius_m`` at ``speed_m_s``, heading along the arc; the turn centre is at
    (+-radius, 0, 0)."""
    speed = p.positive("speed_m_s", 1.5)
    radius = p.positive("radius_m", 5.0)
    sign = p.side("direction")
    psi = sign * speed * delta_s / radius
    positions = np.column_stack([sign * radius * (1.0 - np.cos(psi)), np.zeros_like(psi), sign * radius * np.sin(psi)])
    return _poses(positions, psi)


ORBIT_RADIUS_SETTLE_S = 2.0
"""An orbit given ``radius_m`` as well as ``target_c`` starts where the camera is and reaches that
radius over this long (smootherstep), then keeps it: consecutive proposals of one stage agree on
the circle even when the vehicle is off it (a real autopilot's tracking error, a transition)."""


def _orbit_centre(p: _Params, target_c: np.ndarray) -> np.ndarray:
    """The orbit centre: ``target_c`` projected on the camera's horizontal plane (y = 0)."""
    centre = np.array([target_c[0], 0.0, target_c[2]])
    if np.hypot(centre[0], centre[2]) == 0.0:
        raise InvalidArgumentError(f"{p.maneuver}: target_c {target_c} is straight above or below the camera")
    return centre


def _orbit_radius(p: _Params, delta_s: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The orbit's radius (m) at each offset: from the current horizontal distance to
    ``radius_m`` (when given, with ``target_c``) over ``ORBIT_RADIUS_SETTLE_S``, else the current
    distance throughout (an orbit starts where the camera is)."""
    current = float(np.hypot(centre[0], centre[2]))
    wanted = p.positive("radius_m") if p.has("radius_m") else current
    return wanted + (current - wanted) * (1.0 - _smootherstep(delta_s / ORBIT_RADIUS_SETTLE_S))


def _rotate_about(centre: np.ndarray, psi: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
    """Poses of the capture camera turned by psi about the vertical line through ``centre``, at
    ``radius_m`` from it: the target keeps its bearing in the image, so a centred target stays
    centred."""
    R = _rot_y(psi)
    scale = radius_m / float(np.hypot(centre[0], centre[2]))
    positions = centre + scale[:, None] * np.einsum("nij,j->ni", R, -centre)
    return _poses(positions, psi)


def _orbit(p: _Params, delta_s: np.ndarray, target_c: np.ndarray) -> np.ndarray:
    """Circle the target at its height, at ``radius_m`` (reached over ``ORBIT_RADIUS_SETTLE_S``)
    or at the current horizontal distance. ``direction`` is where the vehicle starts moving in
    the image; with the camera facing the target, "left" is clockwise seen from above and turns
    the heading right (psi > 0). ``speed_m_s`` is along the circle, whatever its radius."""
    centre = _orbit_centre(p, target_c)
    radius = _orbit_radius(p, delta_s, centre)
    if p.has("angular_speed_rad_s") and p.has("speed_m_s"):
        raise InvalidArgumentError(f"{p.maneuver}: give angular_speed_rad_s or speed_m_s, not both")
    if p.has("angular_speed_rad_s"):
        angle = p.positive("angular_speed_rad_s") * delta_s
    else:  # the bearing's rate is speed / radius: integrated on a fine grid while the radius settles
        fine = np.linspace(0.0, float(delta_s[-1]), 2001)
        rate = p.positive("speed_m_s", 1.0) / _orbit_radius(p, fine, centre)
        swept = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(fine))))
        angle = np.interp(delta_s, fine, swept)
    return _rotate_about(centre, -p.side("direction") * angle, radius)


def _half_orbit(p: _Params, delta_s: np.ndarray, target_c: np.ndarray) -> np.ndarray:
    """Half a circle around the target over the whole horizon, ending diametrically opposite, at
    ``radius_m`` as ``orbit`` has it."""
    centre = _orbit_centre(p, target_c)
    return _rotate_about(centre, -p.side("direction") * math.pi * delta_s / delta_s[-1],
                         _orbit_radius(p, delta_s, centre))


# Peak of sin(2 pi u) sin(pi u) on [0, 1] is 4 / (3 sqrt 3): dividing by it makes amplitude_m the peak.
_S_SHAPE_NORMALISER = 3.0 * math.sqrt(3.0) / 4.0


def _s_shape(p: _Params, delta_s: np.ndarray, _target_c: np.ndarray | None) -> np.ndarray:
    """Forward at ``speed_m_s`` while swinging ``amplitude_m`` to ``direction`` and then as far to
    the other side over the horizon, back on the centre line at the end; heading along the path.
    The lateral offset x = A k sin(2 pi u) sin(pi u), u = delta / horizon, starts and ends with zero
    slope, so the first pose is the identity."""
    speed = p.positive("speed_m_s", 1.0)
    amplitude = p.positive("amplitude_m", 1.0)
    sign = p.side("direction")
    horizon = float(delta_s[-1])
    u = delta_s / horizon
    gain = sign * amplitude * _S_SHAPE_NORMALISER
    x = gain * np.sin(2.0 * np.pi * u) * np.sin(np.pi * u)
    dx_du = gain * np.pi * (2.0 * np.cos(2.0 * np.pi * u) * np.sin(np.pi * u) + np.sin(2.0 * np.pi * u) * np.cos(np.pi * u))
    dz_du = speed * horizon
    positions = np.column_stack([x, np.zeros_like(u), speed * delta_s])
    return _poses(positions, np.arctan2(dx_du, dz_du))


PASS_WIDTH_M = 0.5
"""A pass keeps its line if that goes by the object between ``clearance_m`` and this much further
(the mission manager's band is ``clearance_m`` +- 1 m: half of it is left for a model's error);
from a line further off it comes in to that."""


def _pass_object(p: _Params, delta_s: np.ndarray, target_c: np.ndarray) -> np.ndarray:
    """Fly forward past the object at ``target_c`` on ``side`` and continue.

    Convention: "pass on the left" means the vehicle goes by the object's left, so the object is
    on the vehicle's right (camera +x) while alongside, as in overtaking on the left. The path
    moves sideways only if needed: out to a lateral offset of ``clearance_m`` from the object, or
    in to ``clearance_m`` + ``PASS_WIDTH_M`` from a line further off (the mission manager counts a
    pass within ``clearance_m`` +- 1 m, and a pass 4 m off never completed the stage). It holds
    that offset while within ``clearance_m`` of the object along z, then returns to the original
    line over the same length: the horizontal distance to the object never drops below
    ``clearance_m`` when the object is at least 2 ``clearance_m`` ahead. The object's height is
    ignored (the pass is level).

    Continuing a pass: a request made once the object is closer than 2 ``clearance_m`` ahead (or
    alongside) comes from a pass that earlier proposals began, so the vehicle is normally clear
    already and the sideways move is nil. The sideways ramp is never shorter than
    ``clearance_m`` along z (no swerve steeper than that), so a vehicle not yet clear gets there
    by the ramp's end; the clearance holds from then on. An object behind by more than
    ``clearance_m`` is passed: the path goes straight on.

    The heading is kept (the vehicle sidesteps, as a multirotor can): a heading that followed
    the swerve would make each later request's "forward" the swerve's direction, and proposals
    handed over mid-swerve would turn the line of the pass a little further every time.
    """
    speed = p.positive("speed_m_s", 1.0)
    clearance = p.positive("clearance_m", 1.5)
    sign = p.side("side")
    object_x, object_z = float(target_c[0]), float(target_c[2])
    ramp_m = max(object_z - clearance, clearance)
    if object_z < -clearance:
        offset = 0.0
    else:
        # The lateral position to be at alongside, from the camera's line (x = 0): no closer
        # than clearance, no further than PASS_WIDTH_M beyond it.
        nearest = object_x + sign * clearance
        offset = float(np.clip(0.0, *sorted((nearest, nearest + sign * PASS_WIDTH_M))))
    z = speed * delta_s
    rejoin_start = object_z + clearance
    x = offset * (_smootherstep(z / ramp_m) - _smootherstep((z - rejoin_start) / ramp_m))
    positions = np.column_stack([x, np.zeros_like(z), z])
    return _poses(positions, np.zeros_like(z))


def _approach(p: _Params, delta_s: np.ndarray, target_c: np.ndarray) -> np.ndarray:
    """Straight (3D) towards ``target_c`` at ``speed_m_s``, braking at up to ``decel_m_s2`` to stop
    ``standoff_m`` from it; the heading turns to the target's bearing in proportion to progress."""
    speed = p.positive("speed_m_s", 1.0)
    standoff = non_negative(f"{p.maneuver}: standoff_m", p.number("standoff_m", 2.0))
    decel = p.positive("decel_m_s2", 0.5)
    range_m = float(np.linalg.norm(target_c))
    distance = max(0.0, range_m - standoff)
    travelled, _ = _cruise_then_brake(delta_s, distance, speed, decel)
    if distance == 0.0:
        return _poses(np.zeros((delta_s.shape[0], 3)), np.zeros_like(delta_s))
    bearing = math.atan2(target_c[0], target_c[2])
    return _poses(travelled[:, None] * target_c / range_m, bearing * travelled / distance)


def _time_to_travel(travel_m: float, distance_m: float, speed_m_s: float, decel_m_s2: float) -> float:
    """When ``_cruise_then_brake(t, distance_m, speed_m_s, decel_m_s2)`` reaches ``travel_m``
    (0 <= travel_m <= distance_m), in seconds: the inverse of its piecewise motion."""
    if travel_m <= 0.0:
        return 0.0
    decel = max(decel_m_s2, speed_m_s * speed_m_s / (2.0 * distance_m))
    t_brake = (distance_m - speed_m_s * speed_m_s / (2.0 * decel)) / speed_m_s
    cruise_m = speed_m_s * t_brake
    if travel_m <= cruise_m:
        return travel_m / speed_m_s
    braking_m = min(travel_m, distance_m) - cruise_m  # solve v tau - a tau^2 / 2 = braking_m
    return t_brake + (speed_m_s - math.sqrt(max(0.0, speed_m_s * speed_m_s - 2.0 * decel * braking_m))) / decel


def _land(p: _Params, delta_s: np.ndarray, target_c: np.ndarray) -> np.ndarray:
    """Level flight towards the point above the pad at ``target_c`` (cruise at ``speed_m_s``,
    brake at ``decel_m_s2``) and down onto it at ``descent_speed_m_s``; the heading is kept. The
    descent starts once the pad is within ``descend_within_m`` (default 1 m) horizontally (0:
    only once above it), so a vehicle close to the pad descends while it corrects its position
    instead of waiting to be exactly above a pad each new request sees a little elsewhere. A pad
    level with or above the camera (target_c y <= 0 in RDF, as when the vehicle is down beside
    it) gives a level move over it."""
    speed = p.positive("speed_m_s", 1.0)
    descent = p.positive("descent_speed_m_s", 0.5)
    decel = p.positive("decel_m_s2", 0.5)
    within_m = non_negative(f"{p.maneuver}: descend_within_m", p.number("descend_within_m", 1.0))
    # A pad above the camera (the vehicle sank below it beside it): a level move over it; the
    # landing's descent comes from the next request, once above. Never a climb to land.
    drop_m = max(0.0, float(target_c[1]))
    horizontal = np.array([target_c[0], 0.0, target_c[2]])
    reach_m = float(np.linalg.norm(horizontal))
    travelled, _ = _cruise_then_brake(delta_s, reach_m, speed, decel)
    t_descend = 0.0 if reach_m <= within_m else _time_to_travel(reach_m - within_m, reach_m, speed, decel)
    descended, _ = _cruise_then_brake(np.maximum(delta_s - t_descend, 0.0), drop_m, descent, decel)
    heading = horizontal / reach_m if reach_m > 0.0 else np.zeros(3)
    positions = travelled[:, None] * heading + descended[:, None] * np.array([0.0, 1.0, 0.0])
    return _poses(positions, np.zeros_like(delta_s))


# Whether a maneuver has a target: target_c required; an orbit's target_c (with or without the
# radius_m to circle it at), or radius_m alone meaning a target that far straight ahead; no target.
_TARGET_REQUIRED, _TARGET_ORBIT, _TARGET_NONE = "required", "orbit", "none"


@dataclass(frozen=True)
class _ManeuverSpec:
    function: _Maneuver
    parameters: frozenset[str]
    target: str  # one of the _TARGET_* kinds


_LINEAR_PARAMS = frozenset({"speed_m_s", "distance_m", "decel_m_s2"})
_ORBIT_PARAMS = frozenset({"direction", "target_c", "radius_m"})  # target_c, radius_m or both

MANEUVERS: Mapping[str, _ManeuverSpec] = MappingProxyType({
    "forward": _ManeuverSpec(_linear((0.0, 0.0, 1.0), 1.0), _LINEAR_PARAMS, _TARGET_NONE),
    "lateral": _ManeuverSpec(_linear((1.0, 0.0, 0.0), 1.0, sided=True), _LINEAR_PARAMS | {"direction"}, _TARGET_NONE),
    "ascend": _ManeuverSpec(_linear((0.0, -1.0, 0.0), 0.5), _LINEAR_PARAMS, _TARGET_NONE),
    "descend": _ManeuverSpec(_linear((0.0, 1.0, 0.0), 0.5), _LINEAR_PARAMS, _TARGET_NONE),
    "rotate_in_place": _ManeuverSpec(_rotate_in_place, frozenset({"direction", "yaw_rate_rad_s", "angle_rad"}), _TARGET_NONE),
    "forward_turn": _ManeuverSpec(_forward_turn, frozenset({"direction", "speed_m_s", "radius_m"}), _TARGET_NONE),
    "orbit": _ManeuverSpec(_orbit, _ORBIT_PARAMS | {"speed_m_s", "angular_speed_rad_s"}, _TARGET_ORBIT),
    "half_orbit": _ManeuverSpec(_half_orbit, _ORBIT_PARAMS, _TARGET_ORBIT),
    "s_shape": _ManeuverSpec(_s_shape, frozenset({"direction", "speed_m_s", "amplitude_m"}), _TARGET_NONE),
    "pass_object": _ManeuverSpec(_pass_object, frozenset({"side", "target_c", "speed_m_s", "clearance_m"}), _TARGET_REQUIRED),
    "approach": _ManeuverSpec(_approach, frozenset({"target_c", "speed_m_s", "standoff_m", "decel_m_s2"}), _TARGET_REQUIRED),
    "land": _ManeuverSpec(_land, frozenset({"target_c", "speed_m_s", "descent_speed_m_s", "decel_m_s2", "descend_within_m"}),
                          _TARGET_REQUIRED),
})
"""Scripted maneuvers by name, each with the parameters it accepts."""


def _spec(maneuver: str) -> _ManeuverSpec:
    spec = MANEUVERS.get(maneuver)
    if spec is None:
        raise InvalidArgumentError(f"unknown maneuver {maneuver!r}; known: {sorted(MANEUVERS)}")
    return spec


def nominal_target_c(condition: Condition) -> np.ndarray | None:
    """The target (3,) in the capture camera frame that ``condition`` names, None if it has none:
    ``target_c``, or for an orbit given only ``radius_m`` the point that far straight ahead."""
    spec = _spec(condition.maneuver)
    p = _Params(condition.maneuver, condition.params, spec.parameters)
    if spec.target == _TARGET_NONE:
        return None
    if spec.target == _TARGET_ORBIT:
        if not (p.has("target_c") or p.has("radius_m")):
            raise InvalidArgumentError(f"{condition.maneuver}: give target_c, radius_m or both")
        if not p.has("target_c"):
            return np.array([0.0, 0.0, p.positive("radius_m")])
    return p.vector("target_c")


def maneuver_poses(
    maneuver: str,
    params: Mapping[str, ParamValue],
    delta_s: np.ndarray | None = None,
    target_c: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 4, 4) poses ``Cn_T_Ck`` of a perfect scripted maneuver at offsets ``delta_s`` (default
    the 39 uniform DiffWAM offsets). ``target_c`` (3,), capture camera frame, replaces the target
    the parameters name (how a source displaces it); parameters are validated as in ``Condition``."""
    condition = Condition(maneuver, params)
    spec = _spec(maneuver)
    nominal = nominal_target_c(condition)
    if target_c is None:
        target_c = nominal
    elif nominal is None:
        raise InvalidArgumentError(f"{maneuver} has no target to replace")
    delta = default_time_offsets() if delta_s is None else np.asarray(delta_s, dtype=np.float64)
    check_time_offsets(delta, delta.shape[0])
    return spec.function(_Params(maneuver, condition.params, spec.parameters), delta, target_c)
