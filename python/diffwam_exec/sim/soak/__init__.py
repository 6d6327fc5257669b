"""Soak: an hour of simulated flight through the executor core, with faults, checked throughout.

``MissionFlight`` (the ``MissionExecutor`` on a simulated clock, a vehicle that flies the
committed reference exactly) flies an endless mission of repeating stage cycles (approach, pass,
forward, lateral, s-shape, orbit, rotate, forward turn, land, climb; see ``mission_cycle``) for
``--duration`` seconds of simulated time (tick 0.02 s) while

* the proposal source (``FaultInjectingSource``) answers with a random latency trace (regimes
  of a lognormal around 1.1 s with a Pareto tail and occasional 2-4 s answers, ``REGIMES``) and
  injected faults (``FaultRates``): exceptions raised by the source, a return value that is
  not a ``ProposalResult``, failed results, timeouts (``STATUS_TIMEOUT``), hangs (answers after
  the scheduler's 5 s request timeout) and source outages of 5-45 s (``OutageRates``), all on
  model-like proposals (``Imperfections.model_like``);
* the telemetry drops out now and then (``DropoutRates``: the shell declares the estimate lost,
  the executor brakes and launches nothing until it is restored 0.5-3 s later);
* every event goes to an MCAP flight record (``McapRecorder``), counted and hashed per channel
  on the way in (``CountingRecorder``).

Checks (any failure makes the exit status 1):

* the flight ran to the end without an exception (the executor raises when the committed plan
  does not cover the present; the soak also checks it after every tick), the mission never
  completed (it is meant to be endless) and kept progressing (no stage active > 600 s);
* ordering: for every accepted request t_capture <= t_launch <= t_ready <= t_handoff <=
  t_activated < t_handoff + tick and t_handoff <= t_expiry - reserve; every request launched
  ends in exactly one outcome; every injected fault ends as that failure;
* no superseded activation: each handoff plan is committed directly on top of the plan its
  request was planned against, at its activation, for the stage active then;
* continuity: consecutive setpoints differ by at most limits x tick (x 1.01) in position,
  velocity and yaw, and stay within the velocity, acceleration and yaw-rate limits;
* no lost records: the record read back (``read_record``) holds exactly the events written,
  channel by channel (count and a BLAKE2 digest of log time and JSON), with its footer, in
  time order;
* at least 700 handoffs (accepted requests) per simulated hour;
* memory flat: the process RSS, sampled every simulated minute, grows by less than
  ``--rss-slope-limit`` MB per simulated 10 minutes over the second half of the run.

``MissionFlight.log.setpoints`` (one sample per tick, ~0.7 kB each, kept for the tests' plots)
is replaced by a ``SetpointMonitor`` that checks each setpoint against the previous one and
keeps only the last 5 s, so the RSS reflects the executor, the recorder and the source, not
that log. The executor itself keeps one ``RequestRecord`` and one ``Condition`` per request
(``scheduler.records``, ``executor.conditions``), about 1.1 kB per request: that growth is in
the curve, and ``rss.csv`` lists both counts beside the RSS.

    .venv/bin/python -m diffwam_exec.sim.soak --duration 3600 --seed 0

writes ``rss.csv``, ``rss.png`` and ``summary.json`` into ``--out`` (default runs/soak-seed<N>,
relative to the working directory), prints a summary table and exits 0 if every check passed.
``--record PATH`` keeps the MCAP record (otherwise a temporary file, removed).

Modules: ``mission`` (the endless mission), ``faults`` (latency traces, injected faults,
dropouts), ``monitors`` (setpoints, records and memory watched on the way), ``checks`` (over
what was recorded), ``run`` (the flight, the report and its outputs) and ``__main__``.
"""

from __future__ import annotations

from diffwam_exec.sim.soak.checks import (
    HANDOFFS_PER_HOUR, OUTCOMES, RSS_SLOPE_LIMIT_MB_PER_10_MIN, Check, check_plans, check_requests,
    compare_record, rss_slope_mb_per_10_min)
from diffwam_exec.sim.soak.faults import (
    FAILED, FAULT_KINDS, GARBAGE, HANG, OK_ANSWER, OUTAGE, RAISE, SCRIPT_ERROR, TIMEOUT, DropoutRates,
    FaultInjectingSource, FaultRates, LatencyTrace, OutageRates)
from diffwam_exec.sim.soak.mission import TICK_S, endless_mission, mission_cycle
from diffwam_exec.sim.soak.monitors import LIMIT_SLACK, CountingRecorder, RssSample, SetpointMonitor, Violation, rss_mb
from diffwam_exec.sim.soak.run import (
    RSS_PERIOD_S, SoakConfig, SoakFlight, SoakReport, print_summary, run_soak, write_outputs)

__all__ = ["CountingRecorder", "Check", "DropoutRates", "FAILED", "FAULT_KINDS", "FaultInjectingSource", "FaultRates",
           "GARBAGE", "HANDOFFS_PER_HOUR", "HANG", "LIMIT_SLACK", "LatencyTrace", "OK_ANSWER", "OUTAGE", "OUTCOMES",
           "OutageRates", "RAISE", "RSS_PERIOD_S", "RSS_SLOPE_LIMIT_MB_PER_10_MIN", "RssSample", "SCRIPT_ERROR",
           "SetpointMonitor", "SoakConfig", "SoakFlight", "SoakReport", "TICK_S", "TIMEOUT", "Violation", "check_plans",
           "check_requests", "compare_record", "endless_mission", "mission_cycle", "print_summary", "rss_mb",
           "rss_slope_mb_per_10_min", "run_soak", "write_outputs"]
