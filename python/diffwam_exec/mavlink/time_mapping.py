"""Autopilot boot time to the executor's clock, with the autopilot clock's rate: fitted from
TIMESYNC round trips, or from telemetry arrivals where the autopilot does not answer TIMESYNC."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from diffwam_exec.mavlink.protocol import LinkError


UNFITTED_DRIFT_BOUND = 0.1
"""How fast an autopilot clock may drift from ours before its rate is fitted (s/s): a lockstep
SITL on a busy machine runs at 0.87-0.94x real time (issue 21)."""


class TimeMapping:
    """Autopilot boot time (s) -> executor clock (s), with the autopilot clock's rate:

        t_exec = t_autopilot + offset + skew * (t_autopilot - t_ref)

    ``skew`` is how much faster the executor clock runs than the autopilot's (+0.1: the
    autopilot's clock runs at 1/1.1 of real time, as a lockstep SITL behind real time does).

    From TIMESYNC round trips, each sample's offset is (t_send + t_receive) / 2 - t_autopilot,
    exact when the two legs take equally long. Only samples whose round trip is close to the
    shortest in the window count (the least queueing), or the shorter half of them where few
    are (a loaded machine's scheduling delays); with at least ``min_fit_span_s`` of
    them, offset and skew are a least-squares line through them, else the offset is that of the
    latest ``recent`` samples whose error bound (half the round trip, plus the drift since) is
    least. Without TIMESYNC answers, it falls back to the telemetry fit: arrival - stamp,
    whose lower envelope (the minimum of each second) is the offset plus the shortest one-way
    delay (so the estimate errs late by that delay, a fraction of a ms on loopback or a wired
    link), fitted the same way. The mapping in use is one tuple, replaced whole by the adds (the
    receive thread): the control tick's conversion is one read."""

    def __init__(self, window: int = 32, fit_window_s: float = 60.0, min_fit_span_s: float = 3.0,
                 recent: int = 4) -> None:
        self._timesync: deque[tuple[float, float, float]] = deque(maxlen=2 * window)  # (t_ap, round trip, offset)
        self._arrivals: deque[tuple[float, float]] = deque(maxlen=window * 8)       # (t_ap, arrival - t_ap)
        self._envelope: dict[int, tuple[float, float]] = {}  # second of t_ap -> its (t_ap, least delay)
        self.fit_window_s = float(fit_window_s)
        self.min_fit_span_s = float(min_fit_span_s)
        self.recent = int(recent)
        self._map: tuple[float, float, float] | None = None  # (t_ref autopilot, offset at t_ref, skew)

    @property
    def synchronised(self) -> bool:
        return self._map is not None

    @property
    def source(self) -> str:
        return "timesync" if self._timesync else ("telemetry" if self._arrivals else "none")

    @property
    def skew(self) -> float:
        """Executor-clock seconds per autopilot second, minus 1 (0 until fitted)."""
        return 0.0 if self._map is None else self._map[2]

    def add_timesync(self, t_send_s: float, t_receive_s: float, t_autopilot_s: float) -> None:
        round_trip = t_receive_s - t_send_s
        if round_trip >= 0.0 and math.isfinite(t_autopilot_s):
            self._timesync.append((t_autopilot_s, round_trip, 0.5 * (t_send_s + t_receive_s) - t_autopilot_s))
            samples = [s for s in self._timesync if s[0] >= t_autopilot_s - self.fit_window_s]
            # Near the shortest, or at worst the shorter half: on a loaded machine one lucky
            # 0.2 ms round trip among 2-20 ms ones left too few samples to fit the rate, and the
            # unfitted offset of a slow clock drifted until every position was stale.
            round_trips = [s[1] for s in samples]
            limit = max(1.5 * min(round_trips) + 1e-3, float(np.median(round_trips)))
            good = [(t, offset) for t, rtt, offset in samples if rtt <= limit]
            self._map = self._fit(good, self._least_uncertain(list(self._timesync)[-self.recent:])[::2])

    def add_arrival(self, t_arrival_s: float, t_autopilot_s: float) -> None:
        if not math.isfinite(t_autopilot_s):
            return
        delay = t_arrival_s - t_autopilot_s
        self._arrivals.append((t_autopilot_s, delay))
        second = math.floor(t_autopilot_s)
        best = self._envelope.get(second)
        if best is None or delay < best[1]:
            self._envelope[second] = (t_autopilot_s, delay)
        if len(self._envelope) > self.fit_window_s + 2:
            for old in sorted(self._envelope)[:len(self._envelope) - int(self.fit_window_s)]:
                del self._envelope[old]
        if not self._timesync:
            self._map = self._fit(sorted(self._envelope.values()), min(list(self._arrivals)[-8 * self.recent:],
                                                                       key=lambda s: s[1]))

    @staticmethod
    def _least_uncertain(samples: list) -> tuple:
        """Of TIMESYNC ``samples`` (t_ap, round trip, offset), the one whose offset is surest now,
        before the rate is known: its error is at most half its round trip, plus the drift since
        it was taken, up to ``UNFITTED_DRIFT_BOUND`` of its age. (The newest of those near the
        shortest round trip took a 0.7 ms one 2 s old over a 20 ms one just in, on a loaded
        machine, and a 10 % slow clock's positions all came out stale.)"""
        newest = samples[-1][0]
        return min(reversed(samples), key=lambda s: 0.5 * s[1] + UNFITTED_DRIFT_BOUND * (newest - s[0]))

    def _fit(self, samples: list[tuple[float, float]], fallback: tuple[float, float]) -> tuple[float, float, float]:
        """(t_ref, offset at t_ref, skew): the least-squares line offset(t) through ``samples``
        (t_ap, offset) when they span ``min_fit_span_s``, else ``fallback``'s offset, no skew."""
        if len(samples) >= 3:
            t = np.array([sample[0] for sample in samples])
            offset = np.array([sample[1] for sample in samples])
            if t[-1] - t[0] >= self.min_fit_span_s or np.ptp(t) >= self.min_fit_span_s:
                t_ref = float(np.max(t))
                skew, at_ref = np.polyfit(t - t_ref, offset, 1)
                return t_ref, float(at_ref), float(skew)
        return fallback[0], fallback[1], 0.0

    def offset_s(self, t_autopilot_s: float | None = None) -> float:
        """t_exec - t_autopilot at autopilot time ``t_autopilot_s`` (default: the latest sample's)."""
        mapping = self._map
        if mapping is None:
            raise LinkError("no time mapping yet: neither TIMESYNC answers nor stamped telemetry")
        t_ref, offset, skew = mapping
        return offset if t_autopilot_s is None else offset + skew * (t_autopilot_s - t_ref)

    def to_executor_s(self, t_autopilot_s: float) -> float:
        return t_autopilot_s + self.offset_s(t_autopilot_s)

    def to_autopilot_s(self, t_executor_s: float) -> float:
        mapping = self._map
        if mapping is None:
            raise LinkError("no time mapping yet: neither TIMESYNC answers nor stamped telemetry")
        t_ref, offset, skew = mapping
        return (t_executor_s - offset + skew * t_ref) / (1.0 + skew)
