"""A result's handoff planning taken out of the scheduler, so that it can run on any thread: the
planner with snapshots of everything it reads (``PlanningJob``), and the plan it made while that
plan waits for its t_h (``Pending``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from diffwam_exec.core import Reference
from diffwam_exec.errors import CoreError
from diffwam_exec.planning.handoff_config import HandoffConfig, HandoffPlan
from diffwam_exec.planning.lifting import LiftedProposal
from diffwam_exec.estimation.state_estimation import StateEstimate
from diffwam_exec.planning.trajectory import TrackingModel
from diffwam_exec.scheduling.launching import Deadline
from diffwam_exec.scheduling.requests import RequestRecord


@dataclass
class Pending:
    record: RequestRecord
    plan: HandoffPlan
    deadline: Deadline  # the plan's e and R, found once (R is a ruckig brake without a terminal tail)


@dataclass(frozen=True)
class PlanningJob:
    """A result's handoff planning, taken out of the scheduler (``Scheduler.begin_result``): the
    planner and its inputs, all snapshots nothing changes afterwards, so ``run()`` is pure and
    may run on any thread. ``stage_timings_s``: the source's, the latency model's once the
    planner stage is known (``finish_result``)."""

    record: RequestRecord
    planner: Callable[..., HandoffPlan]
    t_handoff_s: float         # the record's t_h when the job was made (a re-plan moves the record's)
    committed: Reference
    committed_plan_id: int
    lifted: LiftedProposal
    estimate: StateEstimate
    model: TrackingModel
    config: HandoffConfig
    earlier_plans: tuple[Reference, ...]
    previous_proposal: Reference | None
    stage_timings_s: dict | None
    planned_s: float = 0.0     # planning time already spent on this result (a re-plan's first)
    replans: int = 0           # how often it was planned again for a later t_h

    def run(self) -> HandoffPlan | Exception:
        """The plan, or the error that made planning impossible (a bad proposal: a rejection,
        never a crash; anything else is raised)."""
        try:
            return self.planner(self.committed, self.committed_plan_id, self.record.planned_against_plan_id,
                                self.lifted, self.t_handoff_s, self.estimate, self.model, self.config,
                                self.earlier_plans, previous_proposal=self.previous_proposal)
        except (CoreError, ValueError) as error:
            return error
