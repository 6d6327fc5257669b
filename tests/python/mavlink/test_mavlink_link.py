"""The MAVLink link against a raw pymavlink peer on loopback (independent of the simulated
vehicle): heartbeat and autopilot detection, commands and ACKs, TIMESYNC, the setpoint's
fields and type_mask as the autopilot decodes them."""

from __future__ import annotations

import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink import mavutil

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.core import Reference
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.mavlink.link import AutopilotLink
from diffwam_exec.mavlink.protocol import (
    ARDUPILOT,
    PX4,
    AutopilotInfo,
    CommandRejectedError,
    NoHeartbeatError,
    autopilot_kind,
    check_connection_string,
    decode_mode,
)
from diffwam_exec.mavlink.send_path import SendPathWarmer
from diffwam_exec.mavlink.time_mapping import TimeMapping
from diffwam_exec.mavlink.ports import free_port

mavlink = mavutil.mavlink


class FakeAutopilot:
    """Heartbeats as ``autopilot``, answers TIMESYNC with its boot time, ACKs commands with
    ``result``, and keeps every SET_POSITION_TARGET_LOCAL_NED it gets."""

    def __init__(self, port: int, autopilot: int, result: int = 0, custom_mode: int = 0x00060000, answer=True,
                 signing_key: bytes | None = None):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        if signing_key is not None:  # sign everything, accept signed frames only
            self.conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=None)
        self.autopilot, self.result, self.custom_mode, self.answer = autopilot, result, custom_mode, answer
        self.boot = time.monotonic() - 100.0  # booted 100 s ago
        self.setpoints, self.commands = [], []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        t_beat = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - t_beat > 0.2:
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, self.autopilot,
                                             mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                                             self.custom_mode, mavlink.MAV_STATE_ACTIVE)
                self.conn.mav.local_position_ned_send(int((now - self.boot) * 1000), 1, 2, -3, 0, 0, 0)
                t_beat = now
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                self.setpoints.append(msg)
            elif kind == "COMMAND_LONG":
                self.commands.append(msg)
                if self.answer:
                    self.conn.mav.command_ack_send(msg.command, self.result)
            elif kind == "TIMESYNC" and msg.tc1 == 0:
                self.conn.mav.timesync_send(int((time.monotonic() - self.boot) * 1e9), msg.ts1)

    def close(self):
        self.stop.set()
        self.thread.join(1.0)
        self.conn.close()


@pytest.fixture
def pair(request):
    autopilot, result, answer = getattr(request, "param", (mavlink.MAV_AUTOPILOT_PX4, 0, True))
    port = free_port()
    clock = MonotonicClock()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", clock)
    fake = FakeAutopilot(port, autopilot, result, answer=answer)
    receiving = threading.Event()

    def receive():
        while not receiving.is_set():
            link.receive(0.02)

    link.wait_heartbeat(5.0)
    thread = threading.Thread(target=receive, daemon=True)
    thread.start()
    yield link, fake, clock
    receiving.set()
    thread.join(1.0)
    fake.close()
    link.close()


def test_heartbeat_tells_px4_and_decodes_its_packed_mode(pair):
    link, fake, _ = pair
    assert link.autopilot.kind == PX4 and link.autopilot.system_id == 1
    assert link.mode.mode == (6, 0) and link.mode.is_offboard(PX4) and link.mode.armed


@pytest.mark.parametrize("pair", [(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, True)], indirect=True)
def test_heartbeat_tells_ardupilot(pair):
    link, _, _ = pair
    assert link.autopilot.kind == ARDUPILOT


def test_commands_are_acknowledged_and_the_mode_command_carries_small_integers(pair):
    link, fake, _ = pair
    link.request_offboard()
    command = [c for c in fake.commands if c.command == mavlink.MAV_CMD_DO_SET_MODE][-1]
    assert (command.param1, command.param2) == (1.0, 6.0)  # not the packed word
    assert link.set_message_interval(32, 50.0) == mavlink.MAV_RESULT_ACCEPTED
    interval = [c for c in fake.commands if c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL][-1]
    assert (interval.param1, interval.param2) == (32.0, 20000.0)


