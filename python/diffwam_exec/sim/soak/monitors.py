"""What the soak watches while it flies: every setpoint against the previous one
(``SetpointMonitor``), every event on its way to the record (``CountingRecorder``) and the
process's memory (``rss_mb``)."""

from __future__ import annotations

import hashlib
import json
import math
import resource
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from diffwam_exec.planning.limits import MotionLimits
from diffwam_exec.record.recorder import CHANNELS, Recorder, to_json_compatible
from diffwam_exec.planning.trajectory import ReferenceSample
from diffwam_exec.sim.soak.mission import TICK_S


LIMIT_SLACK = 1.01
"""Setpoint steps and magnitudes may exceed the motion limits by this factor (sampling)."""
# --------------------------------------------------------------------------------------------
# Setpoint continuity


@dataclass
class Violation:
    """One failed check: where (simulated s) and what."""

    t_s: float
    what: str


class SetpointMonitor:
    """Stands in for ``FlightLog.setpoints``: ``append`` checks each setpoint against the
    previous one (|dp| <= v_max dt, |dv| <= a_max dt, |dyaw| <= yaw_rate_max dt per axis, with
    dt the time between them, x ``LIMIT_SLACK``) and against the limits (|v| <= v_max,
    |a| <= a_max, |yaw rate| <= its max), and keeps the last ``keep`` setpoints only.
    ``worst`` holds the largest ratio of each quantity to what it may be (<= LIMIT_SLACK is a pass)."""

    def __init__(self, limits: MotionLimits, first: ReferenceSample, keep: int = 250,
                 max_kept_violations: int = 50) -> None:
        self.v_max = np.asarray(limits.max_velocity_m_s)
        self.a_max = np.asarray(limits.max_acceleration_m_s2)
        self.yaw_rate_max = float(limits.max_yaw_rate_rad_s)
        self.recent: deque[ReferenceSample] = deque([first], maxlen=keep)
        self.count = 1
        self.violation_count = 0
        self.violations: list[Violation] = []
        self.max_kept_violations = max_kept_violations
        self.worst = {"dp": 0.0, "dv": 0.0, "dyaw": 0.0, "v": 0.0, "a": 0.0, "yaw_rate": 0.0}

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        return iter(self.recent)

    def __getitem__(self, index: int) -> ReferenceSample:
        return self.recent[index]

    def _ratio(self, name: str, value: float, t_s: float) -> None:
        if value > self.worst[name]:
            self.worst[name] = value
        if value > LIMIT_SLACK:
            self.violation_count += 1
            if len(self.violations) < self.max_kept_violations:
                self.violations.append(Violation(t_s, f"setpoint {name} at {value:.3f} x its limit"))

    def append(self, sample: ReferenceSample) -> None:
        previous = self.recent[-1]
        dt = sample.t_s - previous.t_s
        if not dt > 0.0:
            self.violation_count += 1
            if len(self.violations) < self.max_kept_violations:
                self.violations.append(Violation(sample.t_s, f"setpoint time {sample.t_s} not after {previous.t_s}"))
            dt = TICK_S
        tolerance = 1e-9
        dyaw = abs((sample.yaw_rad - previous.yaw_rad + math.pi) % (2.0 * math.pi) - math.pi)
        dp = np.abs(sample.p_ned - previous.p_ned) - tolerance
        dv = np.abs(sample.v_ned - previous.v_ned) - tolerance
        self._ratio("dp", float(np.max(dp / (self.v_max * dt))), sample.t_s)
        self._ratio("dv", float(np.max(dv / (self.a_max * dt))), sample.t_s)
        self._ratio("dyaw", (dyaw - tolerance) / (self.yaw_rate_max * dt), sample.t_s)
        self._ratio("v", float(np.max(np.abs(sample.v_ned) / self.v_max)), sample.t_s)
        self._ratio("a", float(np.max(np.abs(sample.a_ned) / self.a_max)), sample.t_s)
        self._ratio("yaw_rate", abs(sample.yaw_rate_rad_s) / self.yaw_rate_max, sample.t_s)
        self.recent.append(sample)
        self.count += 1


# --------------------------------------------------------------------------------------------
# Counting what is written


class CountingRecorder:
    """Passes every event to ``inner`` and keeps, per channel, the count and a BLAKE2b digest
    of (log time in ns, JSON text) exactly as ``McapRecorder`` writes them, so the record read
    back can be compared without keeping the events in memory."""

    def __init__(self, inner: Recorder) -> None:
        self.inner = inner
        self.counts: Counter = Counter()
        self.digests = {channel: hashlib.blake2b(digest_size=16) for channel in CHANNELS}

    def write(self, channel: str, t_s: float, message: Mapping[str, object]) -> None:
        text = json.dumps(to_json_compatible(message))
        self.inner.write(channel, t_s, message)
        self.counts[channel] += 1
        digest_event(self.digests[channel], t_s, text)

    def hexdigests(self) -> dict[str, str]:
        return {channel: d.hexdigest() for channel, d in self.digests.items()}


def digest_event(digest, t_s: float, text: str) -> None:
    digest.update(max(0, int(round(t_s * 1e9))).to_bytes(8, "little"))
    digest.update(text.encode())
    digest.update(b"\0")


def rss_mb() -> float:
    """This process's resident set size (MB, 1e6 bytes) from /proc/self/status, or the peak from
    getrusage where /proc is missing."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024 / 1e6
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6


@dataclass
class RssSample:
    """RSS (MB) at simulated time ``t_s`` (s), with the executor's by-design growing lists:
    requests so far (``scheduler.records``) and conditions sent (``executor.conditions``)."""

    t_s: float
    wall_s: float
    rss_mb: float
    requests: int
    conditions: int
