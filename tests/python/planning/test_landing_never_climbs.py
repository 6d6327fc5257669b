"""A landing never climbs back: lifting.below_ceiling against its closed form, the handoff planner
keeping a descending stage's plan below the vehicle, and model-like landings on MissionFlight
(before: up to 0.85 m back up near the ground, demo seed 3)."""

from __future__ import annotations

import numpy as np
import pytest

from diffwam_exec.core import Reference
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.planning.handoff import plan_handoff
from diffwam_exec.planning.handoff_config import HandoffConfig
from diffwam_exec.planning.lifting import BLEND_OVERSHOOT, CEILING_BLEND_M, LiftedProposal, above_floor, below_ceiling
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.sim.mission_flight import MissionFlight
from diffwam_exec.mission.builtin import BUILT_IN_MISSIONS
from diffwam_exec.sources import Imperfections, ScriptedSource
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import TrackingModel

DELTA = np.linspace(0.0, 5.0, 39)


def lifted_along(t_capture_s: float, path, descends_only: bool = False) -> LiftedProposal:
    times = t_capture_s + DELTA
    T = np.tile(np.eye(4), (len(times), 1, 1))
    T[:, :3, 3] = path(times)
    yaw = np.zeros(len(times))
    for array in (times, T, yaw):
        array.setflags(write=False)
    return LiftedProposal(t_capture_s, times, T.copy(), T, yaw, descends_only)


def test_below_ceiling_caps_above_keeps_below_and_blends_between():
    b = CEILING_BLEND_M
    down = lambda t: np.column_stack([0.2 * t, np.zeros_like(t), -1.5 + 0.4 * (t - 10.0)])  # descending 0.4 m/s
    lifted = lifted_along(10.0, down)
    ceiling = -0.9
    capped = below_ceiling(lifted, ceiling)
    z, new_z = lifted.p_w_bk[:, 2], capped.p_w_bk[:, 2]
    x = z - ceiling
    np.testing.assert_allclose(new_z[x >= b], z[x >= b], atol=1e-15)        # well below: unchanged
    np.testing.assert_allclose(new_z[x <= -b], ceiling, atol=1e-15)         # well above: at the ceiling
    u = np.clip((x + b) / (2 * b), 0, 1)
    np.testing.assert_allclose(new_z, ceiling + x * (6 * u**5 - 15 * u**4 + 10 * u**3), atol=1e-15)
    assert np.max(ceiling - new_z) <= 0.075 * b                              # never more than 7.5 % of b above
    np.testing.assert_allclose(capped.p_w_bk[:, :2], lifted.p_w_bk[:, :2])  # north, east untouched
    np.testing.assert_allclose(capped.T_w_ck[:, :3, 3] - lifted.T_w_ck[:, :3, 3], capped.p_w_bk - lifted.p_w_bk)
    # Smooth: d2z/dx2 of the blend peaks at 1.9 / b, so the spline through the capped samples
    # accelerates no more than about 1.9 x 0.4^2 / b (against 2 m/s^2 of limit).
    spline = Reference.cubic_spline(capped.times_s, capped.p_w_bk, capped.yaw_ned_rad)
    peaks, _, _ = spline.extrema()
    assert peaks[1, 2] < 2.0 * 0.4**2 / b
    assert below_ceiling(lifted, -5.0) is lifted  # nothing near the ceiling: itself
    for bad in ((float("nan"), b), (ceiling, 0.0), (ceiling, float("inf"))):
        with pytest.raises(InvalidArgumentError):
            below_ceiling(lifted, *bad)


