"""End to end against the real autopilots: ArduCopter SITL and PX4 SIH (``../shared/sitl``), flown
by ``diffwam-exec --mavlink`` exactly as a user runs it, measured by an independent listener on
another MAVLink port of the autopilot (``sitl_harness``). Per autopilot, three flights in order:

1. ``square`` from the ground (ArduCopter: the executor arms and takes off; PX4: its shell does);
2. ``demo``, the executor killed with SIGKILL mid-orbit: the vehicle must come to rest within 3 m;
3. ``demo`` again, started where the vehicle is (in the air on ArduCopter: no second take-off),
   to the landing on the pad.

PX4 fails safe to a landing whenever the executor's stream stops (the end of a flight, the
SIGKILL), so it takes off from its shell before each flight. PX4 SIH breaks down now and then on a
busy 2-core machine (``SIH_BREAKDOWN``): that flight is flown once more on a fresh PX4, said so.
A PX4 flight whose checks fail while the machine stalled (the autopilot's messages late at the
listener, or the host stealing the CPUs: ``sitl_harness.MachineDuringFlight``) is flown again,
said so; every flight prints those figures.

Skipped with the reason where ``../shared/sitl`` is absent (a user's machine); CI has it. About
three minutes per autopilot, in real time.
"""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest

from diffwam_exec.planning.handoff_config import TRACKING_ERROR
from diffwam_exec.estimation.identification import tracking_error_m
from diffwam_exec.mavlink.realtime import host_steal_s
from diffwam_exec.record.recorder import CONFIG, REQUEST, SETPOINT
from diffwam_exec.record.report import summarize
from diffwam_exec.scheduling.requests import REJECTED
from sitl_harness import Autopilot, Listener, MachineDuringFlight, fly, horizontal_speed, reversals, sitl_missing_reason

pytestmark = [pytest.mark.e2e,
              pytest.mark.skipif(sitl_missing_reason() is not None, reason=str(sitl_missing_reason()))]

LANDED_STATE_ON_GROUND = 1
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
INSTANCE = {"ardupilot": 3, "px4": 3}  # ports away from a user's SITL on the defaults
ALTITUDE_BAND_M = 0.3
REST_RADIUS_M = 3.0
TRACKING_P95_MAX_M = 0.5
# The pass's clearance (the scripted pass keeps 1.5 m from the tree): the reference keeps it to
# within a few centimetres, and the flown path at least 0.8 m. PX4 SIH's own estimate strays up
# to 0.5 m from its setpoints for seconds at a time (its GNSS and mag fusion pull it while the true
# vehicle follows them: seen in its ulog, estimate against ground truth), so what the vehicle
# reports came up to 0.5 m closer than the reference did (1.01-1.81 m in nine PX4 flights; 1.48-1.55
# on ArduCopter); 0.8 m leaves a margin for that and is still well clear of the manager's 0.5 m.
PASS_CLEARANCE_M = 1.5
REFERENCE_CLEARANCE_MIN_M = PASS_CLEARANCE_M - 0.05
FLOWN_CLEARANCE_MIN_M = 0.8
# Perfect proposals: what is measured here is the executor on a real autopilot (frames, clock,
# estimate, tilt, tracking, landing, failsafes). How the flight copes with a model's errors is
# the flight-quality benchmark's (tools/bench/bench_flight_quality.py), which will move these
# flights to the default "mild" once its targets hold.
SOURCE = '[source]\nimperfections = "none"\n'


# PX4 SIH breaking down, in its own log: now and then on a busy 2-core virtual machine its
# threads (SCHED_FIFO already) miss their deadlines by 20-50 ms, its IMU times out and the
# simulated vehicle falls (seen with and without the executor flying it).
SIH_BREAKDOWN = ("Imbalanced propeller", "fail: TIMEOUT", "fail:  TIMEOUT", "blind land")


