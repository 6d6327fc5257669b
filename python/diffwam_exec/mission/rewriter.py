"""Prompt rewriting (paper eq:prompt_rewrite: c_n = Q(I_n, I, h_n)): the active stage as the local
``Condition`` of one request, in the capture camera frame (``RuleBasedRewriter``), the scripted
source run on those conditions (``ScriptedStageSource``), and what a stage does to a lifted
proposal (``held_in_place``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from diffwam_exec.errors import (
    EmptyError,
    InvalidArgumentError,
    InvalidSizeError,
    NonFiniteError,
    NotRotationError,
)
from diffwam_exec.checks import ROTATION_TOLERANCE, non_negative  # the tolerance: also |det R - 1| of a capture pose
from diffwam_exec.planning.lifting import LiftedProposal
from diffwam_exec.sources import CLIMB_M, DOWN_C, MANEUVERS, Condition, ParamValue, ProposalResult, ProposalSource
from diffwam_exec.mission.manager import MissionManager
from diffwam_exec.mission.stages import REPETITIONS_REMAINING, Stage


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