@pytest.mark.parametrize("pair", [(mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_RESULT_DENIED, True)], indirect=True)
def test_a_denied_command_raises_naming_the_result(pair):
    link, _, _ = pair
    with pytest.raises(CommandRejectedError, match="DENIED"):
        link.arm()


@pytest.mark.parametrize("pair", [(mavlink.MAV_AUTOPILOT_PX4, 0, False)], indirect=True)
def test_an_unanswered_command_raises_after_retries(pair):
    link, fake, _ = pair
    with pytest.raises(CommandRejectedError, match="not acknowledged"):
        link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), timeout_s=0.6)
    arms = [c for c in fake.commands if c.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [c.confirmation for c in arms] == [0, 1, 2]


def test_timesync_maps_the_autopilot_boot_time_to_the_executor_clock(pair):
    link, fake, clock = pair
    for _ in range(5):
        link.send_timesync()
        time.sleep(0.02)
    deadline = time.monotonic() + 2.0
    while link.time.source != "timesync" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert link.time.source == "timesync"
    # executor time = monotonic - epoch; autopilot time = monotonic - boot
    expected = fake.boot - clock.epoch_s
    assert link.time.offset_s() == pytest.approx(expected, abs=2e-3)


def test_the_setpoint_arrives_with_all_fields_and_type_mask_2048(pair):
    link, fake, clock = pair
    deadline = time.monotonic() + 2.0
    while not link.time.synchronised and time.monotonic() < deadline:  # from the fake's telemetry
        time.sleep(0.01)
    link.send_setpoint(clock.now_s(), (1.0, 2.0, -3.0), (0.5, -0.5, 0.1), (0.2, 0.3, -0.4), 1.25)
    deadline = time.monotonic() + 2.0
    while not fake.setpoints and time.monotonic() < deadline:
        time.sleep(0.01)
    sp = fake.setpoints[-1]
    assert sp.type_mask == 2048 and sp.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert (sp.target_system, sp.target_component) == (1, 1)
    got = [sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz, sp.afx, sp.afy, sp.afz, sp.yaw]
    assert got == pytest.approx([1.0, 2.0, -3.0, 0.5, -0.5, 0.1, 0.2, 0.3, -0.4, 1.25], abs=1e-6)
    # its time_boot_ms is the autopilot's clock now
    assert sp.time_boot_ms / 1000.0 == pytest.approx(time.monotonic() - fake.boot, abs=0.1)


def _wait_synchronised(link) -> None:
    deadline = time.monotonic() + 2.0
    while not link.time.synchronised and time.monotonic() < deadline:  # from the fake's telemetry
        time.sleep(0.01)
    assert link.time.synchronised


def _wait_setpoints(fake, n: int) -> list:
    deadline = time.monotonic() + 2.0
    while len(fake.setpoints) < n and time.monotonic() < deadline:
        time.sleep(0.01)
    return list(fake.setpoints)


def _orbit_reference(t0_s: float) -> Reference:
    t = t0_s + np.linspace(0.0, 5.0, 11)
    p = np.stack([3.0 * np.cos(t), 3.0 * np.sin(t), -2.0 - 0.1 * (t - t0_s)], axis=1)
    return Reference.cubic_spline(t, p, 0.5 * (t - t0_s))


def _sent_values(sp) -> list:
    return [sp.x, sp.y, sp.z, sp.vx, sp.vy, sp.vz, sp.afx, sp.afy, sp.afz, sp.yaw]


def test_the_core_framed_tick_setpoint_is_the_reference_sample_in_sequence_with_other_sends(pair):
    """The tick's frame comes from the core, the rest from pymavlink: one sequence, no loss seen."""
    link, fake, clock = pair
    _wait_synchronised(link)
    t0 = clock.now_s()
    reference = _orbit_reference(t0)
    times = [t0 + 0.1 * i for i in range(8)]
    samples = []
    for i, t_s in enumerate(times):
        samples.append(link.send_reference_setpoint(t_s, reference).copy())
        if i % 3 == 1:
            link.send_heartbeat()
    received = _wait_setpoints(fake, len(times))
    assert len(received) == len(times)
    for sp, t_s, sample in zip(received, times, samples):
        np.testing.assert_array_equal(sample, reference.evaluate(t_s))
        assert _sent_values(sp) == list(np.float32(sample[[0, 1, 2, 3, 4, 5, 6, 7, 8, 12]]))
        assert sp.type_mask == 2048 and sp.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and sp.yaw_rate == 0.0
        assert (sp.target_system, sp.target_component) == (1, 1)
        assert sp.time_boot_ms == round(link.time.to_autopilot_s(t_s) * 1000.0)
    seqs = [sp.get_seq() for sp in received]
    heartbeats_before = [sum(1 for j in range(i) if j % 3 == 1) for i in range(len(times))]
    assert [(s - seqs[0]) % 256 for s in seqs] == [i + h for i, h in enumerate(heartbeats_before)]
    assert fake.conn.mav_loss == 0  # the autopilot's view: no frame missing from the sequence


def test_after_an_ekf_reset_the_setpoints_carry_the_frame_offset_and_the_sample_stays_ours(pair):
    """``setpoint_offset_ned`` (the autopilot's local frame minus ours) is added to the position
    sent, and to nothing else; the sample returned stays in the executor's frame; the warm-up makes
    the frame with the offset, and the sequence has no hole."""
    link, fake, clock = pair
    _wait_synchronised(link)
    t0 = clock.now_s()
    reference = _orbit_reference(t0)
    offset = (1.5, -1.0, 0.25)
    link.send_reference_setpoint(t0, reference)
    link.setpoint_offset_ned = offset
    times = [t0 + 0.1 * i for i in range(1, 5)]
    samples = []
    for t_s in times:
        link.prepare_reference_setpoint(t_s, reference)
        assert link._prepared is not None and link._prepared.adjustment == (0.0, offset)
        samples.append(link.send_reference_setpoint(t_s, reference).copy())
    received = _wait_setpoints(fake, len(times) + 1)
    assert len(received) == len(times) + 1
    for sp, t_s, sample in zip(received[1:], times, samples):
        expected = reference.evaluate(t_s)
        np.testing.assert_array_equal(sample, expected)  # ours, without the offset
        shifted = expected.copy()
        shifted[0:3] += offset
        assert _sent_values(sp) == list(np.float32(shifted[[0, 1, 2, 3, 4, 5, 6, 7, 8, 12]]))
        assert sp.time_boot_ms == round(link.time.to_autopilot_s(t_s) * 1000.0)
    assert fake.conn.mav_loss == 0


def test_an_offset_set_between_the_warm_up_and_the_tick_is_in_the_frame_sent(pair):
    """The estimator sets the offset from another thread at any time: a frame prepared before it
    is not sent; the tick frames again with the offset."""
    link, fake, clock = pair
    _wait_synchronised(link)
    t0 = clock.now_s()
    reference = _orbit_reference(t0)
    link.prepare_reference_setpoint(t0, reference)
    link.setpoint_offset_ned = (0.5, 0.0, -0.25)
    link.send_reference_setpoint(t0, reference)
    expected = reference.evaluate(t0)
    expected[0:3] += (0.5, 0.0, -0.25)
    (sp,) = _wait_setpoints(fake, 1)
    assert _sent_values(sp) == list(np.float32(expected[[0, 1, 2, 3, 4, 5, 6, 7, 8, 12]]))


def test_led_setpoints_carry_p_plus_lead_v_and_v_plus_lead_a_never_below_the_floor(pair):
    """``setpoint_lead_s`` 0.3 s: the position sent is p + 0.3 v, the velocity v + 0.3 a, the
    acceleration and yaw as they are; the sample returned is the reference's own. A reference
    descending through the floor's height (NED down -0.3 m): while it is above the floor the lead
    never takes the setpoint below it; below it (the reference's own doing), the reference's z."""
    link, fake, clock = pair
    _wait_synchronised(link)
    t0 = clock.now_s()
    t = t0 + np.linspace(0.0, 5.0, 11)
    p = np.stack([0.5 * (t - t0), np.zeros_like(t), -0.5 + 0.1 * (t - t0)], axis=1)  # down 0.1 m/s
    reference = Reference.cubic_spline(t, p, np.zeros_like(t))
    link.setpoint_lead_s, link.setpoint_floor_down_m = 0.3, -0.3
    times = [t0 + 0.5 * i for i in range(1, 8)]
    samples = []
    for t_s in times:
        link.prepare_reference_setpoint(t_s, reference)
        samples.append(link.send_reference_setpoint(t_s, reference).copy())
    received = _wait_setpoints(fake, len(times))
    assert len(received) == len(times) and fake.conn.mav_loss == 0
    below_floor_seen = above_floor_seen = False
    for sp, t_s, sample in zip(received, times, samples):
        ref = reference.evaluate(t_s)
        np.testing.assert_array_equal(sample, ref)
        led = ref.copy()
        led[0:3] += 0.3 * ref[3:6]
        led[3:6] += 0.3 * ref[6:9]
        if ref[2] <= -0.3:  # the reference above the floor: the led setpoint stays above it too
            led[2] = min(led[2], -0.3)
            above_floor_seen = True
        else:
            led[2] = ref[2]
            below_floor_seen = True
        assert _sent_values(sp) == list(np.float32(led[[0, 1, 2, 3, 4, 5, 6, 7, 8, 12]]))
    assert above_floor_seen and below_floor_seen


def test_a_prepared_tick_sends_the_frame_made_ahead_and_frames_again_when_anything_changed(pair, monkeypatch):
    """The warm-up's frame is the one sent when nothing changed since; a send in between (its
    sequence number), another time, another reference or a new time mapping make the tick frame
    again. Whatever path: the values are the reference's at the tick's time, the stamp is the
    mapping's at the send and the sequence has no hole."""
    link, fake, clock = pair
    _wait_synchronised(link)
    t0 = clock.now_s()
    reference, other = _orbit_reference(t0), _orbit_reference(t0 + 0.05)
    framed = []

    class CountingEncoder:  # the link's encoder, counting its framings
        def __init__(self, encoder):
            self.encoder, self.sample = encoder, encoder.sample

        def reference_frame(self, *args):
            framed.append(args[1])
            return self.encoder.reference_frame(*args)

    monkeypatch.setattr(link, "_encoder", CountingEncoder(link._encoder))

    def new_mapping():  # a TIMESYNC with no round trip, 10 ms off the last: the mapping moves
        now = clock.now_s()
        link.time.add_timesync(now, now, link.time.to_autopilot_s(now) - 0.010)

    # (prepared for, sent as, what happens in between): which sends must frame again
    cases = [((t0, reference), (t0, reference), None),
             ((t0 + 0.1, reference), (t0 + 0.1, reference), link.send_heartbeat),
             ((t0 + 0.2, reference), (t0 + 0.25, reference), None),
             ((t0 + 0.3, reference), (t0 + 0.3, other), None),
             ((t0 + 0.4, reference), (t0 + 0.4, reference), None),
             ((t0 + 0.5, reference), (t0 + 0.5, reference), new_mapping)]
    sent, reframed = [], []
    for (t_prepared, ref_prepared), (t_s, ref), in_between in cases:
        link.prepare_reference_setpoint(t_prepared, ref_prepared)
        if in_between is not None:
            in_between()
        before = len(framed)
        sent.append((t_s, ref, link.send_reference_setpoint(t_s, ref).copy(), link.time.to_autopilot_s(t_s)))
        reframed.append(len(framed) > before)
    assert reframed == [False, True, True, True, False, True]
    received = _wait_setpoints(fake, len(cases))
    time.sleep(0.2)
    assert len(fake.setpoints) == len(cases)  # the warm sends went to the link's own sink, not here
    for sp, (t_s, ref, sample, t_autopilot_s) in zip(received, sent):
        np.testing.assert_array_equal(sample, ref.evaluate(t_s))
        assert _sent_values(sp) == list(np.float32(sample[[0, 1, 2, 3, 4, 5, 6, 7, 8, 12]]))
        assert abs(sp.time_boot_ms - t_autopilot_s * 1000.0) <= 1.0
    assert fake.conn.mav_loss == 0


def test_the_tick_setpoint_on_a_signed_link_is_signed(tmp_path):
    key = bytes(range(32))
    port = free_port()
    clock = MonotonicClock()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", clock, signing_key=key, require_signing=True)
    fake = FakeAutopilot(port, mavlink.MAV_AUTOPILOT_PX4, signing_key=key)
    stop = threading.Event()
    thread = threading.Thread(target=lambda: [link.receive(0.02) for _ in iter(stop.is_set, True)], daemon=True)
    try:
        link.wait_heartbeat(5.0)
        thread.start()
        _wait_synchronised(link)
        t0 = clock.now_s()
        reference = _orbit_reference(t0)
        sample = link.send_reference_setpoint(t0 + 0.5, reference).copy()
        (sp,) = _wait_setpoints(fake, 1)
        assert sp.get_signed()  # pymavlink's encoder signed it; the fake accepts signed frames only
        assert _sent_values(sp) == list(np.float32(sample[[0, 1, 2, 3, 4, 5, 6, 7, 8, 12]]))
    finally:
        stop.set()
        thread.join(1.0)
        fake.close()
        link.close()


def test_no_heartbeat_is_a_clear_error():
    link = AutopilotLink(f"udpin:127.0.0.1:{free_port()}", MonotonicClock())
    try:
        with pytest.raises(NoHeartbeatError, match="no autopilot heartbeat"):
            link.wait_heartbeat(0.3)
    finally:
        link.close()


def test_time_mapping_prefers_the_shortest_round_trip_and_falls_back_to_telemetry():
    mapping = TimeMapping()
    assert not mapping.synchronised
    mapping.add_arrival(10.003, 5.0)
    mapping.add_arrival(10.101, 5.1)  # 1 ms less delay
    assert mapping.source == "telemetry" and mapping.offset_s() == pytest.approx(5.001)
    mapping.add_timesync(20.0, 20.010, 15.0)   # 10 ms round trip: offset 5.005
    mapping.add_timesync(21.0, 21.002, 16.0)   # 2 ms: offset 5.001
    assert mapping.source == "timesync" and mapping.offset_s() == pytest.approx(5.001)
    assert mapping.to_autopilot_s(mapping.to_executor_s(3.0)) == pytest.approx(3.0)


def test_time_mapping_follows_an_autopilot_clock_that_runs_slow_from_timesync_and_from_telemetry():
    """A lockstep simulator at 1/1.1 of real time: t_exec = 1.1 t_autopilot + 5. A fixed offset
    would be 0.1 s wrong after one second; the fitted rate keeps the mapping within a millisecond."""
    rng = np.random.default_rng(3)
    mapping = TimeMapping()
    for k in range(20):  # one TIMESYNC a second, round trips of 0.2 to 5 ms, uneven legs
        t_ap = 10.0 + k
        up, down = rng.uniform(0.1e-3, 2.5e-3, 2)
        t_send = 1.1 * t_ap + 5.0 - up
        mapping.add_timesync(t_send, t_send + up + down, t_ap)
    assert mapping.skew == pytest.approx(0.1, abs=2e-4)
    for t_ap in (12.0, 29.0, 31.5):  # inside, at the end of and just after the samples
        assert mapping.to_executor_s(t_ap) == pytest.approx(1.1 * t_ap + 5.0, abs=1.5e-3)
    assert mapping.to_autopilot_s(mapping.to_executor_s(17.25)) == pytest.approx(17.25, abs=1e-12)
    # The same clock seen only through telemetry stamps: 50 Hz, 1 ms least delay, queueing on top.
    telemetry = TimeMapping()
    for t_ap in np.arange(0.0, 12.0, 0.02):
        telemetry.add_arrival(1.1 * t_ap + 5.0 + 1e-3 + rng.exponential(5e-3), t_ap)
    assert telemetry.source == "telemetry" and telemetry.skew == pytest.approx(0.1, abs=1e-3)
    assert telemetry.to_executor_s(11.0) == pytest.approx(1.1 * 11.0 + 5.0 + 1e-3, abs=2e-3)


def test_time_mapping_fits_a_slow_clock_when_one_round_trip_is_far_shorter_than_the_rest():
    """On a loaded machine (tools/run-tests --under-load) one lucky round trip of 0.2 ms among
    queued ones of 3-20 ms: the shorter half still counts, so the rate is fitted once the samples
    span min_fit_span_s, as on an idle machine, not only when more lucky ones come."""
    rng = np.random.default_rng(5)
    mapping = TimeMapping()
    for k in range(6):  # 5 s of one TIMESYNC a second
        t_ap = 10.0 + k
        round_trip = 0.2e-3 if k == 0 else rng.uniform(3e-3, 20e-3)
        up = rng.uniform(0.0, round_trip)
        t_send = 1.1 * t_ap + 5.0 - up
        mapping.add_timesync(t_send, t_send + round_trip, t_ap)
    assert mapping.skew == pytest.approx(0.1, abs=0.01)
    # Each offset errs by at most half its round trip: 10 ms here, where no skew would be 0.5 s off.
    assert mapping.to_executor_s(15.0) == pytest.approx(1.1 * 15.0 + 5.0, abs=0.012)


def test_time_mapping_before_the_fit_takes_a_new_slow_round_trip_over_an_old_quick_one():
    """A 10 % slow clock, t_exec = 1.1 t_ap + 5, before 3 s of samples: a 0.7 ms round trip 2 s
    old carries 0.2 s of drift, a 20 ms one just in at most 10 ms of error; the mapping takes the
    new one (taking the old one made every position stale on a loaded machine)."""
    mapping = TimeMapping()
    for t_ap, round_trip in ((0.09, 0.7e-3), (1.28, 8e-3), (2.2, 20e-3)):
        t_send = 1.1 * t_ap + 5.0 - 0.5 * round_trip
        mapping.add_timesync(t_send, t_send + round_trip, t_ap)
    assert mapping.skew == 0.0  # 2.1 s of samples: too short to fit the rate
    assert mapping.to_executor_s(2.2) == pytest.approx(1.1 * 2.2 + 5.0, abs=0.011)


def test_time_mapping_without_enough_span_has_no_skew_and_takes_the_latest_samples():
    mapping = TimeMapping()
    mapping.add_timesync(20.0, 20.002, 15.0)
    mapping.add_timesync(20.5, 20.501, 15.5)  # 1 ms: offset 5.0005
    assert mapping.skew == 0.0 and mapping.offset_s() == pytest.approx(5.0005)


def test_modes_and_autopilots_decode():
    assert decode_mode(PX4, 0, 3 << 16).mode == (3, 0)
    assert decode_mode(PX4, 0, (4 << 16) | (3 << 24)).mode == (4, 3)
    assert decode_mode(ARDUPILOT, mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 4).is_offboard(ARDUPILOT)
    assert not decode_mode(ARDUPILOT, 0, 5).is_offboard(ARDUPILOT)
    assert autopilot_kind(mavlink.MAV_AUTOPILOT_GENERIC) is None


@pytest.mark.parametrize("url", ["udpin:127.0.0.1:14540", "udpout:10.0.0.2:14550", "tcp:127.0.0.1:5760",
                                 "/dev/ttyACM0"])
def test_connection_strings_accepted(url):
    assert check_connection_string(url) == url


@pytest.mark.parametrize("url", ["", "udpin::14540", "udpin:127.0.0.1", "udpin:127.0.0.1:99999", "http://x",
                                 "udp:localhost:port"])
def test_bad_connection_strings_are_clear_errors(url):
    with pytest.raises(InvalidArgumentError, match="connection"):
        check_connection_string(url)


class PeerAddingSocket:
    """Stands in for a udpin connection's socket: each ``sendto`` first lets a new peer in, as
    the receive thread does when a datagram from a new address arrives mid-send."""

    def __init__(self, connection) -> None:
        self.connection, self.sent = connection, []

    def sendto(self, data, address):
        self.connection.clients.add(("127.0.0.1", 40000 + len(self.sent)))
        self.sent.append(address)


def test_a_peer_first_heard_during_a_send_does_not_break_the_send():
    link = AutopilotLink(f"udpin:127.0.0.1:{free_port()}", MonotonicClock())
    connection = link.connection
    port = connection.port
    try:
        connection.clients.update({("127.0.0.1", 30001), ("127.0.0.1", 30002)})
        connection.port = PeerAddingSocket(connection)
        link.send_heartbeat()  # pymavlink's plain set: "Set changed size during iteration"
        assert sorted(connection.port.sent) == [("127.0.0.1", 30001), ("127.0.0.1", 30002)]
        assert len(connection.clients) == 4  # the new peers are kept, and answered next time
        link.send_heartbeat()
        assert len(connection.port.sent) == 6
    finally:
        connection.port = port
        link.close()


def test_the_warm_send_goes_to_a_sink_of_our_own_and_is_drained_there():
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    warmer = SendPathWarmer(sender)
    try:
        assert warmer.sink_address[0] == "127.0.0.1"
        for _ in range(20):
            warmer.warm(b"\xfd" + bytes(64))
            time.sleep(0.005)
        time.sleep(0.05)
        left = 0
        try:
            while warmer.sink.recv(100) == b"\xfd" + bytes(64):
                left += 1
        except BlockingIOError:
            pass
        assert left <= 2  # each warm send drained what had arrived: the sink does not fill up
        sender.close()
        warmer.warm(b"\xfd")  # a send that fails is ignored: warming never costs a tick
    finally:
        warmer.close()


def test_udp_links_warm_their_send_path_and_others_do_not():
    udp = AutopilotLink(f"udpin:127.0.0.1:{free_port()}", MonotonicClock())
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    tcp = AutopilotLink(f"tcp:127.0.0.1:{listener.getsockname()[1]}", MonotonicClock())
    signed = AutopilotLink(f"udpin:127.0.0.1:{free_port()}", MonotonicClock(), signing_key=bytes(range(32)))
    try:
        assert udp._warmer is not None and udp._warmer.sock is udp.connection.port
        assert tcp._warmer is None and signed._warmer is None  # nor on links whose tick pymavlink frames
    finally:
        udp.close()
        tcp.close()
        signed.close()
        listener.close()
    assert udp._warmer.sink.fileno() == -1  # closed with the link


def test_the_gimbal_of_the_autopilots_vehicle_is_heard_and_other_components_are_not():
    link = AutopilotLink(f"udpin:127.0.0.1:{free_port()}", MonotonicClock())
    try:
        link.autopilot = AutopilotInfo(PX4, 1, 1, mavlink.MAV_TYPE_QUADROTOR)
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=154)  # MAV_COMP_ID_GIMBAL of system 1
        gimbal = mav.gimbal_device_attitude_status_encode(1, 191, 0, 32, [1, 0, 0, 0], 0, 0, 0, 0)
        gimbal.pack(mav)
        other = mavlink.MAVLink(None, srcSystem=7, srcComponent=154).gimbal_device_attitude_status_encode(
            1, 191, 0, 32, [1, 0, 0, 0], 0, 0, 0, 0)
        other.pack(mavlink.MAVLink(None, srcSystem=7, srcComponent=154))
        assert link.from_vehicle(gimbal) and not link.from_autopilot(gimbal) and link._allowed(gimbal)
        assert not link.from_vehicle(other) and not link._allowed(other)
        position = mav.local_position_ned_encode(0, 0, 0, 0, 0, 0, 0)
        position.pack(mav)
        assert not link._allowed(position)  # only the gimbal's attitude, not telemetry from a component
    finally:
        link.close()


