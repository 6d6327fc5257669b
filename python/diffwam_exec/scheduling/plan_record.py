"""The flight record's ``PLAN`` message: a committed plan, why it was committed, and the plan itself
sampled densely enough to draw and check it afterwards."""

from __future__ import annotations


import numpy as np

from diffwam_exec.core import SAMPLE, Reference
from diffwam_exec.planning.handoff_config import HandoffPlan


PLAN_SAMPLE_STEP_S = 0.1
"""Spacing of the dense sample of a committed plan in its ``PLAN`` record (s)."""


def plan_message(plan_id: int, plan: Reference, why: str, request_id: int | None, reserve_s: float,
                 handoff: HandoffPlan | None = None) -> dict:
    """The ``PLAN`` record of a committed plan: its id, why it was committed ("initial",
    "handoff" from request ``request_id``, "fallback", "end_hold" after the mission), its span, its reserve R and the plan
    sampled every ``PLAN_SAMPLE_STEP_S`` (and at its expiry): times (s), NED p (m), v (m/s),
    a (m/s^2) and yaw (rad). A hold of 30 s is 300 samples; the record stays small. A handoff's
    plan also carries its transition: duration (s, from t_h = start_s), the proposal samples it
    skipped as covered and connected to, its timing shift, and how far the proposal's stop was
    moved up to the committed plan's (m)."""
    times = plan.start_s + PLAN_SAMPLE_STEP_S * np.arange(int((plan.expiry_s - plan.start_s) / PLAN_SAMPLE_STEP_S) + 1)
    times = np.append(times[times < plan.expiry_s], plan.expiry_s)
    samples = plan.evaluate_many(times)
    message = {"plan_id": plan_id, "why": why, "request_id": request_id, "start_s": plan.start_s,
               "expiry_s": plan.expiry_s, "reserve_s": reserve_s, "t_s": times, "p_ned": samples[:, SAMPLE.p],
               "v_ned": samples[:, SAMPLE.v], "a_ned": samples[:, SAMPLE.a], "yaw_rad": samples[:, SAMPLE.yaw]}
    if handoff is not None:
        message.update(transition_duration_s=handoff.transition_duration_s, covered_index=handoff.covered_index,
                       connection_index=handoff.connection_index, timing_shift_s=handoff.timing_shift_s,
                       stop_moved_m=handoff.stop_moved_m, retreat_cut_m=handoff.retreat_cut_m,
                       acceleration_continuous=handoff.acceleration_continuous)
    return message
