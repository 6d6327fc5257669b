"""What the simulated vehicle is sent, and its answers: the link's input (TCP end of stream
included), COMMAND_LONG and COMMAND_INT with their acknowledgements (IN_PROGRESS first where
the autopilot does that), SET_MODE, arming, take-off, message intervals, TIMESYNC, and the
setpoints it reads from SET_POSITION_TARGET_LOCAL_NED."""

from __future__ import annotations

import math
import os
import select
import socket
import time
from typing import Optional

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported: speak MAVLink 2 from the start

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from diffwam_exec.sim.vehicle.config import (CommandRecord, FORCE_ARM_DISARM_MAGIC, IN_PROGRESS_COMMANDS,
    MASK_ACCELERATION, MASK_AX, MASK_AY, MASK_AZ, MASK_FORCE_SET, MASK_VX, MASK_VY, MASK_VZ, MASK_X,
    MASK_Y, MASK_YAW, MASK_YAW_RATE, MASK_Z, Setpoint)
from diffwam_exec.sim.vehicle.personas import KIND_LAND


class LinkReceiving:
    """``SimulatedVehicle``'s receiving half: it works on the vehicle's state (``conn``,
    ``config``, the dynamics, mode and setpoint), and is only used as that class's base."""

    def _wait_for_input(self, timeout_s: float) -> None:
        fd = getattr(self.conn, "fd", None)
        if fd is None or self._link_eof:
            time.sleep(timeout_s)
            return
        try:
            readable, _, _ = select.select([fd], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)
            return
        if readable:
            self._check_tcp_eof()

    def _check_tcp_eof(self) -> None:
        """pymavlink's TCP links do not notice a peer that closed: a readable socket with no bytes.
        A TCP server goes back to listening; a TCP client stops reading."""
        port = getattr(self.conn, "port", None)
        if not isinstance(port, socket.socket) or port.type != socket.SOCK_STREAM:
            return
        if isinstance(self.conn, mavutil.mavtcpin) and port.fileno() != self.conn.fd:
            return  # not accepted yet: the listening socket is readable
        try:
            data = port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if data:
            return
        if isinstance(self.conn, mavutil.mavtcpin):
            port.close()
            self.conn.port = None
            self.conn.fd = self.conn.listen.fileno()
        else:
            self._link_eof = True

    def _receive(self, now: float) -> None:
        for _ in range(1000):
            try:
                msg = self.conn.recv_msg()
            except OSError:
                return
            if msg is None:
                return
            self._handle(msg, now)

    def _handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._handle_setpoint(msg, now)
        elif kind == "COMMAND_LONG":
            if self._addressed_to_me(msg.target_system, msg.target_component):
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
                self._answer(msg, msg.command, params, now)
        elif kind == "COMMAND_INT":
            if self._addressed_to_me(msg.target_system, msg.target_component):
                params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
                self._answer(msg, msg.command, params, now)
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.config.system_id):
                self._handle_set_mode(msg, now)
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET"):
            self._handle_parameter(msg)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.conn.mav.timesync_send(int(round((now - self._boot_s) * 1e9)), msg.ts1)

    def _addressed_to_me(self, system: int, component: int) -> bool:
        return system in (0, self.config.system_id) and component in (0, self.config.component_id)

    def _answer(self, msg, command: int, params: tuple, now: float) -> None:
        result = self._command(command, params, now)
        self._commands.append(CommandRecord(now, command, tuple(params), result))
        self._acknowledge(command, result, msg.get_srcSystem(), msg.get_srcComponent(), now)

    def _acknowledge(self, command: int, result: int, system: int, component: int, now: float) -> None:
        """COMMAND_ACK now, or (``ack_in_progress_s``, for arming, mode switches and take-off)
        IN_PROGRESS now and the result when it is due (``_send_due_acks``)."""
        if self.config.ack_in_progress_s > 0.0 and command in IN_PROGRESS_COMMANDS:
            self.conn.mav.command_ack_send(command, mavlink.MAV_RESULT_IN_PROGRESS, 0, 0, system, component)
            self._due_acks.append((now + self.config.ack_in_progress_s, command, result, system, component))
        else:
            self.conn.mav.command_ack_send(command, result, 0, 0, system, component)

    def _send_due_acks(self, t: float) -> None:
        while self._due_acks and self._due_acks[0][0] <= t:
            _, command, result, system, component = self._due_acks.pop(0)
            self.conn.mav.command_ack_send(command, result, 0, 0, system, component)

    def _handle_set_mode(self, msg, now: float) -> None:
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self._persona.no_custom_mode
        else:
            result = self._mode_change_result(self._persona.mode_from_custom(msg.custom_mode), now)
        command = mavlink.MAVLINK_MSG_ID_SET_MODE if self._persona.name == "ardupilot" else mavlink.MAV_CMD_DO_SET_MODE
        self._commands.append(CommandRecord(now, command, (float(msg.base_mode), float(msg.custom_mode)), result))
        self._acknowledge(command, result, msg.get_srcSystem(), msg.get_srcComponent(), now)

    def _command(self, command: int, p: tuple, now: float) -> int:
        """The MAV_RESULT of one command (params p[0..6] = param1..param7)."""
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(p[0], p[1], now)
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            stream = self._streams.get(int(p[0])) if math.isfinite(p[0]) else None
            if stream is None:
                return mavlink.MAV_RESULT_DENIED
            stream.send(self._t)
            return mavlink.MAV_RESULT_ACCEPTED
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return self._persona.no_custom_mode
            return self._mode_change_result(self._persona.mode_from_command(p[1], p[2]), now)
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0], p[1], now)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF and self._persona.name == "ardupilot":
            return self._takeoff_command(p[6], now)
        if command == mavlink.MAV_CMD_NAV_LAND:
            self._set_mode("AUTO.LAND" if self._persona.name == "px4" else "LAND", now)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, arm: float, magic: float, now: float) -> int:
        forced = math.isfinite(magic) and int(magic) == FORCE_ARM_DISARM_MAGIC
        if arm == 1.0:
            if self._armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not forced:
                kind = self._persona.kind(self._mode)
                if kind == KIND_LAND or not self._dyn.on_ground or self._ekf_settling(now):
                    return self._persona.refused
                if self._mode == "OFFBOARD" and now - self._last_setpoint_rx > self.parameter("COM_OF_LOSS_T"):
                    return self._persona.refused
            self._armed = True
            self._preflight_timer_s = now if self._dyn.on_ground else None
            self._disarm_timer_s = None
            if not self._dyn.on_ground and self._persona.kind(self._mode) != KIND_LAND:
                self._start_hold()  # forced arming in the air: catch the fall
            return mavlink.MAV_RESULT_ACCEPTED
        if arm == 0.0:
            if not self._armed:
                return mavlink.MAV_RESULT_ACCEPTED
            if not self._dyn.on_ground and not forced:
                return self._persona.refused
            self._disarm(now)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_DENIED

    def _takeoff_command(self, altitude_m: float, now: float) -> int:
        """ArduCopter MAV_CMD_NAV_TAKEOFF: param7 metres above home, armed in GUIDED, on the ground."""
        if not (self._mode == "GUIDED" and self._armed and self._dyn.on_ground and math.isfinite(altitude_m)
                and altitude_m > 0.0):
            return mavlink.MAV_RESULT_FAILED
        d = self._dyn
        self._takeoff = (now, d.p[2], -float(altitude_m), d.yaw)
        self._takeoff_xy = (d.p[0], d.p[1])
        self._guided_flying = True  # ArduCopter's auto_armed: from now on GUIDED targets are flown
        self._active = None
        self._pending.clear()
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_message_interval(self, msg_id: float, interval_us: float, now: float) -> int:
        stream = self._streams.get(int(msg_id)) if math.isfinite(msg_id) else None
        if stream is None or not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_DENIED
        if interval_us < 0:
            stream.interval_s = None
            stream.next_due_s = math.inf
            return mavlink.MAV_RESULT_ACCEPTED
        interval_s = stream.default_interval_s if interval_us == 0 else interval_us * 1e-6
        stream.interval_s = interval_s
        stream.next_due_s = math.inf if interval_s is None else self._first_due(interval_s, now)
        return mavlink.MAV_RESULT_ACCEPTED

    def _handle_setpoint(self, msg, now: float) -> None:
        self._counts["received"] += 1
        setpoint, reason = self._read_setpoint(msg)
        if setpoint is None:
            self._rejected[reason] = self._rejected.get(reason, 0) + 1
            if reason == "mask" and self._persona.name == "ardupilot":  # ArduCopter: "input is not valid so stop"
                self._active = None
                self._pending.clear()
                if not self._dyn.on_ground:
                    self._start_hold()
            return
        if self._setpoint_system is None:
            self._setpoint_system = setpoint.source[0]
        self._counts["accepted"] += 1
        self._setpoint_log.append((now, setpoint))
        if now - self._last_setpoint_rx >= 1.0 / self.config.offboard_min_rate_hz:
            self._stream_start = now
        self._last_setpoint_rx = now
        self._pending.append((now + self.config.latency_s, setpoint))

    def _read_setpoint(self, msg) -> tuple[Optional[Setpoint], str]:
        """The persona's reading of a SET_POSITION_TARGET_LOCAL_NED, or (None, why it is ignored)."""
        if not self._addressed_to_me(msg.target_system, msg.target_component):
            return None, "target"
        if self._persona.name == "ardupilot" and self._mode != "GUIDED":
            return None, "mode"
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._setpoint_system is not None and source[0] != self._setpoint_system:
            return None, "system"
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return None, "frame"
        mask = msg.type_mask
        ardupilot = self._persona.name == "ardupilot"
        if mask & MASK_FORCE_SET:  # force setpoints: neither autopilot flies them
            if (not (mask & MASK_ACCELERATION)) if ardupilot else (mask & MASK_ACCELERATION) != MASK_ACCELERATION:
                return None, "mask"
        groups = ((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz))
        bits = ((MASK_X, MASK_Y, MASK_Z), (MASK_VX, MASK_VY, MASK_VZ), (MASK_AX, MASK_AY, MASK_AZ))
        read = []
        for values, group_bits in zip(groups, bits):
            if ardupilot and any(mask & b for b in group_bits):
                read.append((None, None, None))  # ArduCopter: one ignored axis drops the group
            else:
                read.append(tuple(None if mask & b else float(v) for v, b in zip(values, group_bits)))
        position, velocity, acceleration = read
        if position[0] is not None or position[1] is not None or position[2] is not None:
            offset = self._local_frame_offset(self._t)  # a setpoint is in the vehicle's own local frame
            position = tuple(None if x is None else x - d for x, d in zip(position, offset))
        yaw = None if mask & MASK_YAW else float(msg.yaw)
        yaw_rate = None if mask & MASK_YAW_RATE else float(msg.yaw_rate)
        present = [v for v in (*position, *velocity, *acceleration, yaw, yaw_rate) if v is not None]
        if not all(math.isfinite(v) for v in present):
            return None, "nonfinite"
        if ardupilot:
            has_p, has_v, has_a = (g[0] is not None for g in read)
            # ArduCopter's four cases: p+v(+a), v(+a), a, p; anything else (p+a, nothing) is invalid.
            if not ((has_p and has_v) or (not has_p and has_v) or (not has_p and not has_v and has_a)
                    or (has_p and not has_v and not has_a)):
                return None, "mask"
        elif all(v is None for v in (*position, *velocity, *acceleration)):
            return None, "mask"
        return Setpoint(position, velocity, acceleration, yaw, yaw_rate, mask, msg.time_boot_ms, source), ""
