"""What the MAVLink shell measures of its own flight (``FlightStats``): tick lateness, the work
of each tick, decision, warm-up, estimate update and planning as CPU and wall time, and the
setpoint stream's gaps, in bounded memory."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from diffwam_exec.record.distribution import Distribution

LONG_GAPS_KEPT = 1000
"""FlightStats.long_setpoint_gaps: the latest this many are kept."""


@dataclass
class FlightStats:
    """What the shell measured: tick lateness against the schedule (s); the tick's work from its
    wake-up to the setpoint sent (sample, frame, send) as the control thread's CPU time and as
    wall time (which includes waiting for the GIL); the CPU time of each tick's decision (the
    scheduler's actions, taken after the previous tick) and of each warm-up (the tick's sample
    and frame made ahead, and the warm send); the estimate update's CPU time per position
    message (filter, pose history, mission progress, on the receive thread); the CPU time of
    each result's handoff planning (on the planner thread) and of each tick's work after its
    send (frames, checks, the next tick's decision: no planning); the longest gap between
    setpoints sent (s), setpoints sent, ticks skipped after an overrun, and when the long gaps were."""

    # Distributions in bounded memory (percentiles within 1 %): a 30-minute flight's arrays of
    # every value grew 4.3 MB. keep_samples: every value as well, for a benchmark's pairing.
    keep_samples: bool = False
    tick_lateness_s: Distribution = field(init=False)
    tick_work_s: Distribution = field(init=False)       # CPU time of the control thread
    tick_wall_s: Distribution = field(init=False)       # wall time, GIL waits included
    decide_work_s: Distribution = field(init=False)     # CPU time of each tick's decision
    warm_up_work_s: Distribution = field(init=False)    # CPU time of each warm-up
    estimate_work_s: Distribution = field(init=False)   # CPU time per position message
    planning_work_s: Distribution = field(init=False)   # CPU time per result planned
    after_send_work_s: Distribution = field(init=False)  # CPU time of each tick's work after its send
    max_setpoint_gap_s: float = 0.0
    # (clock time sent, gap s) of each setpoint sent more than 1.5 periods after the last, the
    # latest LONG_GAPS_KEPT: when they were, to set beside what else the machine did then.
    long_setpoint_gaps: deque = field(default_factory=lambda: deque(maxlen=LONG_GAPS_KEPT))
    setpoints_sent: int = 0
    ticks_skipped: int = 0

    def __post_init__(self) -> None:
        for name in ("tick_lateness_s", "tick_work_s", "tick_wall_s", "decide_work_s", "warm_up_work_s",
                     "estimate_work_s", "planning_work_s", "after_send_work_s"):
            setattr(self, name, Distribution(self.keep_samples))
