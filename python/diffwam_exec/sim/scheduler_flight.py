"""A deterministic simulated flight for the scheduler: a vehicle that flies its committed plan
exactly, a camera frame every ``frame_s``, a control tick every ``tick_s``, and a proposal source
whose results arrive after the latencies of a trace (a straight-ahead proposal each time).

Used by the scheduler's tests and ``tools/bench/bench_scheduler.py``: a whole flight runs in
well under a second on the simulated clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from diffwam_exec.errors import CoreError
from diffwam_exec.core import SAMPLE, Reference
from diffwam_exec.core.geometry import CameraExtrinsic, Pose
from diffwam_exec.scheduling.latency import BACKBONE, STAGES, LatencyModel
from diffwam_exec.planning.lifting import lift_proposal
from diffwam_exec.sources.proposal import Proposal
from diffwam_exec.scheduling.requests import Activated, FallbackEntered, HeldAtEnd
from diffwam_exec.scheduling.planning_job import PlanningJob
from diffwam_exec.scheduling.scheduler import Scheduler, SchedulerConfig
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import TrackingModel


def straight_plan(t0_s: float, t1_s: float, p0_ned, speed_m_s: float) -> Reference:
    """Level flight north at ``speed_m_s`` from ``p0_ned`` over [t0, t1]."""
    t = np.linspace(t0_s, t1_s, max(4, int((t1_s - t0_s) * 4) + 1))
    return Reference.cubic_spline(t, np.column_stack([p0_ned[0] + speed_m_s * (t - t0_s), p0_ned[1] + 0 * t,
                                                      p0_ned[2] + 0 * t]), 0 * t)


def forward_proposal(speed_m_s: float) -> Proposal:
    """39 poses straight along the capture camera's optical axis (+z) at ``speed_m_s``."""
    poses = np.repeat(np.eye(4)[None], 39, axis=0)
    poses[:, 2, 3] = speed_m_s * np.linspace(0.0, 5.0, 39)
    return Proposal(poses)


