"""Capture-time lifting of a proposal into the world frame (paper sec:handoff,
"Capture-time coordinate grounding").

The proposal was predicted from an image captured at t_n, so it is anchored with the body pose
*at t_n* from the pose history, never the pose at activation:

    W_T_Cn  = W_T_B(t_n) B_T_C
    W_T_Ck  = W_T_Cn Cn_T_Ck            (eq:world_transform)
    W_T_Bk  = W_T_Ck (B_T_C)^-1         (eq:body_transform)

The body poses are a motion reference at absolute times t_n + delta_k, not attitude commands.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, replace

import numpy as np

from diffwam_exec import core
from diffwam_exec.errors import InvalidArgumentError, NonFiniteError
from diffwam_exec.core.geometry import CameraExtrinsic, Pose
from diffwam_exec.sources.proposal import Proposal


@dataclass(frozen=True, eq=False)
class LiftedProposal:
    """A proposal in the world frame W (local NED). Arrays are read-only.

    ``t_capture_s``: capture time t_n; ``times_s`` (N,): t_n + delta_k on the executor clock;
    ``T_w_ck`` (N, 4, 4) camera poses; ``T_w_bk`` (N, 4, 4) body FRD poses;
    ``yaw_ned_rad`` (N,) body yaw in NED. ``descends_only``: the mission stage only descends
    (``mission.DESCENDS_ONLY``); the handoff planner keeps the proposal below where the vehicle
    stops descending after t_h (``below_ceiling``).
    """

    t_capture_s: float
    times_s: np.ndarray
    T_w_ck: np.ndarray
    T_w_bk: np.ndarray
    yaw_ned_rad: np.ndarray
    descends_only: bool = False  # the mission stage only goes down: the planner keeps it below the vehicle

    @property
    def p_w_bk(self) -> np.ndarray:
        """(N, 3) body positions in NED, metres."""
        return self.T_w_bk[:, :3, 3]

    def __len__(self) -> int:
        return self.times_s.shape[0]


def _read_only(*arrays: np.ndarray) -> None:
    for array in arrays:
        array.setflags(write=False)


def lift_proposal(
    proposal: Proposal, extrinsic: CameraExtrinsic, T_w_b_capture: Pose, t_capture_s: float
) -> LiftedProposal:
    """Lift with a known body pose ``W_T_B(t_n)``."""
    if not np.isfinite(t_capture_s):
        raise NonFiniteError(f"t_capture_s is {t_capture_s}")
    T_w_ck, T_w_bk, yaw = extrinsic.lifter.lift(T_w_b_capture.matrix, proposal.poses_cn_ck)
    times = t_capture_s + proposal.delta_s
    _read_only(T_w_ck, T_w_bk, yaw, times)
    return LiftedProposal(float(t_capture_s), times, T_w_ck, T_w_bk, yaw)


def lift_proposal_at_capture(
    proposal: Proposal, extrinsic: CameraExtrinsic, history: core.PoseHistory, t_capture_s: float
) -> LiftedProposal:
    """Lift with the body pose interpolated from ``history`` at the capture time ``t_capture_s``.
    A capture time outside the history (beyond its tolerance) raises ``OutOfRangeError``."""
    return lift_proposal(proposal, extrinsic, Pose(history.at(t_capture_s)), t_capture_s)


CEILING_BLEND_M = 0.5
"""Over this much on either side of the ceiling, ``below_ceiling`` blends smoothly from the cap to
the proposal's own altitude (a hard cap would put a kink in the path, whose acceleration peak
would then slow the whole proposal to its limits)."""


def below_ceiling(lifted: LiftedProposal, ceiling_down_m: float, blend_m: float = CEILING_BLEND_M) -> LiftedProposal:
    """``lifted`` with every body (and camera) position moved down to ``ceiling_down_m`` (NED)
    where it lies above it, smoothly: with x the depth of a sample below the ceiling (m, negative
    above) and b = ``blend_m``, its new depth is x S((x + b) / 2b), S the quintic smoothstep: x
    itself from b below on, 0 (the ceiling) from b above on, and between them at most 0.071 b
    above the ceiling (a sample rising through the band from b above may thus rise by that much,
    3.6 cm at the default b). Its curvature peaks at 1.9 / b: a descent at v bends into the cap
    at under 1.9 v^2 / b. (The integral of S, a cap that is monotone everywhere, was tried: it
    lowers everything near the ceiling by up to 0.16 b, and a model-like demo landing then flew
    0.3 m on below its pad.) Itself when nothing comes within b of the ceiling."""
    if not (math.isfinite(ceiling_down_m) and math.isfinite(blend_m) and blend_m > 0.0):
        raise InvalidArgumentError(f"below_ceiling needs a finite ceiling and a positive blend, got "
                                   f"{ceiling_down_m} and {blend_m}")
    z = lifted.T_w_bk[:, 2, 3]
    depth = z - ceiling_down_m
    if np.all(depth >= blend_m):
        return lifted
    u = np.clip((depth / blend_m + 1.0) / 2.0, 0.0, 1.0)
    capped = depth * (u * u * u * (u * (6.0 * u - 15.0) + 10.0))
    lowered = ceiling_down_m + capped - z
    return translated(lifted, np.column_stack([np.zeros_like(lowered), np.zeros_like(lowered), lowered]))


BLEND_OVERSHOOT = 0.0706
"""How far past its bound the blend of ``below_ceiling`` lets a sample through, as a share of
the blend: the least of x S((x + b) / 2b) is -0.07055 b."""


def above_floor(lifted: LiftedProposal, floor_down_m: float, blend_m: float = CEILING_BLEND_M) -> LiftedProposal:
    """``lifted`` with every body (and camera) position moved up where it comes near or below
    ``floor_down_m`` (NED down: the ground less a clearance), to strictly above it: the mirror
    of ``below_ceiling`` about a bound ``BLEND_OVERSHOOT`` x ``blend_m`` above the floor, so
    that the blend's own overshoot stays above the floor (the floor is a limit; the ceiling is
    not). A landing's proposal that a model's depth error takes a few centimetres into the
    clearance would otherwise be refused whole (``handoff.BELOW_FLOOR``). Samples more than
    ``blend_m`` above the bound are unchanged. Itself when nothing comes within reach."""
    if not (math.isfinite(floor_down_m) and math.isfinite(blend_m) and blend_m > 0.0):
        raise InvalidArgumentError(f"above_floor needs a finite floor and a positive blend, got "
                                   f"{floor_down_m} and {blend_m}")
    bound_down_m = floor_down_m - BLEND_OVERSHOOT * blend_m
    z = lifted.T_w_bk[:, 2, 3]
    height = bound_down_m - z  # above the bound: positive (NED down is +z)
    if np.all(height >= blend_m):
        return lifted
    u = np.clip((height / blend_m + 1.0) / 2.0, 0.0, 1.0)
    capped = height * (u * u * u * (u * (6.0 * u - 15.0) + 10.0))
    raised = (bound_down_m - capped) - z
    return translated(lifted, np.column_stack([np.zeros_like(raised), np.zeros_like(raised), raised]))


def translated(lifted: LiftedProposal, shift_w_m: np.ndarray) -> LiftedProposal:
    """``lifted`` with sample k's body and camera positions moved by ``shift_w_m[k]`` (N, 3),
    world NED metres (the camera rides on the body: the same translation); times, attitudes and
    yaws unchanged; the arrays read-only like every lifted proposal's."""
    shift = np.asarray(shift_w_m, dtype=np.float64)
    if shift.shape != (len(lifted), 3):
        raise InvalidArgumentError(f"shift_w_m must be ({len(lifted)}, 3), got {shift.shape}")
    T_w_bk, T_w_ck = np.array(lifted.T_w_bk, copy=True), np.array(lifted.T_w_ck, copy=True)
    T_w_bk[:, :3, 3] += shift
    T_w_ck[:, :3, 3] += shift
    _read_only(T_w_bk, T_w_ck)
    return replace(lifted, T_w_bk=T_w_bk, T_w_ck=T_w_ck)
