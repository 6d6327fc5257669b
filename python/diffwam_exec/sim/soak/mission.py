"""The soak's endless mission: repeating cycles of stages that keep the vehicle within ~25 m of
home however long it flies (``mission_cycle``, ``endless_mission``)."""

from __future__ import annotations

import math

from diffwam_exec.mission.stages import Stage


TICK_S = 0.02
"""Control tick (s)."""
# --------------------------------------------------------------------------------------------
# The endless mission
#
# World NED, metres; the vehicle starts hovering at HOME heading north. Each cycle re-anchors the
# vehicle (approach the south mark, the gate and home, all on the line south of home: near home,
# heading roughly north, 2 m up), passes the tree ahead, runs the stages measured along the
# heading (forward, lateral, s-shape), orbits the tree, turns (rotate,
# forward turn), lands on the pad and climbs back to 2 m. Sides and directions alternate from
# cycle to cycle, so the vehicle stays within ~25 m of home however long the mission runs.
#
# Order matters (the mission must keep progressing for the soak to cover stage changes):
# * a pass needs the object ahead: it comes after three approaches along the same line, each of
#   which turns the heading further towards its target;
# * a forward/lateral/s-shape stage measures its progress along the vehicle's heading as it
#   flies (it used to fix the heading at activation, and one started mid-turn could never
#   complete); they come after the pass, which keeps the heading, so that they fly straight legs;
# * model-like proposals make the altitude random-walk (~0.1-0.3 m per handoff), and this world
#   has no ground: "ascend to 2 m" then "descend to 2 m" puts the vehicle back between 1.9 and
#   2.1 m before the orbit and before the landing (a vehicle below the pad's height beside it
#   would be stuck: the scripted land refuses a pad above the camera);
# * orbit, rotate, forward turn, land, ascend/descend and approach complete from any heading.

HOME_NED = (0.0, 0.0, -2.0)
SOUTH_MARK_NED = (-8.0, 0.0, -2.0)
GATE_NED = (-3.0, 0.0, -2.0)
TREE_NED = (3.5, 0.0, -2.0)
PAD_NED = (6.0, 8.0, 0.0)
CYCLE_MIN_S = 30.0
"""A lower bound on one cycle's flight time (s): enough cycles are generated that the mission
cannot complete within the soak (a cycle takes about 100 s)."""
MAX_STAGE_S = 600.0
"""The mission keeps progressing: no stage may stay active longer than this (s)."""


def back_to_flight_altitude() -> list[Stage]:
    """Two stages that leave the vehicle 1.9-2.1 m up: at least 1.9 m, then at most 2.1 m (one
    of them is complete at once)."""
    return [Stage("ascend", {"altitude_m": 2.0}), Stage("descend", {"altitude_m": 2.0})]


def mission_cycle(k: int) -> list[Stage]:
    """The stages of cycle ``k`` (sides and directions alternate with k)."""
    side = "left" if k % 2 == 0 else "right"
    other = "right" if side == "left" else "left"
    return [
        Stage("approach", {"target_w": SOUTH_MARK_NED, "target_id": "south mark", "standoff_m": 1.0}),
        Stage("approach", {"target_w": GATE_NED, "target_id": "gate", "standoff_m": 1.0}),
        Stage("approach", {"target_w": HOME_NED, "target_id": "home", "standoff_m": 1.0}),
        Stage("pass_object", {"target_w": TREE_NED, "target_id": "tree", "side": side, "clearance_m": 2.0}),
        Stage("forward", {"distance_m": 3.0}),
        Stage("lateral", {"distance_m": 2.0, "direction": side}),
        Stage("s_shape", {"distance_m": 4.0, "direction": other}),
        *back_to_flight_altitude(),
        Stage("orbit", {"target_w": TREE_NED, "target_id": "tree", "direction": other}),
        Stage("rotate_in_place", {"direction": side, "angle_rad": math.pi / 2.0}),
        Stage("forward_turn", {"direction": other, "angle_rad": math.pi / 2.0}),
        *back_to_flight_altitude(),
        # Descending only once within 0.5 m (as the proposal sees the pad), done within 1.5 m.
        Stage("land", {"target_w": PAD_NED, "target_id": "pad", "pad_radius_m": 1.5, "descend_within_m": 0.5}),
        Stage("ascend", {"altitude_m": 2.0}),
    ]


def endless_mission(duration_s: float) -> list[Stage]:
    """Enough cycles that the mission outlasts ``duration_s`` of flight (s)."""
    cycles = int(math.ceil(duration_s / CYCLE_MIN_S)) + 2
    return [stage for k in range(cycles) for stage in mission_cycle(k)]
