"""The MAVLink link to a PX4 or ArduPilot autopilot (pymavlink), as a companion computer.

What it does, and nothing more (the executor decides what to send):

* connects with pymavlink's connection strings (``udpin:HOST:PORT`` listens and answers the
  peers it hears, ``udpout:HOST:PORT`` sends to a fixed address, ``udp:`` is pymavlink's
  ``udpin``, ``tcp:HOST:PORT`` is a client, ``tcpin:`` a server, a serial device with a baud
  rate), speaking MAVLink 2 from the first byte (``MAVLINK20=1`` before pymavlink is imported);
* identifies itself as an onboard computer (component 191) with a 1 Hz heartbeat;
* waits for the autopilot's heartbeat and tells PX4 from ArduPilot by its ``autopilot`` field;
* commands with COMMAND_LONG and waits for the matching COMMAND_ACK;
* maps the autopilot's boot time to the executor's clock (``TimeMapping``: TIMESYNC, or the
  offset fitted from telemetry arrivals where the autopilot does not answer TIMESYNC);
* sends SET_POSITION_TARGET_LOCAL_NED with position, velocity, acceleration and yaw; the control
  tick's setpoint (``send_reference_setpoint``) is sampled and framed by the C++ core in one call
  (``SetpointFrameEncoder``, byte-for-byte pymavlink's frame) and written with pymavlink's
  transport; a signed link, or one not speaking MAVLink 2, goes through pymavlink's encoder.
  ``prepare_reference_setpoint`` makes the tick's frame ahead (the executor's warm-up) and, on a
  UDP link, sends it to a loopback sink of its own (``SendPathWarmer``) to warm the send path.

Thread safety: one thread receives (``receive``), any thread may send (sends are serialised by
a lock; a ``udpin`` connection's peers iterate over a copy, ``PeerSet``); pymavlink's
connection is otherwise not shared.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 from the start

import errno
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Iterable

import numpy as np
from pymavlink import mavutil

from diffwam_exec.mavlink.clock import Clock
from diffwam_exec.core import SAMPLE, Reference, SetpointFrameEncoder
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.mavlink.signing import setup_signing
from diffwam_exec.mavlink.protocol import (ARDUCOPTER_GUIDED, ONBOARD_COMPONENT, PX4, PX4_MAIN_MODE_OFFBOARD,
    TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW, VEHICLE_COMPONENT_MESSAGES, AutopilotInfo, AutopilotMode,
    CommandRejectedError, LinkError, NoHeartbeatError, autopilot_kind, check_connection_string, decode_mode)
from diffwam_exec.mavlink.send_path import PreparedSetpoint, SendPathWarmer
from diffwam_exec.mavlink.time_mapping import TimeMapping
from diffwam_exec.mavlink.udp_peers import PeerChange, PeerSet, next_datagram_message
from diffwam_exec.mavlink.answers import Answers

mavlink = mavutil.mavlink


class AutopilotLink:
    """See the module docstring. ``clock`` gives the executor time of every arrival."""

    def __init__(self, url: str, clock: Clock, baud: int = 57600, system_id: int = 1,
                 component_id: int = ONBOARD_COMPONENT, signing_key: bytes | None = None,
                 require_signing: bool = False, allowed_ids: Iterable[tuple[int, int]] = (),
                 core_frames: bool = True, repin_silence_s: float = 10.0) -> None:
        """``signing_key``: MAVLink 2 signing of everything sent; with ``require_signing`` only
        signed messages are accepted. ``allowed_ids``: the (system, component) pairs whose
        heartbeats, telemetry and ACKs count; empty: the first autopilot heard, and only it.
        ``core_frames``: the tick's setpoints framed by the core (False: by pymavlink, as a
        signed link always is; for comparison).

        On ``udpin`` the link answers one address only, the autopilot's: the address of the
        first allowed autopilot heartbeat (pymavlink's own udpin answers every sender, so any
        host that sent one packet would receive the setpoint stream). Nothing is sent before it.
        Messages from any other address are dropped (``rejected["unpinned_address"]``). It
        re-pins to a new address only on a signed heartbeat of the autopilot (a link with a
        signing key), or on the autopilot's heartbeat after it was silent for
        ``repin_silence_s``; every pin is in ``peer_changes``."""
        self.url = check_connection_string(url)
        self.clock = clock
        if require_signing and signing_key is None:
            raise InvalidArgumentError("require_signing needs a signing key")
        self.allowed_ids = frozenset((int(s), int(c)) for s, c in allowed_ids)
        self.connection = mavutil.mavlink_connection(url, baud=baud, source_system=system_id,
                                                     source_component=component_id, autoreconnect=True)
        udp = isinstance(self.connection, mavutil.mavudp)
        self._udp = udp
        self.repin_silence_s = float(repin_silence_s)
        self.peer: tuple | None = None  # udpin: the autopilot's address, the only one answered
        self.peer_changes: deque[PeerChange] = deque(maxlen=64)
        self._sender: tuple | None = None  # udpin: the address of the datagram received last
        self._pinning = udp and bool(getattr(self.connection, "udp_server", False))
        if udp:
            # pymavlink's udpin send iterates the peers it has heard from while the receive
            # thread adds new ones: a peer first heard mid-send raised "Set changed size during
            # iteration" out of the tick's send. Sends iterate a snapshot instead.
            self.connection.clients = PeerSet(self.connection.clients)
        if self._pinning:
            self.connection.recv = self._receive_datagram  # senders are not made peers
        if signing_key is not None:
            setup_signing(self.connection, signing_key, require_signing)
        self.signing = signing_key is not None
        self.rejected: Counter[str] = Counter()  # messages dropped, by reason
        self.time = TimeMapping()
        self.autopilot: AutopilotInfo | None = None
        self.mode: AutopilotMode | None = None
        self.t_last_heartbeat_s: float | None = None
        self.landed_state: int | None = None  # EXTENDED_SYS_STATE.landed_state, once heard
        self.home_ned: tuple[float, float, float] | None = None  # HOME_POSITION x, y, z (local NED), once heard
        self.last_statustext = ""  # the autopilot's last STATUSTEXT (a pre-arm check's reason)
        self._send_lock = threading.Lock()
        self.answers = Answers(clock)  # COMMAND_ACK and PARAM_VALUE, for the thread that asked
        self._encoder = SetpointFrameEncoder(system_id, component_id)
        self._prepared: PreparedSetpoint | None = None  # the next tick's frame, made ahead
        # Autopilot local frame - executor frame (m, NED), set after the autopilot's EKF reset its
        # position (StateEstimator): added to every reference setpoint sent. None: no offset.
        self.setpoint_offset_ned: tuple[float, float, float] | None = None
        # How far ahead of the reference setpoints are sent (s): p + lead v, v + lead a, the
        # reference that far ahead to first order, for an autopilot that follows them that late
        # (config.setpoint_lead_s). The lead never takes a setpoint below the floor (NED down,
        # executor frame) that the reference itself keeps above.
        self.setpoint_lead_s = 0.0
        self.setpoint_floor_down_m = math.inf
        # The core writes unsigned MAVLink 2 frames only.
        self._core_frames = core_frames and signing_key is None and mavlink.WIRE_PROTOCOL_VERSION == "2.0"
        self._warmer = SendPathWarmer(self.connection.port) if udp and self._core_frames else None
        self._timesync_sent: dict[int, float] = {}    # ts1 (ns) -> executor send time

    # -- sending -------------------------------------------------------------------------------------

    def _send(self, send, *args) -> None:
        with self._send_lock:
            send(*args)

    def send_heartbeat(self) -> None:
        mav = self.connection.mav
        self._send(mav.heartbeat_send, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                   mavlink.MAV_STATE_ACTIVE)

    def send_timesync(self) -> None:
        now = self.clock.now_s()
        ts1 = int(now * 1e9)
        self._timesync_sent[ts1] = now
        if len(self._timesync_sent) > 64:
            self._timesync_sent.pop(next(iter(self._timesync_sent)))
        self._send(self.connection.mav.timesync_send, 0, ts1)

    def send_setpoint(self, t_s: float, p_ned, v_ned, a_ned, yaw_rad: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED for executor time ``t_s``: NED position (m), velocity
        (m/s), acceleration (m/s^2) and yaw (rad); yaw rate ignored (type_mask 2048)."""
        target = self._target()
        self._send(self.connection.mav.set_position_target_local_ned_send, self._boot_ms(t_s), target.system_id,
                   target.component_id, mavlink.MAV_FRAME_LOCAL_NED, TYPE_MASK_POSITION_VELOCITY_ACCELERATION_YAW,
                   float(p_ned[0]), float(p_ned[1]), float(p_ned[2]), float(v_ned[0]), float(v_ned[1]),
                   float(v_ned[2]), float(a_ned[0]), float(a_ned[1]), float(a_ned[2]), float(yaw_rad), 0.0)

    def send_reference_setpoint(self, t_s: float, reference: Reference):
        """The control tick's send: ``reference`` sampled at executor time ``t_s`` (inside its
        span) and sent as ``send_setpoint`` would (``sent_sample``: with the lead and the offset),
        sampled and framed in one core call where nothing is added (or the frame
        ``prepare_reference_setpoint`` made for this very send). Returns the reference's sample
        (``Reference.evaluate``'s layout, in the executor's frame, without the lead), a buffer
        that the next call overwrites."""
        target = self._target()
        encoder = self._encoder
        prepared, self._prepared = self._prepared, None
        if not self._core_frames:  # pymavlink's encoder (a signed link)
            sample = reference.evaluate(t_s)
            sent = self.sent_sample(sample)
            self.send_setpoint(t_s, sent[SAMPLE.p], sent[SAMPLE.v], sent[SAMPLE.a], sent[SAMPLE.yaw])
            encoder.sample[:] = sample
            return encoder.sample
        mav = self.connection.mav
        time_boot_ms = self._boot_ms(t_s)
        with self._send_lock:  # the sequence number is shared with pymavlink's own sends
            adjustment = self._adjustment()
            if prepared is not None and prepared.matches(reference, t_s, time_boot_ms, mav.seq, target, adjustment):
                frame = prepared.frame
            else:  # not prepared, another send took its sequence number, the time mapping or an offset moved
                frame = self._tick_frame(reference, t_s, time_boot_ms, mav.seq, target)
            self._write(frame)
        return encoder.sample

    def sent_sample(self, sample: np.ndarray) -> np.ndarray:
        """What is sent for a reference ``sample`` (executor frame): led by ``setpoint_lead_s``
        (position + lead velocity, velocity + lead acceleration; continuous wherever the
        reference's p, v, a are), no lower than the floor unless the reference is, and offset into
        the autopilot's frame by ``setpoint_offset_ned``. A new array."""
        sent = np.array(sample, dtype=np.float64)
        lead = self.setpoint_lead_s
        if lead:
            sent[SAMPLE.p] += lead * sample[SAMPLE.v]
            sent[SAMPLE.v] += lead * sample[SAMPLE.a]
            sent[2] = min(sent[2], max(sample[2], self.setpoint_floor_down_m))  # NED: down is +z
        if self.setpoint_offset_ned is not None:
            sent[SAMPLE.p] += self.setpoint_offset_ned
        return sent

    def _adjustment(self) -> tuple:
        """What ``sent_sample`` adds now (lead, offset): a prepared frame is valid while it holds."""
        return (self.setpoint_lead_s, self.setpoint_offset_ned)

    def _tick_frame(self, reference: Reference, t_s: float, time_boot_ms: int, seq: int, target) -> bytes:
        """The core-made frame of the tick at ``t_s``, the reference's sample left in the
        encoder's ``sample``: one core call when nothing is added to the sample (the usual case,
        warmed by ``prepare_reference_setpoint``), else sampled, adjusted and framed."""
        encoder = self._encoder
        if not self.setpoint_lead_s and self.setpoint_offset_ned is None:
            return encoder.reference_frame(reference, t_s, time_boot_ms, seq, target.system_id, target.component_id)
        sample = reference.evaluate(t_s)
        frame = encoder.sample_frame(self.sent_sample(sample), time_boot_ms, seq, target.system_id,
                                     target.component_id)
        encoder.sample[:] = sample  # returned in the executor's frame and without the lead
        return frame

    def _write(self, frame: bytes) -> None:
        """A frame made with the connection's next sequence number, written with pymavlink's
        transport and counted as pymavlink counts its own sends. Call under ``_send_lock``."""
        mav = self.connection.mav
        self.connection.write(frame)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)

    def prepare_reference_setpoint(self, t_s: float, reference: Reference) -> None:
        """``send_reference_setpoint``'s work without the send (nothing is written or counted),
        run just before a tick: the frame, with the sequence number the next send will carry,
        is kept for the tick's ``send_reference_setpoint(t_s, reference)``, which then only
        writes it (it frames again if another send took that number in between, or if a new
        time mapping changed the frame's time_boot_ms). It also brings the tick's code and data
        into the CPU caches, which a 20 ms sleep empties (docs/BENCHMARKS.md). Call it from the
        thread that sends the ticks: it uses their buffers."""
        self._prepared = None
        target = self.autopilot
        if target is None or not self._core_frames:
            return
        seq = self.connection.mav.seq
        time_boot_ms = self._boot_ms(t_s)
        adjustment = self._adjustment()
        frame = self._tick_frame(reference, t_s, time_boot_ms, seq, target)
        self._prepared = PreparedSetpoint(reference, t_s, time_boot_ms, seq, target, adjustment, frame)
        if self._warmer is not None:
            self._warmer.warm(frame)

    def _boot_ms(self, t_s: float) -> int:
        return max(0, int(round(self.time.to_autopilot_s(t_s) * 1000.0))) & 0xFFFFFFFF

    def command(self, command: int, params=(0, 0, 0, 0, 0, 0, 0), timeout_s: float = 3.0,
                retries: int = 2) -> int:
        """COMMAND_LONG, retried (confirmation counting up) until acknowledged; returns the
        MAV_RESULT, raises ``CommandRejectedError`` with no answer. Needs ``receive`` running
        on another thread (it delivers the ACK)."""
        target = self._target()
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for confirmation in range(retries + 1):
            t_sent = self.clock.now_s()
            self._send(self.connection.mav.command_long_send, target.system_id, target.component_id, command,
                       confirmation, *p)
            result = self.answers.ack_after(command, t_sent, t_sent + timeout_s / (retries + 1))
            if result == mavlink.MAV_RESULT_IN_PROGRESS:
                return self.answers.final_ack(command, self.clock.now_s() + timeout_s)
            if result is not None:
                return result
        raise CommandRejectedError(f"command {command} not acknowledged within {timeout_s} s")

    def command_ok(self, command: int, params=(0, 0, 0, 0, 0, 0, 0), what: str = "", timeout_s: float = 3.0) -> None:
        result = self.command(command, params, timeout_s)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            name = mavlink.enums["MAV_RESULT"][result].name if result in mavlink.enums["MAV_RESULT"] else str(result)
            reason = f" ({self.last_statustext})" if self.last_statustext else ""
            raise CommandRejectedError(f"{what or command}: the autopilot answered {name}{reason}", result,
                                       self._target().kind)

    def set_message_interval(self, message_id: int, rate_hz: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL; returns the MAV_RESULT (ArduPilot denies ODOMETRY)."""
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / rate_hz))

    def request_offboard(self) -> None:
        """PX4 OFFBOARD (DO_SET_MODE 1, 6) or ArduPilot GUIDED (DO_SET_MODE 1, 4)."""
        kind = self._target().kind
        main = PX4_MAIN_MODE_OFFBOARD if kind == PX4 else ARDUCOPTER_GUIDED
        self.command_ok(mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main),
                        "switch to OFFBOARD" if kind == PX4 else "switch to GUIDED")

    def arm(self) -> None:
        self.command_ok(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), "arm")

    def takeoff(self, altitude_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF, param7 = altitude above home (ArduCopter's relative altitude)."""
        self.command_ok(mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, 0, 0, altitude_m), "take off")

    def land(self) -> None:
        self.command_ok(mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, math.nan, 0, 0, 0), "land")

    def request_message(self, message_id: int, timeout_s: float = 1.0) -> None:
        """MAV_CMD_REQUEST_MESSAGE: the autopilot sends ``message_id`` once (HOME_POSITION, ...)."""
        self.command_ok(mavlink.MAV_CMD_REQUEST_MESSAGE, (message_id,), f"request message {message_id}", timeout_s)

    def get_param(self, name: str, timeout_s: float = 2.0) -> float:
        """A parameter's value (PARAM_REQUEST_READ, answered by PARAM_VALUE); ``LinkError`` if
        unanswered (an autopilot that has no such parameter does not answer)."""
        return self._param_exchange(name, None, timeout_s)

    def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> float:
        """PARAM_SET, read back from the PARAM_VALUE the autopilot answers with; returns the value
        it now has (``LinkError`` if unanswered or not the value asked for)."""
        got = self._param_exchange(name, float(value), timeout_s)
        if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-6):
            raise LinkError(f"parameter {name}: set to {value}, the autopilot kept {got}")
        return got

    def _param_exchange(self, name: str, value: float | None, timeout_s: float, tries: int = 2) -> float:
        target = self._target()
        for _ in range(tries):
            t_sent = self.clock.now_s()
            if value is None:
                self._send(self.connection.mav.param_request_read_send, target.system_id, target.component_id,
                           name.encode(), -1)
            else:
                self._send(self.connection.mav.param_set_send, target.system_id, target.component_id, name.encode(),
                           value, mavlink.MAV_PARAM_TYPE_REAL32)
            got = self.answers.param_after(name, t_sent, t_sent + timeout_s / tries)
            if got is not None:
                return got
        raise LinkError(f"parameter {name}: no answer within {timeout_s} s")

    # -- receiving -----------------------------------------------------------------------------------

    def receive(self, timeout_s: float = 0.05):
        """The next accepted message (or None within ``timeout_s``), with its executor arrival
        time: ``(message, t_arrival_s)``. Heartbeats, ACKs and TIMESYNC answers are handled
        here and also returned. A rejected message (malformed, wrongly signed or unsigned, from
        another sender, or with the autopilot's ids from another address than the autopilot's)
        is counted in ``rejected`` and never returned: the caller cannot tell an impostor that
        copies the autopilot's ids from the autopilot."""
        # recv_msg, not recv_match: recv_match drops BAD_DATA (malformed, unsigned) silently,
        # and those are counted here.
        deadline = time.monotonic() + timeout_s
        while True:
            message = (next_datagram_message(self.connection, self.rejected) if self._udp
                       else self.connection.recv_msg())
            if message is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return None
                self.connection.select(min(remaining, 0.05))
                continue
            now = self.clock.now_s()
            why = self._rejection(message, now)
            if not why:
                break
            self.rejected[why] += 1
            if time.monotonic() >= deadline:
                return None
        kind = message.get_type()
        if kind == "HEARTBEAT":
            self._on_heartbeat(message, now)
        elif kind == "EXTENDED_SYS_STATE" and self.from_autopilot(message):
            self.landed_state = int(message.landed_state)
        elif kind == "STATUSTEXT" and self.from_autopilot(message):
            self.last_statustext = str(message.text).rstrip("\x00")
        elif kind == "HOME_POSITION" and self.from_autopilot(message):
            self.home_ned = (float(message.x), float(message.y), float(message.z))
        elif kind == "PARAM_VALUE" and self.from_autopilot(message):
            name = message.param_id if isinstance(message.param_id, str) else message.param_id.decode(errors="replace")
            self.answers.file_param(name.rstrip("\x00"), float(message.param_value), now)
        elif kind == "COMMAND_ACK" and self.from_autopilot(message):
            self.answers.file_ack(message.command, message.result, now)
        elif kind == "TIMESYNC" and message.tc1 != 0 and self.from_autopilot(message):
            t_send = self._timesync_sent.pop(message.ts1, None)
            if t_send is not None:
                self.time.add_timesync(t_send, now, message.tc1 * 1e-9)
        elif hasattr(message, "time_boot_ms") and self.from_autopilot(message):
            self.time.add_arrival(now, message.time_boot_ms * 1e-3)
        return message, now

    def wait_heartbeat(self, timeout_s: float) -> AutopilotInfo:
        """Heartbeats out at 1 Hz while waiting for an autopilot's; ``NoHeartbeatError`` if none."""
        deadline = self.clock.now_s() + timeout_s
        next_heartbeat = self.clock.now_s()
        while self.autopilot is None:
            now = self.clock.now_s()
            if now >= deadline:
                raise NoHeartbeatError(f"no autopilot heartbeat on {self.url} within {timeout_s:.0f} s "
                                       "(is the autopilot running, and sending to this address?)")
            if now >= next_heartbeat:
                self.send_heartbeat()
                next_heartbeat = now + 1.0
            self.receive(0.05)
        return self.autopilot

    def close(self) -> None:
        self.connection.close()
        if self._warmer is not None:
            self._warmer.close()

    # -- internals -----------------------------------------------------------------------------------

    def _target(self) -> AutopilotInfo:
        if self.autopilot is None:
            raise LinkError("no autopilot yet: wait for its heartbeat first")
        return self.autopilot

    def from_autopilot(self, message) -> bool:
        """Whether ``message`` comes from the autopilot we talk to: an allowed (system, component)
        if an allowlist is set, else exactly the autopilot's own."""
        if self.autopilot is None:
            return False
        source = (message.get_srcSystem(), message.get_srcComponent())
        if self.allowed_ids:
            return source in self.allowed_ids
        return source == (self.autopilot.system_id, self.autopilot.component_id)

    def from_vehicle(self, message) -> bool:
        """Whether ``message`` comes from a component of the autopilot's vehicle (its gimbal, its
        camera): the autopilot's system id, any component, or an allowed pair."""
        if self.autopilot is None:
            return False
        if self.allowed_ids:
            return (message.get_srcSystem(), message.get_srcComponent()) in self.allowed_ids
        return message.get_srcSystem() == self.autopilot.system_id

    def _allowed(self, message) -> bool:
        """Before the autopilot is known, any sender may be heard (its heartbeat picks the
        autopilot, from the allowlist if there is one); after, only the autopilot, and the
        vehicle's gimbal for its attitude."""
        source = (message.get_srcSystem(), message.get_srcComponent())
        if self.autopilot is None:
            return not self.allowed_ids or source in self.allowed_ids
        if message.get_type() in VEHICLE_COMPONENT_MESSAGES:
            return self.from_vehicle(message)
        return self.from_autopilot(message)

    def _on_heartbeat(self, message, now: float) -> None:
        kind = autopilot_kind(message.autopilot)
        if kind is None:
            return  # a GCS, a camera, ourselves
        if self.autopilot is None:
            self.autopilot = AutopilotInfo(kind, message.get_srcSystem(), message.get_srcComponent(), message.type)
        elif not self.from_autopilot(message):
            return  # another vehicle on the same link: not ours
        self.mode = decode_mode(kind, message.base_mode, message.custom_mode)
        self.t_last_heartbeat_s = now

    def _rejection(self, message, now: float) -> str:
        """Why ``message`` is dropped (a ``rejected`` key), or "" if it is accepted; an
        accepted autopilot heartbeat from a new udpin address may pin that address."""
        if message.get_type() == "BAD_DATA":
            reason = str(getattr(message, "reason", ""))
            return "bad_signature_or_unsigned" if "signature" in reason.lower() else "malformed"
        if isinstance(message, mavlink.MAVLink_unknown):  # an id no dialect here knows: its CRC unchecked
            return "unknown_message"
        if not self._allowed(message):
            return "unexpected_sender"
        if self._pinning and self._sender != self.peer:
            why = self._why_pin(message, now)
            if not why:  # nothing counts before the autopilot's first heartbeat pins its address
                return "before_heartbeat" if self.peer is None else "unpinned_address"
            self._pin(now, why)
        return ""

    # -- udpin peer pinning --------------------------------------------------------------------------

    def _receive_datagram(self, n=None) -> bytes:
        """pymavlink's ``mavudp.recv`` for udpin, without making the sender a peer: it only
        notes the sender's address for ``receive``."""
        try:
            data, address = self.connection.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
        except OSError as error:
            if error.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return b""
            raise
        self._sender = address
        return data

    def _why_pin(self, message, now: float) -> str:
        """Why ``message``, from an address that is not the pinned one, pins that address: only
        the autopilot's heartbeat can, and only the first, a signed one, or one after the
        autopilot was silent for ``repin_silence_s``; "" for: it does not (it is dropped)."""
        if message.get_type() != "HEARTBEAT" or autopilot_kind(message.autopilot) is None:
            return ""
        if self.autopilot is not None and not self.from_autopilot(message):
            return ""
        if self.peer is None:
            return "first heartbeat"
        if self.signing and message.get_signed():
            return "signed heartbeat"
        silent = math.inf if self.t_last_heartbeat_s is None else now - self.t_last_heartbeat_s
        return f"silent for {silent:.1f} s" if silent >= self.repin_silence_s else ""

    def _pin(self, now: float, why: str) -> None:
        previous, self.peer = self.peer, self._sender
        # One assignment each, so a send on another thread sees the old peer or the new one.
        self.connection.clients_last_alive = {self.peer: time.time()}
        self.connection.clients = PeerSet({self.peer})
        self.peer_changes.append(PeerChange(now, previous, self.peer, why))