class Vehicle:
    """One autopilot with its listener, the executor's URL and config, kept over the module."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._start()

    def _start(self) -> None:
        n = INSTANCE[self.kind]
        if self.kind == "ardupilot":
            self.autopilot = Autopilot("run-arducopter", "--instance", str(n))
            self.url = f"tcp:127.0.0.1:{5760 + 10 * n}"
            self.listener = Listener(f"tcp:127.0.0.1:{5762 + 10 * n}")
            self.config = "[link]\narm = true\ntakeoff_altitude_m = 2.0\n" + SOURCE
        else:
            self.autopilot = Autopilot("run-px4-sih", "--instance", str(n))
            self.url = f"udpin:127.0.0.1:{14540 + n}"
            self.listener = Listener("udpin:127.0.0.1:14550")  # its ground-station link
            self.config = "[link]\narm = true\n" + SOURCE
        self.listener.wait_for(lambda listener: True, 60.0, "the autopilot's position")
        self._log_mark = 0  # the autopilot's log line where the last flight began

    def px4_take_off(self) -> None:
        """PX4 takes off from its own shell (the executor does not: NAV_TAKEOFF wants AMSL), to
        MIS_TAKEOFF_ALT (2.5 m) above where it armed: PX4 SIH's height estimate wanders by up to
        0.7 m on the ground before arming, so the ground is taken once armed. Hold mode first:
        after an offboard-loss failsafe the mode selected is still Offboard, without its signal,
        and PX4 refuses to arm in it ("Resolve system health failures first") for as long."""
        self.autopilot.shell("commander", "mode", "auto:loiter")
        start = time.monotonic()
        while time.monotonic() < start + 90.0:  # arming is refused until the estimator is ready
            if self.autopilot.shell("commander", "arm").returncode == 0 and self.listener.base_mode & ARMED:
                break
            time.sleep(2.0)
        armed_s = time.monotonic() - start
        z_ground = self.listener.latest().p_ned[2]
        self.autopilot.shell("commander", "takeoff")
        hover_s = self.listener.wait_for(lambda listener: listener.latest().p_ned[2] < z_ground - 2.0
                                         and abs(listener.latest().v_ned[2]) < 0.1, 60.0, "PX4 hovering after take-off")
        print(f"\npx4 take-off: armed after {armed_s:.1f} s, hovering {hover_s:.1f} s later")

    def px4_take_off_again(self) -> None:
        """After the executor's stream stopped PX4 fails safe to a landing: wait until it is down
        and disarmed, then take off again. A vehicle still in the air without landing (a test
        before failed and left it hovering in its own mode) is landed from the shell first."""
        how = "failsafe"
        try:
            down_s = self.listener.wait_for(lambda listener: listener.landed_state == LANDED_STATE_ON_GROUND, 60.0,
                                            "landed")
        except AssertionError:
            how = "'commander land' after 60 s"
            self.autopilot.shell("commander", "land")
            down_s = 60.0 + self.listener.wait_for(lambda listener: listener.landed_state == LANDED_STATE_ON_GROUND,
                                                   60.0, "landed after 'commander land'")
        disarmed_s = self.listener.wait_for(lambda listener: not listener.base_mode & ARMED, 30.0, "disarmed")
        print(f"\npx4 down ({how}) after {down_s:.1f} s, disarmed {disarmed_s:.1f} s later")
        self.px4_take_off()

    def fly(self, mission: str, tmp_path, name: str, check=None, **kwargs):
        """``sitl_harness.fly`` on this vehicle, ready in the air first (PX4: taken off from its
        shell; ArduCopter: the executor takes off), then ``check(run)``, the test's assertions.
        Flown once more, said in the output, up to three flights in all, when the simulator's
        failure or the machine's, not the executor's, spoilt it:

        * a PX4 SIH that breaks down (``SIH_BREAKDOWN`` in its log, or a take-off from its own
          shell that never settles) is replaced by a fresh one (a CI run on a virtual machine
          whose host took 44 s of its CPUs in 3 minutes saw two breakdowns in a row);
        * a PX4 flight whose check fails while the machine stalled (``MachineDuringFlight.stalled``,
          measured outside the executor: the listener's lag and the host's steal) is flown
          again (a CI run's PX4 square, its telemetry half a second late, braked twice).

        Every flight's machine figures are printed, so a failure on a quiet machine says so."""
        if self.kind == "px4" and (broke := self.autopilot.breakdown_since(self._log_mark, SIH_BREAKDOWN)):
            self._replace(f"after the last flight ended: {broke}")
        for attempt in (1, 2, 3):
            self._log_mark = len(self.autopilot.log_lines())
            try:
                if self.kind == "px4":
                    self.px4_take_off_again()
            except AssertionError as error:
                if attempt == 3:
                    raise
                self._replace(f"its take-off: {error}")
                continue
            t0_s, steal0_s = time.monotonic(), host_steal_s()
            run = fly(self.url, self.config, mission, tmp_path, name, listener=self.listener, **kwargs)
            t1_s = time.monotonic()
            run.machine = MachineDuringFlight(t1_s - t0_s, host_steal_s() - steal0_s,
                                              self.listener.arrival_lag_s(t0_s, t1_s))
            print(f"\n{self.kind} {name}: the machine during the flight: {run.machine}")
            broke = self.autopilot.breakdown_since(self._log_mark, SIH_BREAKDOWN) if self.kind == "px4" else None
            if broke is not None and attempt < 3:
                self._replace(broke)
                continue
            try:
                if check is not None:
                    check(run)
                return run
            except AssertionError as failure:
                # PX4 only: it takes off again before every flight, while an ArduCopter flight
                # flown again would start wherever the last one left it (on the pad, say).
                if attempt == 3 or self.kind != "px4" or not run.machine.stalled:
                    raise
                print(f"\n{self.kind} {name}: failed on a machine that stalled, flown again: "
                      f"{str(failure).splitlines()[0][:300]}")
        raise AssertionError("unreachable: the third flight returns or raises")

    def _replace(self, why: str) -> None:
        print(f"\n{self.kind}: the simulator broke down ({why}): replaced by a fresh one")
        self.close()
        self._start()

    def close(self) -> None:
        self.listener.close()
        self.autopilot.stop()


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def vehicle(request):
    vehicle = Vehicle(request.param)
    yield vehicle
    vehicle.close()


def _targets(record) -> dict[str, np.ndarray]:
    """The mission's targets as the executor laid them out, exactly: the record's configuration
    (its "mission:" lines round to 0.1 m, up to 0.07 m off horizontally, which once failed the
    reference's 1.45 m clearance bound at a measured 1.434 m with the reference at 1.5 m)."""
    found = {}
    for stage in record.on(CONFIG)[0][1]["stages"]:
        if "target_w" in stage["params"]:
            found.setdefault(stage["maneuver"], np.asarray(stage["params"]["target_w"], dtype=float))
    return found


def _explain(vehicle: Vehicle, run) -> str:
    """A failed flight's message: the executor's output, then (what a truncated log still shows,
    its end) the output's refusals, passes, warnings and errors, where the listener saw the
    vehicle every 10 s, and the end of the autopilot's own log."""
    notable = [line for line in run.output.splitlines()
               if re.search(r"request \d+ (rejected|missed)|passed the|error|warning|fallback|lost", line)]
    t_end = vehicle.listener.latest().t_boot_s
    try:
        t_start = run.start_boot_time()
    except (IndexError, ValueError, OSError):  # no record, or no telemetry in it
        t_start = t_end - 200.0
    t, p, v = vehicle.listener.between(t_start, t_end)
    track = [f"  {ti - t_start:6.1f} s  NED ({pi[0]:7.2f}, {pi[1]:7.2f}, {pi[2]:6.2f})  {horizontal_speed(vi[None])[0]:.2f} m/s"
             for ti, pi, vi in zip(t[::200], p[::200], v[::200])]  # 20 Hz: every 10 s
    return "\n".join([run.output, f"--- the machine during the flight: {run.machine} ---",
                      "--- notable lines of the output ---", *notable[-20:],
                      "--- the vehicle as the listener saw it ---", *track,
                      "--- the end of the autopilot's log ---", vehicle.autopilot.log_tail(15)])


def _report(vehicle: Vehicle, name: str, **figures) -> None:
    print(f"\n{vehicle.kind} {name}: " + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}"
                                                    for k, v in figures.items()))