class SimulatedFlight:
    """``latencies_s`` is cycled over the requests; requests whose index is in ``failures``
    fail. Stage timings report the whole preparation as backbone time. ``planning_s``: each
    result is planned off the control thread and takes this long (``begin_result`` when it
    arrives, ``finish_result`` at the first tick that much later; ticks go on in between; results
    that arrive meanwhile wait, one planner as in the shell); 0 plans at once (``on_result``).

    ``slots``: the model server's parallel slots. None: every request takes its latency whatever
    else is open. An integer c: the server is shared the way a GPU is shared by concurrent
    requests, processor sharing: each request's latency is the work it needs, and while n
    requests are open each progresses at min(1, c / n) of full speed, so two requests on one
    slot take twice as long while both are open."""

    def __init__(self, latencies_s: Sequence[float], failures=(), horizon_s: float = 6.0, speed_m_s: float = 3.0,
                 tick_s: float = 0.02, frame_s: float = 0.1, config: SchedulerConfig | None = None,
                 latency: LatencyModel | None = None, hang=(), estimate_error=None, planning_s: float = 0.0,
                 slots: int | None = None) -> None:
        """``hang``: request indices whose result never comes; ``estimate_error(t_s)``: (9,) added
        to the state estimate (p, v, a), to make the vehicle disagree with its plan."""
        self.speed_m_s = speed_m_s
        self.tick_s = tick_s
        self.frame_s = frame_s
        self.plans: list[tuple[float, Reference]] = [(0.0, straight_plan(0.0, horizon_s, [0.0, 0.0, -10.0], speed_m_s))]
        self.latencies_s = list(latencies_s)
        self.failures = set(failures)
        self.hang = set(hang)
        self.estimate_error = estimate_error
        self.latency = LatencyModel() if latency is None else latency  # an empty model is falsy (len 0)
        self.scheduler = Scheduler(self.plans[0][1], self.latency, TrackingModel.second_order(),
                                   config or SchedulerConfig(tick_period_s=tick_s))
        self.now_s = 0.0
        self.events: list = []
        self._arrivals: list[tuple[float, int]] = []   # (ready at, request id) without slots
        self.slots = slots
        self._serving: dict[int, list[float]] = {}     # with slots: request id -> [launch, work left]
        self._ready: list[tuple[int, float]] = []      # (request id, preparation s) waiting for the planner
        self.planning_s = float(planning_s)
        self._planning: list[tuple[float, PlanningJob, object]] = []  # (done at, job, its outcome)

    def plan_at(self, t_s: float) -> Reference:
        return [plan for start, plan in self.plans if start <= t_s][-1]

    def lift(self, proposal, t_capture_s: float):
        """``proposal`` lifted at the vehicle's pose at ``t_capture_s`` (it flies its plans exactly)."""
        sample = self.plan_at(t_capture_s).evaluate(t_capture_s)
        c, s = math.cos(sample[SAMPLE.yaw]), math.sin(sample[SAMPLE.yaw])
        T_w_b = np.eye(4)
        T_w_b[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T_w_b[:3, 3] = sample[:3]
        return lift_proposal(proposal, CameraExtrinsic(), Pose(T_w_b), t_capture_s)

    def estimate(self) -> StateEstimate:
        """The state estimate now: the plan flown 10 ms ago, plus ``estimate_error``."""
        t = max(0.0, self.now_s - 0.01)
        s = self.plan_at(t).evaluate(t)[SAMPLE.state]
        if self.estimate_error is not None:
            s = s + self.estimate_error(t)
        return StateEstimate(t, s, np.eye(9) * 1e-4)

    def run(self, duration_s: float) -> None:
        """Flies for ``duration_s``; raises AssertionError if the vehicle is ever left without a
        committed reference covering the present."""
        frame_every = round(self.frame_s / self.tick_s)
        for step in range(int(round(duration_s / self.tick_s))):
            self.now_s = step * self.tick_s
            for done in [p for p in self._planning if p[0] <= self.now_s + 1e-12]:
                self._planning.remove(done)
                again = self.scheduler.finish_result(self.now_s, done[1], done[2], self.planning_s, self.estimate())
                if again is not None:  # done too late for its t_h: planned once more
                    self._planning.append((self.now_s + self.planning_s, again, again.run()))
            self._collect_ready()
            while self._ready and not self._planning:
                self._deliver(*self._ready.pop(0))
            if step % frame_every == 0:
                for launch in self.scheduler.on_frame(self.now_s, max(0.0, self.now_s - 0.01)):
                    if launch.request_id in self.hang:
                        continue  # the source never answers
                    latency = self.latencies_s[launch.request_id % len(self.latencies_s)]
                    if self.slots is None:
                        self._arrivals.append((self.now_s + latency, launch.request_id))
                    else:
                        self._serving[launch.request_id] = [self.now_s, latency]
            for action in self.scheduler.on_tick(self.now_s, self.estimate()):
                self.events.append(action)
                if isinstance(action, (Activated, FallbackEntered, HeldAtEnd)):
                    self.plans.append((self.now_s, action.reference))
            committed = self.scheduler.committed
            assert committed.start_s - 1e-9 <= self.now_s <= committed.expiry_s, "vehicle without a valid reference"
        self.scheduler.finish(self.now_s)

    def _collect_ready(self) -> None:
        """Results ready by now, in the order they became ready: after their latency, or, with
        slots, once the server has done their work (processor sharing over the last tick)."""
        for arrival in [a for a in self._arrivals if a[0] <= self.now_s + 1e-12]:
            self._arrivals.remove(arrival)
            self._ready.append((arrival[1], self.latencies_s[arrival[1] % len(self.latencies_s)]))
        if self._serving and self.now_s > 0.0:
            rate = min(1.0, self.slots / len(self._serving))
            for request_id, job in list(self._serving.items()):
                job[1] -= rate * self.tick_s
                if job[1] <= 1e-9:
                    del self._serving[request_id]
                    self._ready.append((request_id, self.now_s - job[0]))

    def _deliver(self, request_id: int, preparation_s: float) -> None:
        """A result to the scheduler: planned at once, or begun and finished later by the planner."""
        timings = dict.fromkeys(STAGES, 0.0)
        timings[BACKBONE] = preparation_s
        failed = request_id in self.failures
        record = self.scheduler.open_request(request_id)
        lifted, rejected = None, ""
        if not failed and record is not None:
            try:
                lifted = self.lift(forward_proposal(self.speed_m_s), record.t_capture_s)
            except (CoreError, ValueError) as error:  # a bad proposal is a rejection, never a crash
                rejected = f"{type(error).__name__}: {error}"
        arguments = (self.now_s, request_id, lifted, self.estimate(), timings, "source crashed" if failed else "",
                     rejected)
        if self.planning_s <= 0.0:
            self.scheduler.on_result(*arguments)
        elif (job := self.scheduler.begin_result(*arguments)) is not None:
            self._planning.append((self.now_s + self.planning_s, job, job.run()))

    def update_intervals_s(self) -> list[float]:
        """The times between consecutive activations (s)."""
        times = [event.t_s for event in self.events if isinstance(event, Activated)]
        return [b - a for a, b in zip(times, times[1:])]

    def waiting_fraction(self) -> float:
        """Time in the fallback (braking or holding) over the flight time."""
        return self.scheduler.summary(0.0, self.now_s)["waiting_fraction"]
