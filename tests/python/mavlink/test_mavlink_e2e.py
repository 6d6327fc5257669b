"""End to end over real loopback sockets: the executor (this process) and the simulated vehicle
(its own process), both personas. Clocks run 4x real time on both sides (same epoch)."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.config import RatesConfig
from diffwam_exec.planning.handoff_config import BELOW_FLOOR
from diffwam_exec.mavlink.executor import MavlinkExecutor
from diffwam_exec.mavlink.exit_codes import EXIT_MODE_REFUSED, EXIT_NO_HEARTBEAT, EXIT_OK
from diffwam_exec.mavlink.link import AutopilotLink
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.record.recorder import ESTIMATE, FALLBACK, LAUNCH, LINK, PLAN, REQUEST, SETPOINT, STAGE
from diffwam_exec.sources import STATUS_TIMEOUT, ProposalResult, ScriptedSource
from mavlink_harness import SPEEDUP, Flight, config, free_port

pytestmark = [pytest.mark.e2e]


@pytest.fixture(scope="module", params=["px4", "ardupilot"])
def mission_flight(request):
    flight = Flight(request.param, config())
    code = flight.run()
    return request.param, flight, code


def test_the_mission_completes_its_stages_in_order_over_mavlink(mission_flight):
    autopilot, flight, code = mission_flight
    assert code == EXIT_OK, flight.output()
    assert flight.executor.summary["stages_completed"] == [0, 1]
    completions = [m["stage_index"] for _, m in flight.recorder.on(STAGE) if m["event"] == "completed"]
    assert completions == [0, 1]
    crossings = [m for _, m in flight.recorder.on(STAGE) if m["event"] == "crossed"]
    assert len(crossings) == 1 and crossings[0]["counted"] and 0.5 <= crossings[0]["offset_m"] <= 2.5
    assert f"stage 0 pass_object: passed the tree {crossings[0]['offset_m']:.2f} m to its left: counted" in flight.output()
    assert f"autopilot: {autopilot}" in flight.output()
    assert ("OFFBOARD" if autopilot == "px4" else "GUIDED") + " accepted" in flight.output()
    # udpin: the link answered the vehicle's address only, pinned once at its first heartbeat.
    pins = [m for _, m in flight.recorder.on(LINK) if m["event"] == "peer_pinned"]
    assert [(p["previous"], p["why"]) for p in pins] == [(None, "first heartbeat")]
    assert f"link: answering only {pins[0]['address']} (first heartbeat)" in flight.output()


def test_handoffs_happened_and_the_setpoints_are_continuous(mission_flight):
    _, flight, _ = mission_flight
    handoffs = [m for _, m in flight.recorder.on(PLAN) if m["why"] == "handoff"]
    assert len(handoffs) >= 10
    setpoints = flight.recorder.on(SETPOINT)
    t = np.array([ts for ts, _ in setpoints])
    p = np.array([m["p_ned"] for _, m in setpoints])
    v = np.array([m["v_ned"] for _, m in setpoints])
    limits = flight.executor.config.limits
    dt = np.diff(t)[:, None]
    # No jump beyond what the limits allow between consecutive setpoints (small slack for the
    # reference's own sampling), at handoffs included.
    assert np.all(np.abs(np.diff(p, axis=0)) <= np.asarray(limits.max_velocity_m_s) * dt * 1.02 + 1e-6)
    assert np.all(np.abs(np.diff(v, axis=0)) <= np.asarray(limits.max_acceleration_m_s2) * dt * 1.02 + 1e-6)


def test_the_vehicle_tracked_the_reference(mission_flight):
    _, flight, _ = mission_flight
    setpoints = flight.recorder.on(SETPOINT)
    t_sp = np.array([ts for ts, _ in setpoints])
    p_sp = np.array([m["p_ned"] for _, m in setpoints])
    # Airborne (the ground stops a vehicle whose reference, from a proposal with a scale error,
    # ends a little below the pad) and while the stream lasts.
    estimates = [(ts, m["s"][:3]) for ts, m in flight.recorder.on(ESTIMATE)
                 if t_sp[0] + 2.0 < ts < t_sp[-1] and m["s"][2] < -0.5]
    t_est = np.array([ts for ts, _ in estimates])
    p_est = np.array([p for _, p in estimates])
    # The setpoint in force when the estimate was taken, per axis.
    k = np.searchsorted(t_sp, t_est) - 1
    error = np.linalg.norm(p_est - p_sp[k], axis=1)
    assert np.median(error) < 0.2 and np.percentile(error, 99) < 0.6


def test_every_request_has_one_outcome_and_latency_is_flash_like(mission_flight):
    _, flight, _ = mission_flight
    summary = flight.executor.summary
    records = [m for _, m in flight.recorder.on(REQUEST)]
    assert len(records) == summary["requests"] == sum(summary["outcomes"].values())
    assert len({r["request_id"] for r in records}) == len(records)
    assert 1.05 <= summary["preparation_p50_s"] <= 1.25
    assert summary["waiting_fraction"] < 0.05


class StopsAnswering:
    """Answers ``answers`` requests, then times out every one (a source that went silent)."""

    def __init__(self, answers: int) -> None:
        self.inner = ScriptedStageSource(ScriptedSource(0))
        self.answers = answers

    def request(self, image, t_capture_s, condition):
        self.answers -= 1
        if self.answers >= 0:
            return self.inner.request(image, t_capture_s, condition)
        return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, 2.0, error="source stopped answering")


def test_when_the_source_stops_answering_the_fallback_brakes_and_holds():
    flight = Flight("px4", config(), source=StopsAnswering(4), max_duration_s=25.0)
    flight.run()
    entered = [t for t, m in flight.recorder.on(FALLBACK) if m["event"] == "entered"]
    assert entered, flight.output()
    estimates = flight.recorder.on(ESTIMATE)
    speed_before = [np.linalg.norm(m["s"][3:6]) for t, m in estimates if entered[0] - 1.0 < t < entered[0]]
    speed_after = [np.linalg.norm(m["s"][3:6]) for t, m in estimates if t > entered[0] + 4.0]
    assert max(speed_before) > 0.5 and max(speed_after) < 0.1  # it was flying; it holds


class DivesEveryThird:
    """Every third proposal dives 6 m over its 5 s (camera +y is down): into the ground from 2 m."""

    def __init__(self) -> None:
        self.inner = ScriptedStageSource(ScriptedSource(0))
        self.count = 0

    def request(self, image, t_capture_s, condition):
        result = self.inner.request(image, t_capture_s, condition)
        self.count += 1
        if self.count % 3 or result.proposal is None:
            return result
        poses = result.proposal.poses_cn_ck.copy()
        poses[:, 1, 3] += np.linspace(0.0, 6.0, len(poses))
        return dataclasses.replace(result, proposal=dataclasses.replace(result.proposal, poses_cn_ck=poses))


def test_each_rejection_is_said_once_with_its_reason():
    """The progress lines count the refusals; a line per refusal says why, once."""
    flight = Flight("px4", dataclasses.replace(config(), rates=RatesConfig(progress_s=0.5)), source=DivesEveryThird(),
                    max_duration_s=20.0)
    flight.run()
    refused = {m["request_id"]: m["reason"] for _, m in flight.recorder.on(REQUEST)
               if m["outcome"] in ("rejected", "missed_handoff")}
    said = re.findall(r"^  request (\d+) (?:rejected|missed_handoff): (.*)$", flight.output(), re.MULTILINE)
    assert len(refused) >= 3 and any(reason.startswith(BELOW_FLOOR) for reason in refused.values())
    assert sorted((int(i), reason) for i, reason in said) == sorted(refused.items())


def test_telemetry_loss_puts_the_executor_on_its_fallback_and_it_recovers():
    flight = Flight("ardupilot", config(), max_duration_s=40.0)

    def drop_for_a_while():
        # wall seconds: the flight is under way after ~3 s of clock time
        threading.Event().wait(12.0 / SPEEDUP)
        flight.relay.drop_telemetry.set()
        threading.Event().wait(2.0 / SPEEDUP)  # 2 s of clock time without telemetry
        flight.relay.drop_telemetry.clear()

    threading.Thread(target=drop_for_a_while, daemon=True).start()
    code = flight.run()
    events = [m["event"] for _, m in flight.recorder.on(LINK)]
    assert "telemetry_lost" in events and "telemetry_restored" in events, flight.output()
    lost_at = [t for t, m in flight.recorder.on(LINK) if m["event"] == "telemetry_lost"][0]
    fallbacks = [t for t, m in flight.recorder.on(FALLBACK) if m["event"] == "entered"]
    assert any(abs(t - lost_at) < 0.1 for t in fallbacks)  # the fallback at once, not at e - R
    assert "telemetry lost" in flight.output()
    assert code == EXIT_OK  # and the mission went on to complete after the telemetry came back
    assert flight.relay.dropped > 0


def test_no_heartbeat_exits_3_with_a_message():
    clock = MonotonicClock()
    link = AutopilotLink(f"udpin:127.0.0.1:{free_port()}", clock)
    lines = []
    out = type("Out", (), {"write": lambda _, text: lines.append(text), "flush": lambda _: None})()
    executor = MavlinkExecutor(link, config(heartbeat_timeout_s=0.5), clock, out=out)
    try:
        assert executor.run() == EXIT_NO_HEARTBEAT
    finally:
        link.close()
    assert "no autopilot heartbeat" in "".join(lines)


@pytest.mark.parametrize("autopilot, transport", [("px4", "udp"), ("ardupilot", "tcp")])
def test_the_command_line_flies_the_mission_on_the_built_in_vehicle(autopilot, transport, tmp_path):
    result = subprocess.run([sys.executable, "-m", "diffwam_exec.cli", "--sim", "--autopilot", autopilot,
                             "--transport", transport, "--speedup", str(SPEEDUP), "--mission", "pass-and-land",
                             "--duration", "120", "--record", str(tmp_path / "flight.mcap")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "mission complete" in result.stdout and "mission completed        yes" in result.stdout
    assert "stage 1/2 land" in result.stdout  # live progress
    assert "waiting fraction" in result.stdout
    # The control thread raised where permitted, said either way.
    assert re.search(r"control thread: (SCHED_FIFO priority 10|nice -10|normal \(not permitted: .*\))\n",
                     result.stdout), result.stdout
    # --sim flies the generic tracking model, whatever persona the built-in vehicle has.
    assert "tracking model: omega 2/2/3 rad/s, zeta 0.8/0.8/0.9, acceleration lag 0.1/0.1/0.05 s, delay 0 s" \
        in result.stdout


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_the_tracking_model_is_the_one_identified_for_the_autopilot_of_the_heartbeat(autopilot):
    """[tracking] model = "auto" (the default) with a vehicle that says it is PX4 or ArduPilot:
    the model identified on that autopilot's SITL, said and recorded."""
    from dataclasses import replace

    from diffwam_exec.config import TrackingConfig
    from diffwam_exec.record.recorder import CONFIG
    from diffwam_exec.planning.trajectory import AUTOPILOT_TRACKING

    flight = Flight(autopilot, replace(config(), tracking=TrackingConfig()), max_duration_s=2.0)
    flight.run()
    delay = AUTOPILOT_TRACKING[autopilot]["delay_s"]
    assert f"delay {delay:.3g} s" in flight.output()
    recorded = [m for _, m in flight.recorder.on(CONFIG)]
    assert recorded and recorded[0]["autopilot"] == autopilot and f"delay {delay:.3g} s" in recorded[0]["tracking_model"]
    # Its delay is the setpoints' lead by default: the vehicle then flies the reference itself.
    assert recorded[0]["setpoint_lead_s"] == delay and flight.link.setpoint_lead_s == delay
    assert f"setpoints sent {delay:.3g} s ahead of the reference" in flight.output()


