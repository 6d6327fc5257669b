"""The handoff scenario the tests and ``tools/bench/bench_handoff.py`` share: level flight north,
a proposal captured at T_CAPTURE that flies on along an arc, an estimate near the reference, a
handoff at T_HANDOFF; and the transition QP's settings for a set of limits."""

from __future__ import annotations

import math

import numpy as np

from diffwam_exec import CameraExtrinsic, Pose, Proposal, core, lift_proposal
from diffwam_exec.core import Reference
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.limits import MotionLimits

SPEED = 3.0
T_CAPTURE = 2.0
T_HANDOFF = 3.0


def straight_committed(speed: float = SPEED) -> Reference:
    """Level flight north at `speed`, 10 m up, over [0, 10] s."""
    t = np.linspace(0.0, 10.0, 41)
    return Reference.cubic_spline(t, np.column_stack([speed * t, np.zeros_like(t), np.full_like(t, -10.0)]),
                                  np.zeros_like(t))


def arc_proposal(speed: float = SPEED, yaw_rate: float = 0.1) -> np.ndarray:
    """A camera flying forward at `speed` while yawing right at `yaw_rate` (camera frame)."""
    delta = np.linspace(0.0, 5.0, 39)
    poses = np.repeat(np.eye(4)[None], 39, axis=0)
    for k, d in enumerate(delta):
        h = yaw_rate * d
        c, s = math.cos(h), math.sin(h)
        poses[k, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        radius = speed / yaw_rate
        poses[k, :3, 3] = [radius * (1 - c), 0.0, radius * s]
    return poses


def scenario(speed=SPEED, proposal_speed=SPEED, yaw_rate=0.1, estimate_offset=0.05):
    committed = straight_committed(speed)
    T_w_b = np.eye(4)
    T_w_b[:3, 3] = committed.evaluate(T_CAPTURE)[:3]
    lifted = lift_proposal(Proposal(arc_proposal(proposal_speed, yaw_rate)), CameraExtrinsic(), Pose(T_w_b), T_CAPTURE)
    estimate = StateEstimate(2.9, committed.evaluate(2.9)[:9] + estimate_offset, np.eye(9) * 0.01)
    return committed, lifted, estimate


def settings_for(limits: MotionLimits = MotionLimits(), continuous_acceleration=True):
    return core.transition_settings(limits.velocity, limits.acceleration, limits.jerk,
                                    continuous_acceleration=continuous_acceleration)
