"""The demo that ``diffwam-exec --sim`` runs until the MAVLink executor exists.

A simulated vehicle flies a level circle; its body poses fill a pose history at the telemetry
rate. An image is captured at t_n, a synthetic proposal (the camera flying a gentle arc) arrives
``latency_s`` later, and is lifted into NED with the pose at the capture time, as the paper
requires, and, for contrast, with the pose at arrival, which misplaces the whole proposal.
Then the handoff from the circle (the committed reference) to the lifted proposal is planned:
Phi, the covered prefix, the transition QP, and the acceptance checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diffwam_exec.core import SAMPLE, PoseHistory, Reference
from diffwam_exec.planning.handoff import plan_handoff
from diffwam_exec.planning.handoff_config import HandoffPlan
from diffwam_exec.core.geometry import CameraExtrinsic, Pose
from diffwam_exec.planning.lifting import LiftedProposal, lift_proposal, lift_proposal_at_capture
from diffwam_exec.sources.proposal import Proposal, default_time_offsets
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import TrackingModel


@dataclass(frozen=True)
class CircleFlight:
    """Level circle about the NED origin: radius (m), speed (m/s), altitude above origin (m)."""

    radius_m: float = 20.0
    speed_m_s: float = 5.0
    altitude_m: float = 10.0

    def T_w_b(self, t_s: float) -> np.ndarray:
        angle = self.speed_m_s / self.radius_m * t_s
        yaw = angle + math.pi / 2  # heading along the counter-clockwise tangent (seen from above)
        T = np.eye(4)
        c, s = math.cos(yaw), math.sin(yaw)
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = [self.radius_m * math.cos(angle), self.radius_m * math.sin(angle), -self.altitude_m]
        return T


def synthetic_arc_proposal(speed_m_s: float = 3.0, yaw_rate_rad_s: float = 0.15) -> Proposal:
    """A camera flying forward (its +z) while yawing right (about its +y, down)."""
    delta = default_time_offsets()
    poses = np.repeat(np.eye(4)[np.newaxis], delta.shape[0], axis=0)
    for k, t in enumerate(delta):
        heading = yaw_rate_rad_s * t
        c, s = math.cos(heading), math.sin(heading)
        poses[k, :3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
        if yaw_rate_rad_s == 0.0:
            forward, right = speed_m_s * t, 0.0
        else:
            radius = speed_m_s / yaw_rate_rad_s
            forward, right = radius * math.sin(heading), radius * (1.0 - math.cos(heading))
        poses[k, :3, 3] = [right, 0.0, forward]
    return Proposal(poses, delta)


def run(t_capture_s: float = 10.0, latency_s: float = 1.0, telemetry_hz: float = 50.0) -> tuple[LiftedProposal, LiftedProposal]:
    flight = CircleFlight()
    extrinsic = CameraExtrinsic.forward(pitch_down_rad=0.0, lever_arm_b_m=(0.10, 0.0, 0.05))
    history = PoseHistory(capacity=4096, tolerance_s=0.5 / telemetry_hz)
    t_arrival_s = t_capture_s + latency_s
    times = np.arange(0.0, t_arrival_s + 1e-9, 1.0 / telemetry_hz)
    history.push_many(times, np.stack([flight.T_w_b(t) for t in times]))

    proposal = synthetic_arc_proposal(speed_m_s=5.0, yaw_rate_rad_s=0.2)  # roughly the flight's own motion
    at_capture = lift_proposal_at_capture(proposal, extrinsic, history, t_capture_s)
    at_arrival = lift_proposal(proposal, extrinsic, Pose(history.at(t_arrival_s)), t_capture_s)
    return at_capture, at_arrival


def plan_demo_handoff(lifted: LiftedProposal, t_handoff_s: float) -> HandoffPlan:
    """The handoff at ``t_handoff_s`` from the circle, flown with a small tracking error."""
    flight = CircleFlight()
    times = np.arange(0.0, t_handoff_s + 10.0, 0.25)
    poses = np.stack([flight.T_w_b(t) for t in times])
    committed = Reference.cubic_spline(times, poses[:, :3, 3], np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    t_estimate = t_handoff_s - 0.1
    estimate = StateEstimate(t_estimate, committed.evaluate(t_estimate)[SAMPLE.state] + 0.05, np.eye(9) * 0.01)
    return plan_handoff(committed, 1, 1, lifted, t_handoff_s, estimate, TrackingModel.second_order())


def main(t_capture_s: float = 10.0, latency_s: float = 1.0) -> int:
    at_capture, at_arrival = run(t_capture_s, latency_s)
    print("diffwam-exec --sim: capture-time lifting and handoff demo (the MAVLink executor is not built yet)")
    print("  simulated vehicle: level circle r=20 m at 5 m/s, 10 m up; forward camera 0.10 m ahead, 0.05 m below the body origin")
    print(f"  image captured at t_n = {t_capture_s:.2f} s; proposal of {len(at_capture)} poses arrives at "
          f"{t_capture_s + latency_s:.2f} s")
    print("   k   t [s]    north [m]   east [m]   down [m]   yaw [deg]")
    for k in range(0, len(at_capture), 6):
        n, e, d = at_capture.p_w_bk[k]
        print(f"  {k:2d}  {at_capture.times_s[k]:6.2f}  {n:10.3f} {e:10.3f} {d:10.3f} {math.degrees(at_capture.yaw_ned_rad[k]):10.2f}")
    offset = np.linalg.norm(at_arrival.p_w_bk - at_capture.p_w_bk, axis=1)
    yaw_error = np.degrees(np.abs(np.angle(np.exp(1j * (at_arrival.yaw_ned_rad - at_capture.yaw_ned_rad)))))
    print(f"  lifting with the arrival-time pose instead would misplace the proposal by "
          f"{offset.min():.2f}-{offset.max():.2f} m and {yaw_error.max():.1f} deg of yaw")
    t_handoff = t_capture_s + latency_s + 0.1
    plan = plan_demo_handoff(at_capture, t_handoff)
    if not plan.accepted:
        print(f"  handoff at {t_handoff:.2f} s rejected: {plan.reason} ({plan.detail})")
        return 1
    print(f"  handoff at t_h = {t_handoff:.2f} s accepted: prefix covered up to sample {plan.covered_index}, "
          f"transition of {plan.transition_duration_s:.2f} s (ruckig bound {plan.minimum_duration_s:.2f} s) "
          f"to sample {plan.connection_index}, proposal timing moved by {plan.timing_shift_s:+.2f} s")
    joined = 3 if plan.acceleration_continuous else 2
    names = ("position", "velocity", "acceleration")[:joined]
    print(f"  continuity ({', '.join(names)}) at t_h: {max(plan.residuals['handoff'][:joined]):.1e}, at the connection: "
          f"{max(plan.residuals['connection'][:joined]):.1e}; new plan until {plan.reference.expiry_s:.2f} s")
    return 0