class Impostor:
    """A host on the udpin port that is not the autopilot: a UDP socket of its own that sends
    MAVLink (``heartbeat`` as a GCS, or claiming to be the autopilot) and counts what it gets."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)  # the autopilot's ids: a spoof

    def send(self, message) -> None:
        self.socket.sendto(message.pack(self.mav), ("127.0.0.1", self.port))

    def heartbeat(self, autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 0, 3))

    def received_bytes(self) -> int:
        total = 0
        while True:
            try:
                total += len(self.socket.recv(65535))
            except BlockingIOError:
                return total

    def close(self) -> None:
        self.socket.close()


def _receiving(link, returned: list | None = None):
    """A receive thread; what ``receive`` returns goes to ``returned``."""
    stop = threading.Event()
    keep = (lambda _: None) if returned is None else returned.append
    thread = threading.Thread(target=lambda: [keep(link.receive(0.02)) for _ in iter(stop.is_set, True)], daemon=True)
    thread.start()
    return stop, thread


def test_udpin_answers_the_autopilot_only_not_an_impostor_that_spoke_first():
    """An impostor sends first (a GCS heartbeat and a spoofed position), and then heartbeats
    with the autopilot's own ids from its own address: it receives 0 bytes, while the autopilot
    gets the heartbeats and setpoints; its messages are dropped (never returned: a position
    spoofed with the autopilot's ids would reach the estimate), the pin is said once."""
    port = free_port()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", MonotonicClock())
    impostor = Impostor(port)
    impostor.heartbeat(mavlink.MAV_AUTOPILOT_INVALID)  # a GCS: no autopilot to pin
    impostor.send(mavlink.MAVLink_local_position_ned_message(1000, 9.0, 9.0, -9.0, 0, 0, 0))
    time.sleep(0.1)
    fake = FakeAutopilot(port, mavlink.MAV_AUTOPILOT_PX4)
    stop = thread = None
    try:
        link.wait_heartbeat(5.0)
        returned = []
        stop, thread = _receiving(link, returned)
        _wait_synchronised(link)
        for _ in range(10):
            impostor.heartbeat()  # the autopilot's ids, from another address
            impostor.send(mavlink.MAVLink_local_position_ned_message(2000, 9.0, 9.0, -9.0, 0, 0, 0))
            link.send_heartbeat()
            link.send_setpoint(1.0, (1, 2, -3), (0, 0, 0), (0, 0, 0), 0.0)
            time.sleep(0.03)
        _wait_setpoints(fake, 5)
        time.sleep(0.2)
        assert impostor.received_bytes() == 0
        assert link.peer == ('127.0.0.1', fake.conn.port.getsockname()[1])
        assert link.rejected["unpinned_address"] >= 20
        positions = [m for m, _ in filter(None, returned) if m.get_type() == "LOCAL_POSITION_NED"]
        assert positions and all(m.x == 1.0 for m in positions)  # the autopilot's, never the spoof
        assert [(c.previous, c.address, c.why) for c in link.peer_changes] == [(None, link.peer, "first heartbeat")]
    finally:
        if stop is not None:
            stop.set()
            thread.join(1.0)
        fake.close()
        impostor.close()
        link.close()


def test_udpin_repins_after_the_autopilot_was_silent_or_on_a_signed_heartbeat():
    """A new address is taken for the autopilot's only when it speaks after the pinned one was
    silent for repin_silence_s, or at once when its heartbeat is signed; an unsigned heartbeat
    from a third address while the autopilot speaks changes nothing."""
    port = free_port()
    key = bytes(range(32))
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", MonotonicClock(), signing_key=key, repin_silence_s=0.5)
    first = FakeAutopilot(port, mavlink.MAV_AUTOPILOT_PX4, signing_key=key)
    stop = thread = None
    try:
        link.wait_heartbeat(5.0)
        stop, thread = _receiving(link)
        assert link.peer[1] == first.conn.port.getsockname()[1]
        first.close()
        second = FakeAutopilot(port, mavlink.MAV_AUTOPILOT_PX4, signing_key=key)  # signed, a new address
        time.sleep(0.3)  # under repin_silence_s: the signature pins it
        assert link.peer[1] == second.conn.port.getsockname()[1]
        impostor = Impostor(port)  # unsigned, while the autopilot speaks: ignored
        for _ in range(5):
            impostor.heartbeat()
            time.sleep(0.05)
        assert link.peer[1] == second.conn.port.getsockname()[1]
        second.close()
        time.sleep(0.8)  # silent for longer than repin_silence_s
        impostor.heartbeat()
        time.sleep(0.2)
        assert link.peer == impostor.socket.getsockname()
        assert [c.why for c in link.peer_changes][:2] == ["first heartbeat", "signed heartbeat"]
        assert link.peer_changes[-1].why.startswith("silent for")
        impostor.close()
    finally:
        if stop is not None:
            stop.set()
            thread.join(1.0)
        link.close()
