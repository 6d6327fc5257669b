"""The soak's checks over what it recorded: timestamp order and one outcome per request, no
superseded activation, the record read back event for event, and a flat memory curve."""

from __future__ import annotations

import hashlib
import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from diffwam_exec.record.flight_record import FlightRecord
from diffwam_exec.record.recorder import CHANNELS
from diffwam_exec.scheduling.requests import ACCEPTED, MISSED_HANDOFF, REJECTED, SUPERSEDED, UNFINISHED
from diffwam_exec.sources import STATUS_FAILED, STATUS_TIMEOUT
from diffwam_exec.sim.soak.faults import (
    FAILED,
    FAULT_KINDS,
    GARBAGE,
    HANG,
    INJECTED_MESSAGE,
    OK_ANSWER,
    OUTAGE,
    RAISE,
    SCRIPT_ERROR,
    TIMEOUT,
)
from diffwam_exec.sim.soak.monitors import CountingRecorder, digest_event, RssSample


HANDOFFS_PER_HOUR = 700
"""Required accepted requests per simulated hour (scaled for shorter runs)."""
RSS_SLOPE_LIMIT_MB_PER_10_MIN = 1.0
"""Largest RSS growth over the second half of the run that counts as flat (MB per simulated 10 min)."""
TIME_TOLERANCE_S = 1e-9
"""Slack of the timestamp-order checks (s)."""
OUTCOMES = (ACCEPTED, REJECTED, MISSED_HANDOFF, UNFINISHED, SUPERSEDED)

# --------------------------------------------------------------------------------------------
# Checks over the record


@dataclass
class Check:
    name: str
    passed: bool
    detail: str


def first_violations(violations: list, limit: int = 5) -> str:
    return "; ".join(v if isinstance(v, str) else f"t={v.t_s:.2f} s: {v.what}" for v in violations[:limit])


def check_requests(requests: list[dict], launches: list[dict], fault_codes: bytes, n_requests: int,
                   tick_s: float) -> list[Check]:
    """Ordering, one outcome per request and fault accounting, from the REQUEST and LAUNCH records."""
    checks = []
    ids = sorted(r["request_id"] for r in requests)
    launched = [m["request_id"] for m in launches]
    one_outcome = (ids == list(range(n_requests)) and launched == list(range(n_requests))
                   and all(r["outcome"] in OUTCOMES for r in requests))
    duplicates = [i for i, c in Counter(ids).items() if c > 1]
    checks.append(Check("one outcome per request", one_outcome,
                        f"{n_requests} launched, {len(requests)} outcomes recorded"
                        + (f", duplicated ids {duplicates[:5]}" if duplicates else "")))
    bad = []
    eps = TIME_TOLERANCE_S
    for r in requests:
        if r["outcome"] == ACCEPTED:
            ordered = (r["t_capture_s"] <= r["t_launch_s"] <= r["t_ready_s"] <= r["t_handoff_s"] + eps
                       and r["t_handoff_s"] <= r["t_activated_s"] + eps
                       and r["t_activated_s"] < r["t_handoff_s"] + tick_s + eps
                       and r["t_handoff_s"] <= r["t_expiry_s"] - r["reserve_s"] + eps)
        else:
            ordered = r["t_capture_s"] <= r["t_launch_s"] and (r["t_ready_s"] is None or r["t_launch_s"] <= r["t_ready_s"])
        if not ordered:
            bad.append(f"request {r['request_id']} ({r['outcome']}): capture {r['t_capture_s']}, launch {r['t_launch_s']}, "
                       f"ready {r['t_ready_s']}, handoff {r['t_handoff_s']}, activated {r['t_activated_s']}, "
                       f"expiry {r['t_expiry_s']} - reserve {r['reserve_s']}")
    checks.append(Check("timestamp order", not bad, f"{len(bad)} violations" + (f": {first_violations(bad)}" if bad else "")))
    # Every injected fault ends as that failure; answered requests never end as a source failure.
    wrong = []
    for r in requests:
        i = r["request_id"]
        kind = FAULT_KINDS[fault_codes[i]] if i < len(fault_codes) else None
        reason = r["reason"] or ""
        ended = reason.startswith("flight ended")
        if kind == RAISE:
            fine = r["outcome"] == UNFINISHED and (reason.startswith(f"{STATUS_FAILED}: source raised") or ended)
        elif kind == GARBAGE:
            fine = r["outcome"] == UNFINISHED and ("not a ProposalResult" in reason or ended)
        elif kind == FAILED:
            fine = r["outcome"] == UNFINISHED and (reason == f"{STATUS_FAILED}: {INJECTED_MESSAGE} model failure" or ended)
        elif kind == TIMEOUT:
            fine = r["outcome"] == UNFINISHED and (reason == f"{STATUS_TIMEOUT}: {INJECTED_MESSAGE} timeout" or ended)
        elif kind == HANG:
            fine = r["outcome"] == UNFINISHED and reason in ("timeout", "flight ended")
        elif kind == OUTAGE:
            fine = r["outcome"] == UNFINISHED and (reason == f"{STATUS_TIMEOUT}: {INJECTED_MESSAGE} outage" or ended)
        elif kind == SCRIPT_ERROR:
            fine = r["outcome"] == UNFINISHED and (reason.startswith(f"{STATUS_FAILED}: source raised") or ended)
        elif kind == OK_ANSWER:
            fine = not (r["outcome"] == UNFINISHED and not ended)
        else:  # launched but never asked (the flight stopped in between)
            fine = ended
        if not fine:
            wrong.append(f"request {i} injected {kind}: {r['outcome']} ({reason})")
    checks.append(Check("faults end as failures", not wrong,
                        f"{len(wrong)} mismatches" + (f": {first_violations(wrong)}" if wrong else "")))
    return checks


