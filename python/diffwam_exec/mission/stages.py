"""A mission's stages in world NED (``Stage``: a maneuver, its parameters and how often), and what
their completion reports (``StageCompletion``, ``PassCrossing``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.checks import count
from diffwam_exec.sources import MANEUVERS, Condition, ParamValue


REPETITIONS_REMAINING = "repetitions_remaining"
"""Condition key of the repetitions the active stage still needs (the rewriter's temporal
constraint)."""

# Keys every stage accepts: which object it is about, and a flight altitude (m above the NED
# origin) the rewriter passes on. A stage's own criterion keys are listed in _KINDS.
_COMMON_KEYS = frozenset({"target_id", "altitude_m"})
ORBIT_KINDS = frozenset({"orbit", "half_orbit"})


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
