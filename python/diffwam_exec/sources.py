"""Proposal sources: what the scheduler asks for a trajectory proposal (paper sec:rewrite,
"Parallel proposal inference").

A source answers ``request(image, t_capture_s, condition)`` with a ``ProposalResult``: 39 camera
poses ``Cn_T_Ck`` in the capture camera frame (RDF: x right, y down, z forward), their time offsets
delta_k, the simulated latency and the per-stage durations. Nothing here sleeps or starts a thread:
the scheduler simulates time, so a result carries the latency it would have had.

The inference stages run as two branches (eq:predictive_branch_latency, eq:geometry_branch_latency,
eq:criticalpath): rewrite -> conditioning -> backbone on one, geometry concurrently on the other,
then the head once both are ready. The latency from launch to ready is therefore

    max(rewrite + conditioning + backbone, geometry) + head.

Planning, validation and communication belong to the executor, not to the source.

Sources: ``ScriptedSource`` (maneuvers written in closed form, with a latency distribution,
failures, timeouts and optional model-like imperfections) and ``RecordedSource`` (replays a file
written by ``save_recording``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol, runtime_checkable

import numpy as np

from diffwam_exec.errors import EmptyError, InvalidArgumentError, InvalidSizeError, NonFiniteError
from diffwam_exec.latency import BACKBONE, CONDITIONING, GEOMETRY, HEAD, REWRITE, THOR_FLASH_P50_S, THOR_FLASH_P95_S
from diffwam_exec.proposal import DIFFWAM_POSE_COUNT, Proposal, check_time_offsets, default_time_offsets

SOURCE_STAGES = (REWRITE, CONDITIONING, BACKBONE, GEOMETRY, HEAD)
"""The stages a source reports (names shared with ``diffwam_exec.latency``); input, output,
planner, validation and communication are the executor's, and the transfers are folded into the
backbone and geometry stages."""

STATUS_OK = "ok"
STATUS_FAILED = "failed"
STATUS_TIMEOUT = "timeout"
STATUSES = (STATUS_OK, STATUS_FAILED, STATUS_TIMEOUT)

# Normal quantile at 0.95: the lognormal fit maps P50/P95 onto mu and sigma of log-latency.
_Z95 = 1.6448536269514722
# Critical-path equality is checked to this absolute tolerance (seconds).
_CRITICAL_PATH_TOLERANCE_S = 1e-9

ParamValue = float | str | tuple[float, float, float]

DOWN_C = "down_c"
"""Condition parameter: the direction of gravity (world down, a unit 3-vector) in the capture
camera frame, which a model reads from the horizon in the image. The rewriter sets it from the
capture pose; the scripted source composes its maneuvers level in the world with it."""

CLIMB_M = "climb_m"
"""Condition parameter: how far (m) the mission's cruise altitude is above the capture camera,
which a model flying at a commanded height sees from the ground. The scripted source's level
maneuvers close it smoothly within ``ALTITUDE_RECOVERY_S``, so that model errors in height do
not add up from one proposal to the next."""

ALTITUDE_RECOVERY_S = 2.0
"""How long (s) the scripted source's level maneuvers take to close ``CLIMB_M``."""

_HOLDS_ALTITUDE = frozenset({"forward", "lateral", "rotate_in_place", "forward_turn", "orbit", "half_orbit",
                             "s_shape", "pass_object"})
"""The maneuvers that fly level at the cruise altitude (``CLIMB_M`` applies to them)."""


def inference_critical_path_s(stage_timings_s: Mapping[str, float]) -> float:
    """``max(rewrite + conditioning + backbone, geometry) + head`` in seconds: the source's part of
    eq:criticalpath (``diffwam_exec.latency.critical_path_s`` adds the executor's stages)."""
    missing = [name for name in SOURCE_STAGES if name not in stage_timings_s]
    if missing:
        raise InvalidArgumentError(f"stage timings lack {missing}")
    t = stage_timings_s
    prediction = t[REWRITE] + t[CONDITIONING] + t[BACKBONE]
    return max(prediction, t[GEOMETRY]) + t[HEAD]


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise NonFiniteError(f"{name} is {value}")
    return value