def _flight_quality(vehicle: Vehicle, name: str, run) -> None:
    """The flight-quality targets of perfect proposals, from the executor's record (the setpoints
    it sent; ``report.summarize``): no reversal, no near-stop in cruise, no p+v-only join; and the
    vehicle tracks them as the identified model expects: no request rejected for a tracking error,
    and its distance from the reference while it follows the executor within 0.5 m at P95
    (issue 21's target; the setpoints lead the reference by the autopilot's delay)."""
    record = run.record()
    summary = summarize(record)
    tracking = tracking_error_m(record)
    rejected = [m["reason"] for _, m in record.on(REQUEST) if m["outcome"] == REJECTED]
    _report(vehicle, f"{name} flight quality", reversals=summary["reversals"], near_stops=summary["near_stops"],
            jerk_energy=summary["jerk_energy"], pv_only_joins=summary["pv_only_joins"],
            waiting_fraction=summary["waiting_fraction"], tracking_p95_m=tracking["p95_m"],
            tracking_max_m=tracking["max_m"], rejected=rejected)
    assert summary["reversals"] == 0 and summary["near_stops"] == 0 and summary["pv_only_joins"] == 0, summary
    assert not [reason for reason in rejected if reason.startswith(TRACKING_ERROR)], rejected
    assert tracking["p95_m"] <= TRACKING_P95_MAX_M, tracking