def test_setpoints_led_by_the_autopilots_delay_make_a_late_vehicle_fly_the_reference():
    """A vehicle that takes its setpoints 0.3 s late (``--latency``, PX4 SIH's identified delay),
    modelled as such: sent as they are, it trails the reference by 0.3 s of motion; led by 0.3 s
    (the default for that model), it flies the reference itself, within a third of that."""
    from diffwam_exec.config import TrackingConfig
    from diffwam_exec.estimation.identification import tracking_error_m

    errors = {}
    for lead_s in (0.0, None):
        tracking = TrackingConfig(model="custom", delay_s=0.3, lead_s=lead_s)
        flight = Flight("px4", dataclasses.replace(config(), tracking=tracking), vehicle_args=("--latency", "0.3"))
        code = flight.run()
        assert code == EXIT_OK, flight.output()
        errors[lead_s] = tracking_error_m(flight.recorder)  # the vehicle against the reference recorded
        sent = [m for _, m in flight.recorder.on(SETPOINT)]
        assert sent and flight.link.setpoint_lead_s == (0.3 if lead_s is None else 0.0)
    assert errors[0.0]["p95_m"] > 0.2  # the lag is real: about 0.3 s at the pass's 1 m/s
    assert errors[None]["p95_m"] < errors[0.0]["p95_m"] / 3, errors