def _positive(name: str, value: float) -> float:
    value = _finite(name, value)
    if value <= 0.0:
        raise InvalidArgumentError(f"{name} must be > 0, got {value}")
    return value


def _non_negative(name: str, value: float) -> float:
    value = _finite(name, value)
    if value < 0.0:
        raise InvalidArgumentError(f"{name} must be >= 0, got {value}")
    return value


def _probability(name: str, value: float) -> float:
    value = _finite(name, value)
    if not 0.0 <= value <= 1.0:
        raise InvalidArgumentError(f"{name} must be in [0, 1], got {value}")
    return value


# --------------------------------------------------------------------------------------------
# Requests and results


def _param_value(key: str, value: object) -> ParamValue:
    if isinstance(value, str):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return _finite(f"params[{key!r}]", value)
    try:
        array = np.asarray(value, dtype=np.float64) if isinstance(value, (Sequence, np.ndarray)) else None
    except (TypeError, ValueError):
        array = None
    if array is None or array.shape != (3,):
        raise InvalidArgumentError(
            f"params[{key!r}] must be a number, a string or a 3-vector, got {value!r}"
        )
    if not np.all(np.isfinite(array)):
        raise NonFiniteError(f"params[{key!r}] has NaN or Inf: {array}")
    return (float(array[0]), float(array[1]), float(array[2]))


@dataclass(frozen=True)
class Condition:
    """The rewritten instruction c_n for one request (eq:prompt_rewrite).

    ``maneuver`` names the motion (see ``MANEUVERS``); ``params`` its arguments in SI units with
    the unit in the name (``speed_m_s``, ``radius_m``, ...), ``"left"``/``"right"`` strings, and
    positions as 3-vectors in the capture camera frame RDF (``target_c``, metres). Vectors are
    stored as tuples and the mapping is read-only. ``mission_id`` and ``stage_index`` tie the
    request to the mission manager's task context h_n.
    """

    maneuver: str
    params: Mapping[str, ParamValue] = field(default_factory=dict)
    mission_id: str = ""
    stage_index: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.maneuver, str) or not self.maneuver:
            raise InvalidArgumentError(f"maneuver must be a non-empty string, got {self.maneuver!r}")
        if not isinstance(self.params, Mapping):
            raise InvalidArgumentError(f"params must be a mapping, got {type(self.params).__name__}")
        for key in self.params:
            if not isinstance(key, str):
                raise InvalidArgumentError(f"params keys must be strings, got {key!r}")
        params = {key: _param_value(key, value) for key, value in self.params.items()}
        if not isinstance(self.mission_id, str):
            raise InvalidArgumentError(f"mission_id must be a string, got {self.mission_id!r}")
        if isinstance(self.stage_index, bool) or not isinstance(self.stage_index, (int, np.integer)) or self.stage_index < 0:
            raise InvalidArgumentError(f"stage_index must be an integer >= 0, got {self.stage_index!r}")
        object.__setattr__(self, "params", MappingProxyType(params))
        object.__setattr__(self, "stage_index", int(self.stage_index))


