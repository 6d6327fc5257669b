"""The proposal-source contract: what the scheduler asks for a trajectory proposal and what it gets
back (paper sec:rewrite, "Parallel proposal inference").

A source answers ``request(image, t_capture_s, condition)`` with a ``ProposalResult``: 39 camera
poses ``Cn_T_Ck`` in the capture camera frame (RDF: x right, y down, z forward), their time offsets
delta_k, the latency and the per-stage durations. The inference stages run as two branches
(eq:predictive_branch_latency, eq:geometry_branch_latency, eq:criticalpath): rewrite ->
conditioning -> backbone on one, geometry concurrently on the other, then the head once both are
ready, so the latency from launch to ready is

    max(rewrite + conditioning + backbone, geometry) + head.

Planning, validation and communication belong to the executor, not to the source.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol, runtime_checkable

import numpy as np

from diffwam_exec.checks import finite, non_negative
from diffwam_exec.errors import InvalidArgumentError, NonFiniteError
from diffwam_exec.scheduling.latency import BACKBONE, CONDITIONING, GEOMETRY, HEAD, REWRITE
from diffwam_exec.sources.proposal import Proposal

SOURCE_STAGES = (REWRITE, CONDITIONING, BACKBONE, GEOMETRY, HEAD)
"""The stages a source reports (names shared with ``diffwam_exec.scheduling.latency``); input, output,
planner, validation and communication are the executor's, and the transfers are folded into the
backbone and geometry stages."""

STATUS_OK = "ok"
STATUS_FAILED = "failed"
STATUS_TIMEOUT = "timeout"
STATUSES = (STATUS_OK, STATUS_FAILED, STATUS_TIMEOUT)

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


def inference_critical_path_s(stage_timings_s: Mapping[str, float]) -> float:
    """``max(rewrite + conditioning + backbone, geometry) + head`` in seconds: the source's part of
    eq:criticalpath (``diffwam_exec.scheduling.latency.critical_path_s`` adds the executor's stages)."""
    missing = [name for name in SOURCE_STAGES if name not in stage_timings_s]
    if missing:
        raise InvalidArgumentError(f"stage timings lack {missing}")
    t = stage_timings_s
    prediction = t[REWRITE] + t[CONDITIONING] + t[BACKBONE]
    return max(prediction, t[GEOMETRY]) + t[HEAD]


# --------------------------------------------------------------------------------------------
# Requests and results


def _param_value(key: str, value: object) -> ParamValue:
    if isinstance(value, str):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return finite(f"params[{key!r}]", value)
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
        object.__setattr__(self, "t_capture_s", finite("t_capture_s", self.t_capture_s))
        object.__setattr__(self, "latency_s", non_negative("latency_s", self.latency_s))
        timings = {str(name): non_negative(f"stage_timings_s[{name!r}]", value)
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
