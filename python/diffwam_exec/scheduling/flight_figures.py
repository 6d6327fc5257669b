"""What the scheduler's records add up to: the outcome counts, the time spent in the fallback
(waiting) and a flight's summary."""

from __future__ import annotations

import numpy as np

from diffwam_exec.scheduling.requests import ACCEPTED, MISSED_HANDOFF, REJECTED, SUPERSEDED, UNFINISHED


class FlightFigures:
    """``Scheduler``'s figures; they read its ``records`` and ``fallback_intervals``, and this is
    only used as that class's base."""

    def outcome_counts(self) -> dict[str, int]:
        """How many requests ended in each outcome so far."""
        outcomes = {name: 0 for name in (ACCEPTED, REJECTED, MISSED_HANDOFF, UNFINISHED, SUPERSEDED)}
        for record in self.records:
            if record.outcome is not None:
                outcomes[record.outcome] += 1
        return outcomes

    def summary(self, t_start_s: float, t_end_s: float) -> dict:
        """Flight-level figures over [t_start, t_end]: outcome counts, preparation latency d_n
        P50/P95 (s), and the waiting fraction: time braking or holding in the fallback over the
        flight time (the mission wants motion throughout)."""
        preparation = [r.preparation_s for r in self.records if r.preparation_s is not None]
        waited = self.waiting_s(t_start_s, t_end_s)
        duration = t_end_s - t_start_s
        return {"outcomes": self.outcome_counts(), "requests": len(self.records),
                "preparation_p50_s": float(np.percentile(preparation, 50)) if preparation else None,
                "preparation_p95_s": float(np.percentile(preparation, 95)) if preparation else None,
                "waiting_fraction": waited / duration if duration > 0 else 0.0}

    def waiting_s(self, t_start_s: float, t_end_s: float) -> float:
        """Time (s) in the fallback (braking or holding) within [t_start, t_end]."""
        return sum(max(0.0, min(end, t_end_s) - max(start, t_start_s)) for start, end in self.fallback_intervals)