@dataclass(frozen=True, eq=False)
class ProposalResult:
    """The answer to one request.

    ``status``: ``"ok"`` (``proposal`` set), ``"failed"`` (the pipeline finished but produced no
    usable proposal) or ``"timeout"`` (no answer; the caller gave up). ``t_capture_s``: capture time
    t_n of the image, executor clock. ``latency_s``: seconds from launch to the result being ready;
    for a timeout, the time after which the caller gives up. ``stage_timings_s``: read-only
    per-stage durations (seconds, keys ``SOURCE_STAGES``), empty where unknown (a timeout, a
    recording without timings); when present their critical path equals ``latency_s``.
    ``error``: why a non-ok result has no proposal.
    """

    status: str
    proposal: Proposal | None
    t_capture_s: float
    latency_s: float
    stage_timings_s: Mapping[str, float] = field(default_factory=dict)
    error: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise InvalidArgumentError(f"status must be one of {STATUSES}, got {self.status!r}")
        if self.status == STATUS_OK:
            if not isinstance(self.proposal, Proposal):
                raise InvalidArgumentError("an ok result needs a Proposal")
        else:
            if self.proposal is not None:
                raise InvalidArgumentError(f"a {self.status} result carries no proposal")
            if not self.error:
                raise InvalidArgumentError(f"a {self.status} result needs an error message")
        object.__setattr__(self, "t_capture_s", _finite("t_capture_s", self.t_capture_s))
        object.__setattr__(self, "latency_s", _non_negative("latency_s", self.latency_s))
        timings = {str(name): _non_negative(f"stage_timings_s[{name!r}]", value)
                   for name, value in self.stage_timings_s.items()}
        if timings:
            unknown = sorted(set(timings) - set(SOURCE_STAGES))
            if unknown:
                raise InvalidArgumentError(f"unknown stages {unknown}; expected {SOURCE_STAGES}")
            if self.status != STATUS_TIMEOUT:
                path = inference_critical_path_s(timings)
                if abs(path - self.latency_s) > _CRITICAL_PATH_TOLERANCE_S:
                    raise InvalidArgumentError(
                        f"stage timings' critical path {path} s differs from latency_s {self.latency_s} s"
                    )
        object.__setattr__(self, "stage_timings_s", MappingProxyType(timings))


@runtime_checkable
class ProposalSource(Protocol):
    """Anything that answers a proposal request; ``image`` is whatever the source consumes (a
    scripted source ignores it), ``t_capture_s`` the capture time on the executor clock."""

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult: ...


# --------------------------------------------------------------------------------------------
# Latency


@dataclass(frozen=True)
class LatencyDistribution:
    """Simulated latency of one request, split into stages, with failures and timeouts.

    The model-pipeline latency (conditioning, backbone, geometry and head; the paper's measured
    quantity, which excludes instruction rewriting, sec:efficiency) is lognormal with median
    ``p50_s`` and 95th percentile ``p95_s``: log-latency ~ N(mu, sigma^2) with mu = ln P50 and
    sigma = (ln P95 - ln P50) / z_0.95. Default: DiffWAM-Flash on AGX Thor, 1.080 s / 1.101 s.

    Split of a sampled model latency L: the head takes ``head_fraction`` of L, the rest is the
    parallel part, whose prediction branch (conditioning + backbone) is the longer one by default:
    geometry lasts ``geometry_ratio`` times the prediction branch (a ratio above 1 makes geometry
    the critical branch). Conditioning takes ``conditioning_fraction`` of the prediction branch.
    Rewriting (``rewrite_s``, a constant) comes on top of the prediction branch; it defaults to 0
    because the paper's figure excludes it. While the prediction branch is critical the latency
    is L + rewrite_s.

    Each request fails with ``failure_probability`` (full latency, no proposal) or never answers
    with ``timeout_probability``; any answer later than ``timeout_s`` is a timeout too.
    """

    p50_s: float = THOR_FLASH_P50_S
    p95_s: float = THOR_FLASH_P95_S
    head_fraction: float = 0.035
    conditioning_fraction: float = 0.1
    geometry_ratio: float = 0.55
    rewrite_s: float = 0.0
    failure_probability: float = 0.0
    timeout_probability: float = 0.0
    timeout_s: float = 2.5

    def __post_init__(self) -> None:
        p50 = _positive("p50_s", self.p50_s)
        p95 = _positive("p95_s", self.p95_s)
        if p95 < p50:
            raise InvalidArgumentError(f"p95_s ({p95}) must be >= p50_s ({p50})")
        for name in ("head_fraction", "conditioning_fraction"):
            value = _finite(name, getattr(self, name))
            if not 0.0 <= value < 1.0:
                raise InvalidArgumentError(f"{name} must be in [0, 1), got {value}")
        _positive("geometry_ratio", self.geometry_ratio)
        _non_negative("rewrite_s", self.rewrite_s)
        failure = _probability("failure_probability", self.failure_probability)
        timeout = _probability("timeout_probability", self.timeout_probability)
        if failure + timeout > 1.0:
            raise InvalidArgumentError(f"failure + timeout probabilities exceed 1: {failure} + {timeout}")
        _positive("timeout_s", self.timeout_s)

    @property
    def mu_log(self) -> float:
        """Mean of ln(model latency / 1 s)."""
        return math.log(self.p50_s)

    @property
    def sigma_log(self) -> float:
        """Standard deviation of ln(model latency / 1 s)."""
        return (math.log(self.p95_s) - math.log(self.p50_s)) / _Z95

    def stage_timings_from_normal(self, z: float) -> dict[str, float]:
        """Stage durations (s) for the model latency exp(mu + sigma z), z a standard normal draw."""
        model_s = math.exp(self.mu_log + self.sigma_log * z)
        head = self.head_fraction * model_s
        parallel = model_s - head
        if self.geometry_ratio <= 1.0:
            prediction, geometry = parallel, self.geometry_ratio * parallel
        else:
            prediction, geometry = parallel / self.geometry_ratio, parallel
        conditioning = self.conditioning_fraction * prediction
        return {
            REWRITE: self.rewrite_s,
            CONDITIONING: conditioning,
            BACKBONE: prediction - conditioning,
            GEOMETRY: geometry,
            HEAD: head,
        }

    def sample_stage_timings(self, rng: np.random.Generator) -> dict[str, float]:
        return self.stage_timings_from_normal(float(rng.standard_normal()))


