"""A deterministic mission flight on a simulated clock: ``MissionExecutor`` with a vehicle that
flies the committed reference exactly and a proposal source whose answers arrive after their
own reported latency.

It runs the executor's whole decision path (mission manager, rewriter, source, scheduler,
handoff planner, fallback) with nothing real-time in it, so a multi-stage mission of a minute
runs in a second or two. The MAVLink executor runs the same ``MissionExecutor`` against a
vehicle over a link.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from diffwam_exec.core import SAMPLE
from diffwam_exec.scheduling.executor import MissionExecutor, ProposalRequest, ask_source
from diffwam_exec.record.flight_quality import FlightQuality, flight_quality
from diffwam_exec.core.geometry import CameraExtrinsic
from diffwam_exec.mission.manager import MissionManager
from diffwam_exec.mission.stages import Stage
from diffwam_exec.record.recorder import Recorder
from diffwam_exec.scheduling.latency import LatencyModel
from diffwam_exec.scheduling.scheduler import SchedulerConfig
from diffwam_exec.sources import ProposalSource
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import ReferenceSample

ESTIMATE_COVARIANCE = np.eye(9) * 1e-4
"""The simulated estimate's covariance: 1 cm in position, 1 cm/s, 1 cm/s^2 standard deviations."""


def body_pose(p_ned: np.ndarray, yaw_rad: float) -> np.ndarray:
    """T_w_b (4, 4) of a level vehicle at ``p_ned`` with NED yaw ``yaw_rad``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = p_ned
    return T


@dataclass
class FlightLog:
    """What the flight did, tick by tick: the setpoints (which the vehicle flew exactly) and the
    index of the mission stage in force at each (the number of stages once complete)."""

    setpoints: list[ReferenceSample] = field(default_factory=list)
    stage_indices: list[int] = field(default_factory=list)

    def positions_ned(self) -> np.ndarray:
        return np.array([s.p_ned for s in self.setpoints])

    def velocities_ned(self) -> np.ndarray:
        return np.array([s.v_ned for s in self.setpoints])

    def times_s(self) -> np.ndarray:
        return np.array([s.t_s for s in self.setpoints])

    def quality(self, stages: Sequence[Stage]) -> FlightQuality:
        """The flight-quality metrics of these setpoints (``diffwam_exec.record.flight_quality``)."""
        return flight_quality(self.times_s(), self.positions_ned(), self.velocities_ned(),
                              np.array([s.j_ned for s in self.setpoints]), np.array(self.stage_indices),
                              [stage.maneuver for stage in stages], [stage.target_w for stage in stages])


class MissionFlight:
    """``stages`` flown from ``start_ned`` (hovering, NED yaw ``start_yaw_rad``) with ``source``.

    Each control tick (``tick_s``): the vehicle's pose and state estimate (the reference at the
    tick, the estimate ``estimate_delay_s`` old) go in, results that are due are delivered, a
    frame every ``frame_s`` (captured ``capture_delay_s`` before it is available) may launch a
    request, which the source answers at once with its latency (a timeout: the time the caller
    gives up), delivered that much later; then the tick's setpoint is flown.
    """

    def __init__(self, stages: Sequence[Stage], source: ProposalSource, start_ned=(0.0, 0.0, -2.0),
                 start_yaw_rad: float = 0.0, extrinsic: CameraExtrinsic | None = None, tick_s: float = 0.02,
                 frame_s: float = 0.1, capture_delay_s: float = 0.01, config: SchedulerConfig | None = None,
                 recorder: Recorder | None = None, mission_id: str = "mission",
                 latency: LatencyModel | None = None) -> None:
        """``latency``: the scheduler's latency model (default: ``LatencyModel()``)."""
        self.source = source
        self.tick_s = tick_s
        self.frame_every = max(1, round(frame_s / tick_s))
        self.capture_delay_s = capture_delay_s
        self.log = FlightLog()
        self._step = 0
        self._arrivals: list[tuple[float, int, object]] = []
        p0 = np.array(start_ned, dtype=np.float64)
        estimate = StateEstimate(0.0, np.concatenate([p0, np.zeros(6)]), ESTIMATE_COVARIANCE)
        self.executor = MissionExecutor(MissionManager(stages, mission_id), extrinsic or CameraExtrinsic(), 0.0,
                                        body_pose(p0, start_yaw_rad), estimate,
                                        config=config or SchedulerConfig(tick_period_s=tick_s), recorder=recorder,
                                        latency=latency)
        self.stages = tuple(stages)
        self._log_tick(0.0)

    @property
    def now_s(self) -> float:
        return self._step * self.tick_s

    @property
    def mission(self) -> MissionManager:
        return self.executor.mission

    def step(self) -> None:
        """One control tick."""
        self._step += 1
        now = self.now_s
        state = self.executor.scheduler.committed.evaluate(now)  # the vehicle flies the plan exactly
        self.executor.on_pose(now, body_pose(state[SAMPLE.p], state[SAMPLE.yaw]))
        self.executor.on_estimate(StateEstimate(now, state[0:9], ESTIMATE_COVARIANCE))
        for arrival in sorted(a for a in self._arrivals if a[0] <= now + 1e-12):
            self._arrivals.remove(arrival)
            self.executor.on_result(now, arrival[1], arrival[2])
        if self._step % self.frame_every == 0:
            for request in self.executor.on_frame(now, now - self.capture_delay_s, None):
                self._launch(now, request)
        self._log_tick(now)

    def _log_tick(self, now_s: float) -> None:
        self.log.setpoints.append(self.executor.on_tick(now_s).setpoint)
        self.log.stage_indices.append(self.mission.active_index)

    def quality(self) -> FlightQuality:
        return self.log.quality(self.stages)

    def _launch(self, now_s: float, request: ProposalRequest) -> None:
        result = ask_source(self.source, request, lambda: 0.0)
        self._arrivals.append((now_s + result.latency_s, request.request_id, result))

    def run(self, max_duration_s: float, settle_s: float = 2.0) -> dict:
        """Fly until the mission is complete and ``settle_s`` more have passed, or for
        ``max_duration_s``; returns the executor's summary."""
        t_done = None
        while self.now_s < max_duration_s:
            self.step()
            if t_done is None and self.mission.completed:
                t_done = self.now_s
            if t_done is not None and self.now_s >= t_done + settle_s:
                break
        return self.executor.finish(self.now_s)