def test_above_floor_raises_near_and_below_the_floor_strictly_above_it_and_keeps_the_rest():
    b = CEILING_BLEND_M
    down = lambda t: np.column_stack([0.2 * t, np.zeros_like(t), -1.5 + 0.4 * (t - 10.0)])  # to 0.5 m below 0
    lifted = lifted_along(10.0, down)
    floor = -0.2  # 0.2 m above the ground at 0
    raised = above_floor(lifted, floor)
    z, new_z = lifted.p_w_bk[:, 2], raised.p_w_bk[:, 2]
    bound = floor - BLEND_OVERSHOOT * b
    h = bound - z  # height above the bound
    np.testing.assert_allclose(new_z[h >= b], z[h >= b], atol=1e-15)         # well above: unchanged
    np.testing.assert_allclose(new_z[h <= -b], bound, atol=1e-15)           # well below: on the bound
    u = np.clip((h + b) / (2 * b), 0, 1)
    np.testing.assert_allclose(new_z, bound - h * (6 * u**5 - 15 * u**4 + 10 * u**3), atol=1e-15)
    assert np.all(new_z < floor) and np.max(new_z) > floor - 1e-3             # strictly above the floor, just
    assert np.all(new_z <= np.maximum(z, bound) + 1e-12)                      # only ever raised, to the bound
    np.testing.assert_allclose(raised.p_w_bk[:, :2], lifted.p_w_bk[:, :2])   # north, east untouched
    np.testing.assert_allclose(raised.T_w_ck[:, :3, 3] - lifted.T_w_ck[:, :3, 3], raised.p_w_bk - lifted.p_w_bk)
    assert above_floor(lifted, 5.0) is lifted  # the floor far below: itself
    for bad in ((float("nan"), b), (floor, 0.0), (floor, float("inf"))):
        with pytest.raises(InvalidArgumentError):
            above_floor(lifted, *bad)


def test_a_landing_proposal_into_the_clearance_is_raised_above_the_floor_not_refused():
    # The committed plan descends at 0.4 m/s towards 0.5 m above the ground; the proposal (a
    # model's depth error) goes 5 cm into the 0.2 m clearance: refused whole before, as it still
    # is in a stage that does not only descend. Landing: raised above the floor and accepted
    # (up to ``floor_raise_m`` below the floor).
    t_h = 11.0
    t = np.linspace(8.0, 16.0, 81)
    committed = Reference.cubic_spline(t, np.column_stack([np.zeros_like(t), np.zeros_like(t),
                                                           np.minimum(-2.0 + 0.4 * (t - 8.0), -0.5)]), np.zeros_like(t))
    state = committed.evaluate(t_h - 0.05)
    estimate = StateEstimate(t_h - 0.05, state[0:9], np.eye(9) * 1e-4)
    into_clearance = lambda s: np.column_stack([np.zeros_like(s), np.zeros_like(s),
                                                np.minimum(-1.2 + 0.4 * (s - 10.0), -0.15)])
    config = HandoffConfig(floor_down_m=-0.2)
    refused = plan_handoff(committed, 1, 1, lifted_along(10.0, into_clearance), t_h, estimate,
                           TrackingModel.second_order(), config)
    assert not refused.accepted and refused.reason == "below_floor"
    plan = plan_handoff(committed, 1, 1, lifted_along(10.0, into_clearance, descends_only=True), t_h, estimate,
                        TrackingModel.second_order(), config)
    assert plan.accepted, plan.detail
    lowest = float(np.max(plan.reference.evaluate_many(np.linspace(t_h, plan.reference.expiry_s, 400))[:, 2]))
    assert -0.3 < lowest < -0.2  # down to near the floor, never into it
    # A proposal that goes 1 m into the ground is no depth error but a bad proposal: refused.
    into_ground = lambda s: np.column_stack([np.zeros_like(s), np.zeros_like(s), np.minimum(-1.2 + 0.4 * (s - 10.0), 0.8)])
    dives = plan_handoff(committed, 1, 1, lifted_along(10.0, into_ground, descends_only=True), t_h, estimate,
                         TrackingModel.second_order(), config)
    assert not dives.accepted and dives.reason == "below_floor"