# --------------------------------------------------------------------------------------------
# Maneuvers: closed-form camera paths in the capture camera frame C0 (RDF)
#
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
        return _positive(f"{self.maneuver}: {key}", self.number(key, default))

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
    standoff = _non_negative(f"{p.maneuver}: standoff_m", p.number("standoff_m", 2.0))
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
    within_m = _non_negative(f"{p.maneuver}: descend_within_m", p.number("descend_within_m", 1.0))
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


# --------------------------------------------------------------------------------------------
# Scripted source


@dataclass(frozen=True)
class Imperfections:
    """Model-like errors added to scripted proposals; all zero by default (perfect proposals).

    ``noise_std_m``: per-proposal smooth translation error, zero at k = 0; its per-axis standard
    deviation at the horizon end is ``noise_std_m`` (e_k = sigma (a u + b sin(pi u)), u = delta_k /
    horizon, a and b standard normal 3-vectors drawn per proposal). ``scale_bias``: multiplies all
    translations (a metric-scale error). ``disagreement_m``: each request displaces the target by
    this distance in a random horizontal direction (camera x-z plane), independently per request,
    so consecutive proposals disagree about where the target is; a maneuver without a target has
    its path bent by a displacement growing linearly to this distance at the horizon end.
    """

    noise_std_m: float = 0.0
    scale_bias: float = 1.0
    disagreement_m: float = 0.0

    def __post_init__(self) -> None:
        _non_negative("noise_std_m", self.noise_std_m)
        _positive("scale_bias", self.scale_bias)
        _non_negative("disagreement_m", self.disagreement_m)

    @classmethod
    def mild(cls) -> Imperfections:
        """Errors of a model whose consecutive proposals mostly agree: 0.1 m noise, 3 % scale,
        0.15 m target disagreement."""
        return cls(noise_std_m=0.1, scale_bias=1.03, disagreement_m=0.15)

    @classmethod
    def model_like(cls) -> Imperfections:
        """Errors of the order DiffWAM shows (trajectory RMSE about 0.35 m on DiffWAM-1000)."""
        return cls(noise_std_m=0.25, scale_bias=1.08, disagreement_m=0.5)


