"""Proposal sources: the contract, the scripted maneuvers and their source, recordings, and the
worker that runs a source off the control loop.

``ScriptedSource`` (maneuvers written in closed form, with a latency distribution, failures,
timeouts and optional model-like imperfections) and ``RecordedSource`` (replays a file written by
``save_recording``) answer the contract of ``diffwam_exec.sources.contract``.
"""

from diffwam_exec.sources.contract import (
    CLIMB_M,
    DOWN_C,
    SOURCE_STAGES,
    STATUS_FAILED,
    STATUS_OK,
    STATUS_TIMEOUT,
    STATUSES,
    Condition,
    ParamValue,
    ProposalResult,
    ProposalSource,
    inference_critical_path_s,
)
from diffwam_exec.sources.maneuvers import MANEUVERS, ORBIT_RADIUS_SETTLE_S, PASS_WIDTH_M, level_frame, maneuver_poses
from diffwam_exec.sources.recorded import RecordedSource, save_recording
from diffwam_exec.sources.scripted import ALTITUDE_RECOVERY_S, Imperfections, ScriptedSource
from diffwam_exec.sources.simulated_latency import LatencyDistribution

__all__ = [
    "ALTITUDE_RECOVERY_S", "CLIMB_M", "DOWN_C", "Imperfections", "LatencyDistribution", "MANEUVERS",
    "ORBIT_RADIUS_SETTLE_S", "PASS_WIDTH_M", "ParamValue", "ProposalResult", "ProposalSource", "RecordedSource",
    "SOURCE_STAGES", "STATUSES", "STATUS_FAILED", "STATUS_OK", "STATUS_TIMEOUT", "Condition", "ScriptedSource",
    "inference_critical_path_s", "level_frame", "maneuver_poses", "save_recording",
]