def check_plans(plans: list[tuple[float, dict]], requests: list[dict], stages: list[tuple[float, dict]]) -> list[Check]:
    """No superseded activation: plan ids 0, 1, 2, ... in order; each handoff plan's request was
    accepted, planned against the plan committed just before it, at its activation time, for
    the stage active then."""
    by_id = {r["request_id"]: r for r in requests}
    completions = [t for t, m in stages if m["event"] == "completed"]
    bad = []
    ids = [m["plan_id"] for _, m in plans]
    if ids != list(range(len(ids))):
        bad.append(f"plan ids not consecutive: {ids[:10]}...")
    handoff_requests = []
    for k, (t_s, plan) in enumerate(plans):
        if plan["why"] != "handoff":
            continue
        request = by_id.get(plan["request_id"])
        handoff_requests.append(plan["request_id"])
        previous = plans[k - 1][1]["plan_id"] if k > 0 else None
        if request is None or request["outcome"] != ACCEPTED:
            bad.append(f"plan {plan['plan_id']} from request {plan['request_id']} not accepted")
            continue
        if request["planned_against_plan_id"] != previous:
            bad.append(f"plan {plan['plan_id']}: request {request['request_id']} planned against "
                       f"{request['planned_against_plan_id']}, committed on top of {previous}")
        if abs(request["t_activated_s"] - t_s) > 1e-6:
            bad.append(f"plan {plan['plan_id']} committed at {t_s}, request activated at {request['t_activated_s']}")
        stage_at_activation = int(np.searchsorted(completions, request["t_activated_s"], side="right"))
        if request["stage_index"] != stage_at_activation:
            bad.append(f"request {request['request_id']} for stage {request['stage_index']} activated in stage "
                       f"{stage_at_activation}")
    accepted = [r["request_id"] for r in sorted(requests, key=lambda r: r["t_activated_s"] or 0.0)
                if r["outcome"] == ACCEPTED]
    if sorted(handoff_requests) != sorted(accepted):
        bad.append(f"{len(handoff_requests)} handoff plans, {len(accepted)} accepted requests")
    return [Check("no superseded activation", not bad, f"{len(handoff_requests)} handoff plans checked"
                  + (f"; {len(bad)} violations: {first_violations(bad)}" if bad else ""))]


def compare_record(recorder: CountingRecorder, record: FlightRecord) -> tuple[list[Check], Counter]:
    """The record read back against what ``recorder`` passed on: per channel the same number of
    events with the same digest, the MCAP footer there, and log times never going backwards.
    Returns the checks and the counts read per channel."""
    read_counts: Counter = Counter()
    read_digests = {channel: hashlib.blake2b(digest_size=16) for channel in CHANNELS}
    t_previous, out_of_order = -math.inf, 0
    for channel, t_s, message in record.events:
        read_counts[channel] += 1
        digest_event(read_digests[channel], t_s, json.dumps(message))
        if t_s < t_previous - 1e-9:
            out_of_order += 1
        t_previous = max(t_previous, t_s)
    written = recorder.hexdigests()
    lost = {channel: recorder.counts[channel] - read_counts[channel] for channel in CHANNELS
            if recorder.counts[channel] != read_counts[channel]}
    differing = [channel for channel in CHANNELS if read_digests[channel].hexdigest() != written[channel]]
    checks = [Check("no lost records", not lost and not differing and record.complete,
                    f"{sum(recorder.counts.values())} written, {len(record.events)} read back"
                    + (f"; count differences {lost}" if lost else "")
                    + (f"; content differs on {differing}" if differing else "")
                    + ("" if record.complete else "; no MCAP footer")),
              Check("record in time order", out_of_order == 0, f"{out_of_order} events earlier than one before")]
    return checks, read_counts


def rss_slope_mb_per_10_min(samples: Sequence[RssSample]) -> float:
    """Least-squares slope of RSS over the second half of the run (MB per simulated 10 min)."""
    t_end = samples[-1].t_s
    half = [s for s in samples if s.t_s >= t_end / 2.0]
    if len(half) < 2:
        return 0.0
    t = np.array([s.t_s for s in half])
    rss = np.array([s.rss_mb for s in half])
    return float(np.polyfit(t, rss, 1)[0] * 600.0)