class ScriptedSource:
    """Closed-form maneuvers (``MANEUVERS``) answered with a simulated latency.

    Every request draws, in this fixed order, from the seeded generator: the outcome, the latency,
    the disagreement direction and the noise, whatever the outcome or maneuver, so a given seed
    and request sequence always gives the same results. The image is ignored.
    """

    def __init__(
        self,
        seed: int = 0,
        latency: LatencyDistribution | None = None,
        imperfections: Imperfections | None = None,
        delta_s: np.ndarray | None = None,
    ) -> None:
        self._rng = np.random.default_rng(seed)
        self.latency = LatencyDistribution() if latency is None else latency
        self.imperfections = Imperfections() if imperfections is None else imperfections
        self.delta_s = default_time_offsets() if delta_s is None else np.array(delta_s, dtype=np.float64)
        check_time_offsets(self.delta_s, self.delta_s.shape[0])
        self.delta_s.setflags(write=False)

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult:
        t_capture_s = _finite("t_capture_s", t_capture_s)
        if not isinstance(condition, Condition):
            raise InvalidArgumentError(f"condition must be a Condition, got {type(condition).__name__}")
        outcome = self._rng.random()
        timings = self.latency.sample_stage_timings(self._rng)
        heading = self._rng.uniform(0.0, 2.0 * math.pi)
        noise = self._rng.standard_normal((2, 3))

        poses = self._poses(condition, heading, noise)  # bad parameters raise even for a failed draw
        latency_s = inference_critical_path_s(timings)
        timeout_s = self.latency.timeout_s
        if outcome < self.latency.timeout_probability:
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, timeout_s, error="no answer (simulated timeout)")
        if latency_s > timeout_s:
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, timeout_s,
                                  error=f"answer after {latency_s:.3f} s > timeout {timeout_s} s")
        if outcome < self.latency.timeout_probability + self.latency.failure_probability:
            return ProposalResult(STATUS_FAILED, None, t_capture_s, latency_s, timings,
                                  error="no usable proposal (simulated model failure)")
        return ProposalResult(STATUS_OK, Proposal(poses, self.delta_s), t_capture_s, latency_s, timings)

    def _poses(self, condition: Condition, heading_rad: float, noise: np.ndarray) -> np.ndarray:
        """The maneuver in the capture camera frame: composed (with the imperfections) in the
        camera's level frame G when the condition says where gravity is, then expressed in C."""
        imperfect = self.imperfections
        params = dict(condition.params)
        R_c_g = level_frame(params.pop(DOWN_C)) if DOWN_C in params else np.eye(3)
        climb_m = float(params.pop(CLIMB_M, 0.0)) if condition.maneuver in _HOLDS_ALTITUDE else 0.0
        params.pop(CLIMB_M, None)
        level = Condition(condition.maneuver, params, condition.mission_id, condition.stage_index)
        shift_g = imperfect.disagreement_m * np.array([math.sin(heading_rad), 0.0, math.cos(heading_rad)])
        target_g = nominal_target_c(level)
        if target_g is not None:
            target_g = R_c_g.T @ target_g + shift_g
        poses = maneuver_poses(level.maneuver, level.params, self.delta_s, target_g)
        u = (self.delta_s / self.delta_s[-1])[:, None]
        translation = poses[:, :3, 3] * imperfect.scale_bias
        if target_g is None:
            translation += u * shift_g
        translation += imperfect.noise_std_m * (u * noise[0] + np.sin(np.pi * u) * noise[1])
        # Back to the cruise altitude within ALTITUDE_RECOVERY_S (G's y is down): soon enough that
        # the part flown before the next handoff already corrects most of it.
        translation[:, 1] -= climb_m * _smootherstep(self.delta_s / ALTITUDE_RECOVERY_S)
        # C0_T_Ck = C_T_G . G0_T_Gk . G_T_C: the camera keeps its tilt against its level frame.
        poses[:, :3, 3] = translation @ R_c_g.T
        poses[:, :3, :3] = R_c_g @ poses[:, :3, :3] @ R_c_g.T
        return poses


# --------------------------------------------------------------------------------------------
# Recorded source

_RECORDING_KEYS = ("poses", "delta_s", "latency_s", "status")