def test_a_descending_stage_is_planned_below_the_vehicle_at_handoff():
    # The committed plan descends at 0.5 m/s, 0.9 m up at t_h; the new proposal was made at the
    # capture altitude, 0.6 m higher, and moves level towards a pad 1.2 m on, then descends.
    t_h = 11.2
    t = np.linspace(8.0, 16.0, 40)
    committed = Reference.cubic_spline(t, np.column_stack([np.zeros(40), np.zeros(40),
                                                           np.minimum(-2.5 + 0.5 * (t - 8.0), 0.0)]), np.zeros(40))

    def level_then_down(t):
        u = np.clip((t - 10.0) / 3.0, 0.0, 1.0)
        north = 1.2 * (10 * u**3 - 15 * u**4 + 6 * u**5)
        z = np.minimum(-1.5 + 0.5 * np.clip(t - 13.0, 0.0, None), 0.0)
        return np.column_stack([north, np.zeros_like(t), z])

    state = committed.evaluate(t_h - 0.05)
    estimate = StateEstimate(t_h - 0.05, state[0:9], np.eye(9) * 1e-4)
    z_h = committed.evaluate(t_h)[2]
    for descends_only in (False, True):
        lifted = lifted_along(10.0, level_then_down, descends_only)
        plan = plan_handoff(committed, 1, 1, lifted, t_h, estimate, TrackingModel.second_order(), HandoffConfig())
        assert plan.accepted, plan.detail
        times = np.linspace(t_h, plan.reference.expiry_s, 400)
        highest = float(np.min(plan.reference.evaluate_many(times)[:, 2]))
        if descends_only:  # never above the altitude at t_h
            assert highest >= z_h - 1e-6, (highest, z_h)
        else:
            assert highest < z_h - 0.3  # the proposal's own altitude: back up


def test_the_ceiling_is_never_below_where_the_committed_plan_comes_to_rest():
    # The committed plan descends at 0.6 m/s and comes to rest 0.15 m lower, 0.5 s after t_h:
    # braking at half the limit from 0.6 m/s would put the ceiling 0.18 m lower, below that.
    t_h = 11.0
    t = np.linspace(8.0, 16.0, 161)
    u = np.clip((t - (t_h - 2.0)) / 2.5, 0.0, 1.0)
    z = -2.0 + 1.35 * (10 * u**3 - 15 * u**4 + 6 * u**5)  # rests at -0.65 from t_h + 0.5 s
    committed = Reference.cubic_spline(t, np.column_stack([np.zeros_like(t), np.zeros_like(t), z]), np.zeros_like(t))
    rest = float(committed.evaluate(16.0)[2])
    assert committed.evaluate(t_h)[5] > 0.3 and rest == pytest.approx(-0.65, abs=1e-3)
    state = committed.evaluate(t_h - 0.05)
    lifted = lifted_along(10.0, lambda s: np.column_stack([0.2 * (s - 10.0), np.zeros_like(s), np.full_like(s, -1.6)]),
                          descends_only=True)
    plan = plan_handoff(committed, 1, 1, lifted, t_h, StateEstimate(t_h - 0.05, state[0:9], np.eye(9) * 1e-4),
                        TrackingModel.second_order(), HandoffConfig())
    assert plan.accepted, plan.detail
    lowest = float(np.max(plan.reference.evaluate_many(np.linspace(t_h, plan.reference.expiry_s, 400))[:, 2]))
    assert lowest <= rest + 0.02  # held where the committed plan rests (the transition's own overshoot aside)


def climb_near_the_ground_m(flight, stage_index: int, below_m: float = 1.0) -> float:
    """Highest rise (m) during the stage once the vehicle is less than ``below_m`` above the
    ground (NED down 0 in the built-in missions)."""
    stages = np.array(flight.log.stage_indices)
    height = -flight.log.positions_ned()[stages == stage_index, 2]
    low = np.flatnonzero(height < below_m)
    if low.size == 0:
        return 0.0
    height = height[low[0]:]
    return float(np.max(height - np.minimum.accumulate(height)))


@pytest.mark.parametrize("mission, seed", [("demo", 3), ("demo", 5), ("pass-and-land", 6)])
def test_model_like_landings_never_climb_back(mission, seed):
    """Before: 0.85 / 0.60 / 0.67 m back up from under 1 m above the ground; now none."""
    start = np.array([0.0, 0.0, -2.0])
    stages = BUILT_IN_MISSIONS[mission](start, 0.0, 0.0)
    flight = MissionFlight(stages, ScriptedStageSource(ScriptedSource(seed, None, Imperfections.model_like())),
                           start_ned=start, tick_s=0.02, mission_id=mission)
    assert flight.run(150.0)["mission_completed"]
    land = next(k for k, stage in enumerate(stages) if stage.maneuver == "land")
    assert climb_near_the_ground_m(flight, land) <= 0.02
