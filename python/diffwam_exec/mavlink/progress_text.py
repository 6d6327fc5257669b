"""What a flight says while it flies and when it ends: the progress line, each pass by an object,
each refused request with its reason, and the summary table."""

from __future__ import annotations


from diffwam_exec.mission.builtin import describe_crossing
from diffwam_exec.record.report import summary_table
from diffwam_exec.scheduling.requests import ACCEPTED, MISSED_HANDOFF, REJECTED, SUPERSEDED, UNFINISHED


class ProgressText:
    """``MavlinkExecutor``'s text; it reads the shell's state (``core``, ``stats``, ``summary``)
    and is only used as that class's base."""

    def _shell_stats(self) -> dict:
        """The shell's own figures for the summary."""
        lateness = self.stats.tick_lateness_s
        return {"tick_lateness_p50_ms": 1e3 * lateness.percentile(50), "tick_lateness_p99_ms": 1e3 * lateness.percentile(99),
                "max_setpoint_gap_s": self.stats.max_setpoint_gap_s, "setpoints_sent": self.stats.setpoints_sent,
                "frames_received": self.frames_received, "frames_dropped": self.frames_dropped,
                "link_rejected": dict(self.link.rejected)}

    def progress_line(self, now: float) -> str:
        core = self.core
        mission = core.mission
        stage = mission.active_stage
        counts = core.scheduler.outcome_counts()
        waited = core.scheduler.waiting_s(core.t_start_s, now)
        where = "complete" if stage is None else f"{mission.active_index}/{len(mission.stages)} {stage.maneuver}"
        line = (f"[{now - core.t_start_s:6.1f} s] stage {where:<18} | requests {len(core.scheduler.records):3d}: "
                f"{counts[ACCEPTED]} accepted, {counts[REJECTED]} rejected, {counts[MISSED_HANDOFF]} missed, "
                f"{counts[UNFINISHED]} unfinished, {counts[SUPERSEDED]} superseded | waiting {waited:4.1f} s")
        silent = self.frame_watchdog.silent_for(now)
        if core.engaged and not mission.completed and silent > self.frame_watchdog.silence_s:
            line += f" | NO FRAMES for {silent:.1f} s"
        return line

    def _say_pass_crossings(self, t0_s: float) -> None:
        """Each pass by a pass_object stage's object, once, with whether it counted: a pass that
        did not leaves the stage open, and the output says why."""
        for t_s, index, crossing in self.core.pass_crossings[self._crossings_said:]:
            stage = self.core.mission.stages[index]
            self._say(f"[{t_s - t0_s:6.1f} s] stage {index} {stage.maneuver}: {describe_crossing(stage, crossing)}")
            self._crossings_said += 1

    def _say_refusals(self) -> None:
        for line in self.refusal_lines():
            self._say(line)

    def refusal_lines(self) -> list[str]:
        """One line per request rejected or missing its handoff since the last call, with the
        reason: the progress line counts them, this says why (a tracking error, a plan below the
        floor, ...)."""
        records = self.core.scheduler.records
        lines = []
        for record in records[self._refusals_open_from:]:
            if record.outcome in (REJECTED, MISSED_HANDOFF) and record.request_id not in self._refusals_said:
                self._refusals_said.add(record.request_id)
                lines.append(f"  request {record.request_id} {record.outcome}: {record.reason}")
        while self._refusals_open_from < len(records) and records[self._refusals_open_from].outcome is not None:
            self._refusals_said.discard(records[self._refusals_open_from].request_id)
            self._refusals_open_from += 1
        return lines

    def summary_table(self) -> str:
        s = self.summary
        shell_rows = [("setpoints sent", str(self.stats.setpoints_sent)),
                      ("tick lateness P50 / P99", f"{s['tick_lateness_p50_ms']:.2f} / {s['tick_lateness_p99_ms']:.2f} ms"),
                      ("longest setpoint gap", f"{1e3 * s['max_setpoint_gap_s']:.1f} ms")]
        dropped = s.get("link_rejected", {})
        shell_rows.append(("link messages dropped", ", ".join(f"{n} {why}" for why, n in sorted(dropped.items()))
                           if dropped else "none"))
        return "summary\n" + summary_table(s, shell_rows)