def test_an_autopilot_clock_running_10_percent_slow_still_flies_and_is_flagged():
    """PX4 with lockstep on a busy machine runs behind real time (0.87-0.94x, issue 21): its
    boot-time clock drifts against ours by 0.1 s every second. Here the vehicle's clock runs at
    0.9x the executor's; the mapping fits the rate, telemetry is never judged lost, and the skew
    is an error in the record."""
    flight = Flight("px4", config(), vehicle_args=("--speedup", repr(0.9 * SPEEDUP)))
    code = flight.run()
    events = [m for _, m in flight.recorder.on(LINK)]
    assert code == EXIT_OK, flight.output()
    assert "telemetry_lost" not in [m["event"] for m in events], flight.output()
    skews = [m["skew"] for m in events if m["event"] == "clock_skew"]
    assert skews and skews[0] == pytest.approx(1 / 0.9 - 1, abs=0.01) and skews[0] > 0.02
    assert flight.link.time.skew == pytest.approx(1 / 0.9 - 1, abs=0.005)


def test_a_touchdown_the_autopilot_reports_completes_the_landing_when_home_is_off_the_ground():
    """The autopilot's home altitude 0.4 m below the ground the vehicle stands on (PX4 SIH's
    barometer drifts that much over a flight): the pad is laid out there, so the vehicle on the
    ground is 0.4 m "above" it and the touchdown-height criterion never holds. The autopilot's
    land detector after the hand-over completes the land stage, recorded as such."""
    flight = Flight("px4", config(), vehicle_args=("--home-down", "0.4"))
    code = flight.run()
    assert code == EXIT_OK, flight.output()
    assert "the ground is at down 0.40 m" in flight.output()
    completed = [m for _, m in flight.recorder.on(STAGE) if m["event"] == "completed"]
    assert [(m["stage_index"], m["by"]) for m in completed] == [(0, "motion"), (1, "land_detector")]
    assert flight.executor.summary["stages_completed"] == [0, 1]
    assert "mission_completed" in [m["event"] for _, m in flight.recorder.on(STAGE)]


