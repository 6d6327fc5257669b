"""The mission manager (paper sec:direct: the task context h_n of eq:prompt_rewrite).

A mission is a sequence of ``Stage``s written in WORLD NED (x north, y east, z down, metres). The
``MissionManager`` holds them and the *verified* progress: it is fed the executed motion
(``update(t_s, p_ned, yaw_rad)``) and advances only on what that motion shows, never on elapsed
time (hovering for an hour completes nothing). It alone declares stages and the mission complete.
A ``PromptRewriter`` turns the active stage into the local ``Condition`` c_n of one request; the
rule-based one keeps target identity, side, distance, altitude, direction and the remaining
repetitions, moves world targets into the capture camera frame and never marks anything done.

The stages are in ``stages``, their completion criteria in ``completion``, the rewriting in
``rewriter``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from diffwam_exec.errors import (
    EmptyError,
    InvalidArgumentError,
    InvalidSizeError,
    NonFiniteError,
    NotIncreasingError,
)
from diffwam_exec.mission.completion import (
    AngleTracker,
    CompletionConfig,
    DistanceTracker,
    PassTracker,
    ReachTracker,
    TRACKERS,
    VELOCITY_WINDOW_S,
)
from diffwam_exec.mission.stages import PassCrossing, Stage, StageCompletion


# --------------------------------------------------------------------------------------------
# Mission manager


class MissionManager:
    """The stages of one mission and their verified progress (the task context h_n).

    ``update`` feeds executed motion samples; stage 0 becomes active with the first sample, each
    later stage with the sample that completed the one before. Only the motion moves progress on.
    """

    def __init__(self, stages: Sequence[Stage], mission_id: str = "", config: CompletionConfig | None = None) -> None:
        stages = tuple(stages)
        if not stages:
            raise EmptyError("a mission needs at least one stage")
        for i, stage in enumerate(stages):
            if not isinstance(stage, Stage):
                raise InvalidArgumentError(f"stages[{i}] is a {type(stage).__name__}, not a Stage")
        if not isinstance(mission_id, str):
            raise InvalidArgumentError(f"mission_id must be a string, got {mission_id!r}")
        self.stages = stages
        self.mission_id = mission_id
        self.config = CompletionConfig() if config is None else config
        self._index = 0
        self._repetitions_done = 0
        self._tracker: AngleTracker | DistanceTracker | PassTracker | ReachTracker | None = None
        self._t_last_s: float | None = None
        self._recent: deque[tuple[float, np.ndarray]] = deque()  # (t, p) of the last VELOCITY_WINDOW_S
        self._history: list[StageCompletion] = []
        self.start_ned: np.ndarray | None = None  # the first sample's position: the cruise altitude is its

    @property
    def active_index(self) -> int:
        """Index of the active stage; ``len(stages)`` once the mission is complete."""
        return self._index

    @property
    def active_stage(self) -> Stage | None:
        return self.stages[self._index] if self._index < len(self.stages) else None

    @property
    def completed(self) -> bool:
        return self._index >= len(self.stages)

    @property
    def repetitions_done(self) -> int:
        """Verified repetitions of the active stage (0 once the mission is complete)."""
        return self._repetitions_done

    @property
    def repetitions_remaining(self) -> int:
        stage = self.active_stage
        return 0 if stage is None else stage.repetitions - self._repetitions_done

    @property
    def history(self) -> tuple[StageCompletion, ...]:
        """Completed stages in order, with the times that completed them."""
        return tuple(self._history)

    @property
    def pass_crossing(self) -> PassCrossing | None:
        """The active pass_object stage's latest forward crossing of the object's line (a new
        object for each crossing), None before one or in another kind of stage."""
        return getattr(self._tracker, "crossing", None)

    def remaining(self, p_ned) -> dict[str, float]:
        """The active stage's parameters that say how much of it is left, seen from ``p_ned``
        (world NED): ``distance_m`` of a forward, lateral, ascend or descend stage (given by
        distance, or the height still to go to its ``altitude_m``), ``angle_rad`` of a rotation
        in place, ``radius_m`` of an orbit once known; empty for other stages, or before the
        stage's first sample."""
        stage = self.active_stage
        remaining = getattr(self._tracker, "remaining", None)
        if stage is None or remaining is None:
            return {}
        return remaining(stage.repetitions, np.asarray(p_ned, dtype=np.float64), self.velocity_ned())

    def velocity_ned(self) -> np.ndarray:
        """The executed samples' mean velocity (3,) over the last ``VELOCITY_WINDOW_S`` (m/s: the
        shortest span of the latest samples that covers it; zero before two samples)."""
        if len(self._recent) < 2 or self._recent[-1][0] <= self._recent[0][0]:
            return np.zeros(3)
        (t0, p0), (t1, p1) = self._recent[0], self._recent[-1]
        return (p1 - p0) / (t1 - t0)

    def update(self, t_s: float, p_ned, yaw_rad: float) -> tuple[StageCompletion, ...]:
        """Feed one executed sample: time ``t_s`` (s, strictly increasing), position ``p_ned``
        (3,) world NED metres, yaw ``yaw_rad`` (NED, rad). Returns the stage completed by this
        sample, if any. After completion samples are still checked and otherwise ignored."""
        t_s = float(t_s)
        yaw_rad = float(yaw_rad)
        p = np.array(p_ned, dtype=np.float64)
        if p.shape != (3,):
            raise InvalidSizeError(f"p_ned must be (3,), got shape {p.shape}")
        if not (math.isfinite(t_s) and math.isfinite(yaw_rad) and np.all(np.isfinite(p))):
            raise NonFiniteError(f"sample has NaN or Inf: t_s={t_s}, p_ned={p}, yaw_rad={yaw_rad}")
        if self._t_last_s is not None and t_s <= self._t_last_s:
            raise NotIncreasingError(f"sample time {t_s} s is not after the previous {self._t_last_s} s")
        self._t_last_s = t_s
        self._recent.append((t_s, p))
        while len(self._recent) > 2 and self._recent[-1][0] - self._recent[1][0] >= VELOCITY_WINDOW_S:
            self._recent.popleft()  # the oldest is not needed to span the window
        if self.start_ned is None:
            self.start_ned = p
        stage = self.active_stage
        if stage is None:
            return ()
        if self._tracker is None:
            self._tracker = TRACKERS[stage.maneuver](stage, self.config, p, yaw_rad)
            return ()
        self._repetitions_done = min(stage.repetitions, max(self._repetitions_done, self._tracker.step(p, yaw_rad)))
        if self._repetitions_done < stage.repetitions:
            return ()
        completion = self._advance(t_s)
        following = self.active_stage
        self._tracker = None if following is None else TRACKERS[following.maneuver](following, self.config, p, yaw_rad)
        return (completion,)

    def confirm_touchdown(self, t_s: float) -> tuple[StageCompletion, ...]:
        """The autopilot's land detector reports the vehicle on the ground at ``t_s`` after a
        hand-over over the pad (MAV_CMD_NAV_LAND): that completes an active land stage, whatever
        the estimate's height above the pad says. The pad's height is the home position's, and an
        autopilot's barometric altitude drifts decimetres from it over a flight (PX4 SIH: 0.4 m),
        so the touchdown-height criterion can miss a vehicle standing on the ground. Returns the
        completion (none if the active stage is not a land stage)."""
        stage = self.active_stage
        if stage is None or stage.maneuver != "land":
            return ()
        completion = self._advance(float(t_s))
        self._tracker = None  # the next stage's tracker starts with its first sample
        return (completion,)

    def _advance(self, t_s: float) -> StageCompletion:
        """The active stage is complete at ``t_s``: recorded, and the next one becomes active
        (its tracker is the caller's to start)."""
        completion = StageCompletion(self._index, self.stages[self._index].maneuver, t_s)
        self._history.append(completion)
        self._index += 1
        self._repetitions_done = 0
        return completion
