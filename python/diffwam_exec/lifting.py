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

from dataclasses import dataclass

import numpy as np

from diffwam_exec import core
from diffwam_exec.errors import NonFiniteError
from diffwam_exec.geometry import CameraExtrinsic, Pose
from diffwam_exec.proposal import Proposal


@dataclass(frozen=True, eq=False)
class LiftedProposal:
    """A proposal in the world frame W (local NED). Arrays are read-only.

    ``t_capture_s``: capture time t_n; ``times_s`` (N,): t_n + delta_k on the executor clock;
    ``T_w_ck`` (N, 4, 4) camera poses; ``T_w_bk`` (N, 4, 4) body FRD poses;
    ``yaw_ned_rad`` (N,) body yaw in NED.
    """

    t_capture_s: float
    times_s: np.ndarray
    T_w_ck: np.ndarray
    T_w_bk: np.ndarray
    yaw_ned_rad: np.ndarray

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