def test_an_ekf_reset_of_the_local_frame_changes_nothing_the_vehicle_flies():
    """At 12 s the vehicle's EKF moves its local frame by (1.5, -1.0, 0.2) m, as an autopilot's
    reset does: its positions jump, and it reads setpoints in the moved frame. The executor sees
    one position reset, keeps its own frame (estimates and setpoints continuous, no fallback),
    and offsets what it sends, so the vehicle goes on tracking the plan as if nothing happened."""
    delta = (1.5, -1.0, 0.2)
    flight = Flight("px4", config(), vehicle_args=("--position-reset", "12," + ",".join(map(str, delta))))
    code = flight.run()
    assert code == EXIT_OK, flight.output()
    resets = [m for _, m in flight.recorder.on(LINK) if m["event"] == "position_reset"]
    assert len(resets) == 1 and np.allclose(resets[0]["delta_p_ned"], delta, atol=0.05)
    assert not [m for _, m in flight.recorder.on(FALLBACK) if m["event"] == "entered"], flight.output()
    # No jump in our frame: each step between estimates is the motion its velocity explains (the
    # estimates around the reset are up to 0.08 s apart, 0.09 m at 1.2 m/s: a bound on the step
    # itself failed where the vehicle flew faster there).
    t_s = np.array([t for t, _ in flight.recorder.on(ESTIMATE)])
    s = np.array([m["s"][:6] for _, m in flight.recorder.on(ESTIMATE)])
    explained = 0.5 * (s[1:, 3:6] + s[:-1, 3:6]) * np.diff(t_s)[:, None]
    assert np.max(np.linalg.norm(np.diff(s[:, :3], axis=0) - explained, axis=1)) < 0.05  # 0.008 measured
    # Nor in what it sends: each step between setpoints is what their velocity explains (a
    # skipped tick on a stalled machine is a longer step, 0.11 m once, not a jump).
    t_sp = np.array([t for t, _ in flight.recorder.on(SETPOINT)])
    p_sp = np.array([m["p_ned"] for _, m in flight.recorder.on(SETPOINT)])
    v_sp = np.array([m["v_ned"] for _, m in flight.recorder.on(SETPOINT)])
    explained = 0.5 * (v_sp[1:] + v_sp[:-1]) * np.diff(t_sp)[:, None]
    assert np.max(np.linalg.norm(np.diff(p_sp, axis=0) - explained, axis=1)) < 0.05
    # Tracking after the reset is as good as before: the offset reached the vehicle.
    from diffwam_exec.estimation.identification import tracking_from_record

    t, reference, measured = tracking_from_record(flight.recorder)
    error = np.linalg.norm(measured[:, :3] - reference[:, :3], axis=1)
    handed_over = [t_s for t_s, m in flight.recorder.on(LINK) if m["event"] == "landing_handed_over"]
    t_end = handed_over[0] if handed_over else t[-1]  # then the autopilot lands, not our setpoints
    before, after = error[(t > 2.0) & (t < 12.0)], error[(t > 14.0) & (t < t_end)]
    assert after.size > 100 and np.percentile(after, 95) < max(0.3, 2 * np.percentile(before, 95))


