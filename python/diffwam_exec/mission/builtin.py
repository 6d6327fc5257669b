"""Built-in missions and building the mission and the proposal source from a configuration.

Built-in missions are laid out relative to where the vehicle is when the executor engages
(position ``p0_ned`` and heading ``yaw0_rad``), so that they fly the same wherever it starts:
"ahead" is along the heading, "left" 90 degrees anticlockwise of it seen from above. Stages
given in a configuration file name their targets in world NED (``target_w``) as they are.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from diffwam_exec.config import ConfigError, ExecutorConfig, MissionConfig
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.mission.stages import PassCrossing, Stage
from diffwam_exec.sources import Imperfections, LatencyDistribution, ProposalSource, RecordedSource, ScriptedSource


def _at(p0_ned: np.ndarray, yaw0_rad: float, ahead_m: float, right_m: float, height_m: float | None,
        ground_down_m: float = 0.0) -> tuple:
    """A point ``ahead_m`` along the heading and ``right_m`` to its right, at ``height_m``
    above the ground (NED down ``ground_down_m``: the home position's, 0 by default), or at the
    start's height if None."""
    c, s = math.cos(yaw0_rad), math.sin(yaw0_rad)
    north = p0_ned[0] + c * ahead_m - s * right_m
    east = p0_ned[1] + s * ahead_m + c * right_m
    down = p0_ned[2] if height_m is None else ground_down_m - height_m
    return (float(north), float(east), float(down))


def _demo(p0: np.ndarray, yaw0: float, ground: float) -> list[Stage]:
    """Pass left of a tree 8 m ahead, orbit it once clockwise seen from above, land on a pad (2 m
    across) beyond it. Clockwise ("left": facing the tree, the vehicle moves to its left) goes on
    the way the pass leaves the vehicle, heading on past the tree's west side; the other sense
    would start the orbit by turning back, and end it heading away from the pad."""
    tree = _at(p0, yaw0, 8.0, 0.0, None)
    return [
        Stage("pass_object", {"target_w": tree, "target_id": "tree", "side": "left"}),
        Stage("orbit", {"target_w": tree, "target_id": "tree", "direction": "left"}),
        Stage("land", {"target_w": _at(p0, yaw0, 16.0, 4.0, 0.0, ground), "target_id": "landing pad", "pad_radius_m": 1.0}),
    ]


def _pass_and_land(p0: np.ndarray, yaw0: float, ground: float) -> list[Stage]:
    """Pass left of a tree 8 m ahead, then land on a mat (2 m across) 16 m ahead."""
    return [
        Stage("pass_object", {"target_w": _at(p0, yaw0, 8.0, 0.0, None), "target_id": "tree", "side": "left"}),
        Stage("land", {"target_w": _at(p0, yaw0, 16.0, 0.0, 0.0, ground), "target_id": "yellow mat", "pad_radius_m": 1.0}),
    ]


def _square(p0: np.ndarray, yaw0: float, ground: float) -> list[Stage]:
    """Forward 5 m and turn right 90 degrees, four times (no landing)."""
    stages = []
    for _ in range(4):
        stages.append(Stage("forward", {"distance_m": 5.0}))
        stages.append(Stage("rotate_in_place", {"direction": "right", "angle_rad": math.pi / 2.0}))
    return stages


BUILT_IN_MISSIONS = {"demo": _demo, "pass-and-land": _pass_and_land, "square": _square}
"""Built-in missions by name: a function of the start position (NED), heading and the ground's
NED down (heights are above it)."""


def _stage_from_table(i: int, table: Mapping[str, object]) -> Stage:
    params = {key: (tuple(value) if isinstance(value, list) else value) for key, value in table.items()
              if key not in ("maneuver", "repetitions")}
    try:
        return Stage(str(table["maneuver"]), params, int(table.get("repetitions", 1)))
    except (InvalidArgumentError, TypeError, ValueError) as error:
        raise ConfigError(f"mission.stages[{i}]: {error}") from None


def mission_stages(mission: MissionConfig, p0_ned, yaw0_rad: float, ground_down_m: float = 0.0) -> list[Stage]:
    """The stages of ``mission``: its own stages if it has them, else the built-in by name, laid
    out from ``p0_ned`` and ``yaw0_rad`` with heights above the ground at NED down
    ``ground_down_m`` (the autopilot's home; PX4's vehicle rests at z = -0.24 m, not 0)."""
    if mission.stages:
        return [_stage_from_table(i, table) for i, table in enumerate(mission.stages)]
    build = BUILT_IN_MISSIONS.get(mission.name)
    if build is None:
        raise ConfigError(f"unknown mission {mission.name!r}; built in: {sorted(BUILT_IN_MISSIONS)}")
    return build(np.asarray(p0_ned, dtype=np.float64), float(yaw0_rad), float(ground_down_m))


def proposal_source(config: ExecutorConfig) -> ProposalSource:
    """The configured source, answering the rewriter's conditions."""
    source = config.source
    if source.kind == "recorded":
        return RecordedSource(source.path)
    # A simulated answer later than its timeout is a timeout: never before twice the P95 (a
    # slow pipeline's every answer timed out at the 2.5 s default).
    latency = LatencyDistribution(p50_s=source.latency_p50_s, p95_s=source.latency_p95_s,
                                  failure_probability=source.failure_probability,
                                  timeout_probability=source.timeout_probability,
                                  timeout_s=max(LatencyDistribution.timeout_s, 2.0 * source.latency_p95_s))
    imperfections = {"mild": Imperfections.mild, "model_like": Imperfections.model_like,
                     "none": Imperfections}[source.imperfections]()
    return ScriptedStageSource(ScriptedSource(source.seed, latency, imperfections))


def describe(stages: Sequence[Stage]) -> list[str]:
    """One line per stage for the terminal."""
    lines = []
    for i, stage in enumerate(stages):
        what = ", ".join(f"{k}={v}" for k, v in stage.params.items() if k != "target_w")
        where = "" if stage.target_w is None else " at NED (" + ", ".join(f"{v:.1f}" for v in stage.target_w) + ")"
        lines.append(f"  {i}: {stage.maneuver}{where}" + (f" [{what}]" if what else ""))
    return lines


def describe_crossing(stage: Stage, crossing: PassCrossing) -> str:
    """A pass_object stage's crossing of its object's line, for the terminal: where the vehicle
    went by and whether that counts."""
    what = stage.params.get("target_id", "object")
    asked = str(stage.params["side"])
    other = "right" if asked == "left" else "left"
    where = f"{crossing.offset_m:.2f} m to its {asked}" if crossing.offset_m >= 0.0 else \
        f"{-crossing.offset_m:.2f} m to its {other}, the wrong side"
    low, high = crossing.band_m
    verdict = "counted" if crossing.counted else f"NOT counted (the stage asks for {low:.2f}-{high:.2f} m to its {asked})"
    return f"passed the {what} {where}: {verdict}"