def save_recording(path: str | os.PathLike, results: Sequence[ProposalResult]) -> None:
    """Write ``results`` to an .npz file: ``poses`` (N, 39, 4, 4) and ``delta_s`` (N, 39) (NaN for
    results without a proposal), ``latency_s`` (N,), ``status`` (N,) strings, plus ``error`` (N,)
    strings and ``stage_timings_s`` (N, 5) in ``SOURCE_STAGES`` order (NaN where unknown)."""
    if len(results) == 0:
        raise EmptyError("a recording needs at least one result")
    n_poses = DIFFWAM_POSE_COUNT
    for result in results:
        if result.proposal is not None:
            n_poses = len(result.proposal)
            break
    poses = np.full((len(results), n_poses, 4, 4), np.nan)
    delta = np.full((len(results), n_poses), np.nan)
    timings = np.full((len(results), len(SOURCE_STAGES)), np.nan)
    for i, result in enumerate(results):
        if not isinstance(result, ProposalResult):
            raise InvalidArgumentError(f"results[{i}] is a {type(result).__name__}, not a ProposalResult")
        if result.proposal is not None:
            if len(result.proposal) != n_poses:
                raise InvalidSizeError(f"results[{i}] has {len(result.proposal)} poses, results before it {n_poses}")
            poses[i] = result.proposal.poses_cn_ck
            delta[i] = result.proposal.delta_s
        if result.stage_timings_s:
            timings[i] = [result.stage_timings_s.get(name, np.nan) for name in SOURCE_STAGES]
    np.savez(
        path,
        poses=poses,
        delta_s=delta,
        latency_s=np.array([r.latency_s for r in results]),
        status=np.array([r.status for r in results]),
        error=np.array([r.error for r in results]),
        stage_timings_s=timings,
    )


class RecordedSource:
    """Replays the results of an .npz recording (see ``save_recording``) in order, one per request,
    ignoring the image and condition and stamping each with the request's capture time. The file
    is read and validated when the source is made; a request past the last result raises
    ``EmptyError``."""

    def __init__(self, path: str | os.PathLike) -> None:
        with np.load(path, allow_pickle=False) as data:
            missing = [key for key in _RECORDING_KEYS if key not in data.files]
            if missing:
                raise InvalidArgumentError(f"{path}: recording lacks arrays {missing}")
            poses, delta = data["poses"], data["delta_s"]
            latency, status = data["latency_s"], data["status"]
            error = data["error"] if "error" in data.files else None
            timings = data["stage_timings_s"] if "stage_timings_s" in data.files else None
        n = latency.shape[0]
        if n == 0:
            raise EmptyError(f"{path}: the recording is empty")
        if poses.ndim != 4 or poses.shape[0] != n or poses.shape[2:] != (4, 4):
            raise InvalidSizeError(f"{path}: poses must be ({n}, N, 4, 4), got {poses.shape}")
        expected = {"delta_s": (n, poses.shape[1]), "latency_s": (n,), "status": (n,), "error": (n,),
                    "stage_timings_s": (n, len(SOURCE_STAGES))}
        for name, array in (("delta_s", delta), ("status", status), ("error", error), ("stage_timings_s", timings)):
            if array is not None and array.shape != expected[name]:
                raise InvalidSizeError(f"{path}: {name} must be {expected[name]}, got {array.shape}")
        self._entries: list[tuple[str, Proposal | None, float, dict[str, float], str]] = []
        for i in range(n):
            state = str(status[i])
            if state not in STATUSES:
                raise InvalidArgumentError(f"{path}: status[{i}] is {state!r}, not one of {STATUSES}")
            proposal = Proposal(poses[i], delta[i]) if state == STATUS_OK else None
            stage = {} if timings is None or np.isnan(timings[i]).any() else dict(zip(SOURCE_STAGES, map(float, timings[i])))
            message = str(error[i]) if error is not None else ""
            if state != STATUS_OK and not message:
                message = f"recorded {state}"
            # Validate every entry now, so a bad file fails before flight rather than mid-mission.
            ProposalResult(state, proposal, 0.0, float(latency[i]), stage, message)
            self._entries.append((state, proposal, float(latency[i]), stage, message))
        self._next = 0

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def remaining(self) -> int:
        return len(self._entries) - self._next

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult:
        if self._next >= len(self._entries):
            raise EmptyError(f"recording exhausted: all {len(self._entries)} proposals were replayed")
        state, proposal, latency, stage, message = self._entries[self._next]
        result = ProposalResult(state, proposal, t_capture_s, latency, stage, message)
        self._next += 1
        return result