def test_a_vehicle_that_tilts_as_it_accelerates_still_flies_level():
    """The built-in vehicle reporting roll and pitch from its acceleration (``--tilt``, as real
    multirotors do, 20-25 degrees on ArduCopter): the capture poses are tilted, the proposals
    must still be level in the world (issue 21: the altitude wandered 1.5-3.0 m)."""
    flight = Flight("ardupilot", config(), vehicle_args=("--tilt",))
    code = flight.run()
    assert code == EXIT_OK, flight.output()
    t_pass_done = [t for t, m in flight.recorder.on(STAGE) if m["event"] == "completed"][0]
    z = np.array([m["s"][2] for t, m in flight.recorder.on(ESTIMATE) if 2.0 < t < t_pass_done])
    assert z.size > 100 and np.max(np.abs(z + 2.0)) < 0.3
    tilts = [m["T_w_c"] for _, m in flight.recorder.on(LAUNCH)]
    down_c = [abs(np.asarray(T)[2, 1]) for T in tilts]  # the camera's y axis against world down
    # The captures really were tilted: 2.8 degrees at most in this flight since the consensus
    # between proposals smoothed it (3-4 before), 5 m of horizon 0.25 m off level if not undone.
    assert min(down_c) < math.cos(math.radians(2.0))


def test_planning_runs_off_the_control_thread_and_slow_planning_skips_no_tick(monkeypatch):
    """Every handoff's planning made to take 2.5 tick periods of CPU in Python, holding the GIL
    but for its switch interval (a loaded machine's 5-20 ms, and more): planned on the control
    thread, as before, every one of them would skip a tick. On the planner thread the stream goes
    on, none of it is the control thread's work, and the mission flies."""
    from diffwam_exec.scheduling.planning_job import PlanningJob

    threads, run = [], PlanningJob.run
    burn_s = 2.5 * (1.0 / RatesConfig().setpoint_hz) / SPEEDUP  # wall seconds: the clock runs SPEEDUP x

    def slow_run(job):
        threads.append(threading.current_thread().name)
        end = time.thread_time() + burn_s  # CPU time: a preempted burn still burns burn_s
        while time.thread_time() < end:
            pass
        return run(job)

    monkeypatch.setattr(PlanningJob, "run", slow_run)
    flight = Flight("px4", config())
    code = flight.run()
    assert code == EXIT_OK, flight.output()
    handoffs = [m for _, m in flight.recorder.on(PLAN) if m["why"] == "handoff"]
    assert len(threads) >= 10 and len(handoffs) >= 8
    assert set(threads) == {"mavlink-planner"}
    stats = flight.executor.stats
    assert len(stats.planning_work_s) == len(threads) and stats.planning_work_s.min >= burn_s
    # CPU time, which a busy machine does not lengthen the way it delays ticks: no tick's work
    # after its send held a planning (on the control thread each one would be >= burn_s).
    assert len(stats.after_send_work_s) > 500 and stats.after_send_work_s.max < burn_s, stats.after_send_work_s.max
    priority = [m["priority"] for _, m in flight.recorder.on(LINK) if m["event"] == "planner_priority"]
    assert len(priority) == 1