def test_square_from_the_ground(vehicle, tmp_path):
    vehicle.fly("square", tmp_path, "square", duration_s=150.0, check=lambda run: _square_flown(vehicle, run))


def _square_flown(vehicle: Vehicle, run) -> None:
    assert run.code == 0, _explain(vehicle, run)
    assert "mission complete" in run.output
    stages = run.stage_boot_times()
    assert sorted(stages) == list(range(8))
    t_start = run.start_boot_time()
    t, p, v = vehicle.listener.between(t_start, stages[7])
    corners = [vehicle.listener.between(stages[i] - 0.05, stages[i] + 0.05)[1][0] for i in (1, 3, 5, 7)]
    corners.insert(0, p[0])
    legs = np.diff(np.array(corners)[:, :2], axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    turns = [math.degrees(math.atan2(a[0] * b[1] - a[1] * b[0], a @ b)) for a, b in zip(legs[:-1], legs[1:])]
    cruise = t > t_start + 3.0
    altitude_error = np.abs(p[cruise, 2] - p[0, 2])
    _report(vehicle, "square", legs_m=np.round(lengths, 2).tolist(), turns_deg=np.round(turns, 1).tolist(),
            altitude_error_max_m=float(altitude_error.max()), closure_m=float(np.linalg.norm(corners[-1][:2] - corners[0][:2])),
            reversals=reversals(t, v))
    _flight_quality(vehicle, "square", run)
    assert np.all(np.abs(lengths - 5.0) < 0.75), lengths
    assert all(60.0 < turn < 120.0 for turn in turns), turns  # right turns (clockwise from above)
    assert altitude_error.max() < ALTITUDE_BAND_M


def test_sigkill_mid_orbit_comes_to_rest_within_3_m(vehicle, tmp_path):
    vehicle.fly("demo", tmp_path, "killed", kill_when=lambda out: out.count("stage 1/3 orbit") >= 8,
                check=lambda run: _came_to_rest(vehicle, run))


def _came_to_rest(vehicle: Vehicle, run) -> None:
    assert run.killed_at_boot_s is not None, _explain(vehicle, run)
    t_kill = run.killed_at_boot_s

    def at_rest(listener) -> bool:  # a whole second below 0.2 m/s, from 3 s after the kill
        t, _, v = listener.between(max(t_kill + 2.0, listener.latest().t_boot_s - 1.0), listener.latest().t_boot_s)
        return t.size > 5 and t[-1] - t[0] > 0.9 and horizontal_speed(v).max() < 0.2

    vehicle.listener.wait_for(at_rest, 25.0, "the vehicle at rest after the SIGKILL")
    _, p_kill, v_kill = vehicle.listener.between(t_kill - 0.1, t_kill)
    t, p, v = vehicle.listener.between(t_kill, vehicle.listener.latest().t_boot_s)
    excursion = np.hypot(p[:, 0] - p_kill[-1, 0], p[:, 1] - p_kill[-1, 1])
    rest = horizontal_speed(v[-10:]).max()
    _report(vehicle, "SIGKILL", speed_at_kill_m_s=float(horizontal_speed(v_kill[-1:])[0]),
            max_excursion_m=float(excursion.max()), rest_speed_m_s=float(rest))
    assert float(horizontal_speed(v_kill[-1:])[0]) > 0.3  # it was moving: a real test of the extrapolation
    assert excursion.max() < REST_RADIUS_M and rest < 0.2


def test_demo_restarted_where_the_vehicle_is_flies_the_mission_and_lands_on_the_pad(vehicle, tmp_path):
    vehicle.fly("demo", tmp_path, "demo", duration_s=200.0, check=lambda run: _demo_flown(vehicle, run))


def _demo_flown(vehicle: Vehicle, run) -> None:
    assert run.code == 0, _explain(vehicle, run)
    if vehicle.kind == "ardupilot":
        assert "take-off skipped" in run.output  # restarted in the air
    assert "MAV_CMD_NAV_LAND accepted" in run.output
    record = run.record()
    targets = _targets(record)
    tree, pad = targets["pass_object"], targets["land"]
    stages = run.stage_boot_times()
    t_start = run.start_boot_time()
    vehicle.listener.wait_for(lambda listener: listener.landed_state == LANDED_STATE_ON_GROUND, 30.0, "touchdown")
    time.sleep(1.0)
    t, p, v = vehicle.listener.between(t_start, stages[2] + 30.0)
    # Where it touched down: when the land stage completed (on the pad low enough, or the land
    # detector's touchdown). PX4 SIH's estimate drifts on the ground afterwards (0.5 m in 5 s).
    landed_at = p[np.searchsorted(t, stages[2]).clip(max=len(t) - 1)]
    to_tree = np.hypot(p[:, 0] - tree[0], p[:, 1] - tree[1])
    cruise = (t > t_start + 3.0) & (t < stages[1])
    altitude_error = np.abs(p[cruise, 2] - tree[2])
    # The pass went by the tree's left: alongside it, the tree is on the vehicle's right.
    heading = (tree[:2] - p[0, :2]) / np.linalg.norm(tree[:2] - p[0, :2])
    along = (p[:, :2] - tree[:2]) @ heading
    alongside = (np.abs(along) < 0.5) & (t < stages[0])
    side = (p[alongside, :2] - tree[:2]) @ np.array([-heading[1], heading[0]])  # + is right of the heading
    # The orbit: once round the tree.
    orbit = (t >= stages[0]) & (t <= stages[1])
    bearing = np.unwrap(np.arctan2(p[orbit, 1] - tree[1], p[orbit, 0] - tree[0]))
    reference_p = np.array([m["p_ned"] for _, m in record.on(SETPOINT)])
    reference_to_tree = np.hypot(reference_p[:, 0] - tree[0], reference_p[:, 1] - tree[1])
    _report(vehicle, "demo", closest_m=float(to_tree.min()), reference_closest_m=float(reference_to_tree.min()),
            altitude_error_max_m=float(altitude_error.max()),
            orbit_turns=float(abs(bearing[-1] - bearing[0]) / (2 * math.pi)),
            orbit_radius_std_m=float(np.std(to_tree[orbit])),
            pad_error_m=float(np.hypot(*(landed_at[:2] - pad[:2]))), reversals=reversals(t[cruise], v[cruise]))
    _flight_quality(vehicle, "demo", run)
    assert reference_to_tree.min() >= REFERENCE_CLEARANCE_MIN_M
    assert to_tree.min() >= FLOWN_CLEARANCE_MIN_M
    assert altitude_error.max() <= ALTITUDE_BAND_M
    assert alongside.any() and np.all(side < 0.0)  # left of the tree
    assert abs(bearing[-1] - bearing[0]) >= 0.9 * 2 * math.pi
    assert np.hypot(*(landed_at[:2] - pad[:2])) <= 1.0  # on the pad (2 m across)