def test_a_long_setpoint_gap_is_recorded_with_its_time(monkeypatch):
    """The control thread held up once for 0.12 s (wall) after a send: the stats keep that gap
    and when its late setpoint went, as they keep every gap over 1.5 periods (the real-time soak
    sets each beside the machine's own stalls)."""
    stall_wall_s, ticks = 0.12, []
    watch = MavlinkExecutor._watch_frames

    def watch_and_stall_once(executor, now):
        ticks.append(now)
        if len(ticks) == 150:
            time.sleep(stall_wall_s)
        return watch(executor, now)

    monkeypatch.setattr(MavlinkExecutor, "_watch_frames", watch_and_stall_once)
    flight = Flight("px4", config(), max_duration_s=12.0)
    flight.run()
    stats, period = flight.executor.stats, 1.0 / RatesConfig().setpoint_hz
    gaps = list(stats.long_setpoint_gaps)
    assert gaps and all(gap > 1.5 * period for _, gap in gaps)
    assert max(gap for _, gap in gaps) == stats.max_setpoint_gap_s
    t_stall = ticks[149]  # clock time of the send before the stall
    stalled = [(t, gap) for t, gap in gaps if t - gap == pytest.approx(t_stall, abs=1e-9)]
    assert len(stalled) == 1 and stalled[0][1] >= stall_wall_s * SPEEDUP, (t_stall, gaps)


def test_a_mode_switch_refused_for_now_is_asked_again_until_the_autopilot_accepts():
    """The vehicle's EKF settles for 6 s after boot (``--ekf-settling``): PX4 answers the switch to
    OFFBOARD TEMPORARILY_REJECTED meanwhile. The executor says so once, asks again with backoff,
    and flies the mission once it is accepted (issue 19: this used to end the flight, exit 6)."""
    flight = Flight("px4", config(), vehicle_args=("--ekf-settling", "6"))
    code = flight.run()
    assert code == EXIT_OK, flight.output()
    assert flight.output().count("waiting: switch to OFFBOARD: the autopilot answered MAV_RESULT_TEMPORARILY_REJECTED "
                                 "(Preflight Fail: ekf2 not settled); asking again (for up to 60 s, "
                                 "[link] mode_switch_timeout_s)") == 1, flight.output()
    assert "mode: OFFBOARD accepted" in flight.output()
    assert flight.executor.summary["stages_completed"] == [0, 1]


def test_a_refusal_that_outlasts_its_timeout_ends_the_flight_naming_the_option():
    flight = Flight("px4", config(mode_switch_timeout_s=3.0), vehicle_args=("--ekf-settling", "60"),
                    max_duration_s=30.0)
    code = flight.run()
    assert code == EXIT_MODE_REFUSED, flight.output()
    assert ("error: switch to OFFBOARD: the autopilot answered MAV_RESULT_TEMPORARILY_REJECTED (Preflight Fail: "
            "ekf2 not settled), still after 3 s ([link] mode_switch_timeout_s)") in flight.output()


def test_arducopter_on_the_ground_waits_for_its_prearm_checks_and_acknowledgements_in_progress():
    """ArduCopter on the ground, its EKF settling for 5 s (GUIDED and arming answered FAILED, which
    ArduPilot means as "not yet"), every mode switch, arming and take-off acknowledged IN_PROGRESS
    first and ACCEPTED 0.5 s later: the executor waits for the final result (never sends a command
    again for an IN_PROGRESS), arms, takes off and flies the mission."""
    cfg = config()
    cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, arm=True, takeoff_altitude_m=2.0))
    flight = Flight("ardupilot", cfg, airborne=False, vehicle_args=("--ekf-settling", "5", "--ack-in-progress", "0.5"))
    code = flight.run()
    assert code == EXIT_OK, flight.output()
    assert "waiting: switch to GUIDED: the autopilot answered MAV_RESULT_FAILED (PreArm: EKF not settled)" in flight.output()
    assert "IN_PROGRESS" not in flight.output()
    assert "taking off to 2.0 m" in flight.output()
    assert flight.executor.summary["stages_completed"] == [0, 1]


def test_what_may_pass_later_depends_on_the_result_and_the_autopilot():
    from pymavlink.dialects.v20 import common as mav

    from diffwam_exec.mavlink.protocol import ARDUPILOT, PX4, CommandRejectedError

    def later(result, autopilot):
        return CommandRejectedError("x", result, autopilot).may_pass_later

    for autopilot in (PX4, ARDUPILOT):
        assert later(mav.MAV_RESULT_TEMPORARILY_REJECTED, autopilot) and later(mav.MAV_RESULT_IN_PROGRESS, autopilot)
        assert not later(mav.MAV_RESULT_DENIED, autopilot) and not later(mav.MAV_RESULT_UNSUPPORTED, autopilot)
        assert not later(None, autopilot)  # no answer at all
    assert later(mav.MAV_RESULT_FAILED, ARDUPILOT) and not later(mav.MAV_RESULT_FAILED, PX4)
