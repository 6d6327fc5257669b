"""What the simulated vehicle streams, on the grid of its boot time: heartbeat, position,
attitude, odometry (PX4 only), landed state, home position (when requested), camera triggers
and status text, with the configured noise and local-frame offsets."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported: speak MAVLink 2 from the start

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from diffwam_exec.sim.vehicle.config import CameraFrame, MAX_BACKLOG_S
from diffwam_exec.sim.vehicle.dynamics import attitude_of
from diffwam_exec.sim.vehicle.personas import KIND_LAND


@dataclass
class _Stream:
    msg_id: int
    default_interval_s: Optional[float]
    send: Callable[[float], None]
    interval_s: Optional[float] = None
    next_due_s: float = math.inf


class TelemetrySending:
    """``SimulatedVehicle``'s sending half: it works on the vehicle's state (``conn``,
    ``config``, the dynamics, the streams), and is only used as that class's base."""

    def _make_streams(self) -> dict[int, _Stream]:
        cfg = self.config
        m = mavlink
        rates = [
            (m.MAVLINK_MSG_ID_HEARTBEAT, cfg.heartbeat_rate_hz, self._send_heartbeat),
            (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, cfg.local_position_rate_hz, self._send_local_position),
            (m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, cfg.attitude_quaternion_rate_hz, self._send_attitude_quaternion),
            (m.MAVLINK_MSG_ID_ATTITUDE, cfg.attitude_rate_hz, self._send_attitude),
            (m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, cfg.extended_sys_state_rate_hz, self._send_extended_sys_state),
            (m.MAVLINK_MSG_ID_CAMERA_TRIGGER, cfg.camera_rate_hz, self._send_camera_trigger),
        ]
        if self._persona.name == "px4":  # ArduCopter does not stream ODOMETRY
            rates.append((m.MAVLINK_MSG_ID_ODOMETRY, cfg.odometry_rate_hz, self._send_odometry))
        if cfg.home_down_m is not None:  # not streamed: sent when requested
            rates.append((m.MAVLINK_MSG_ID_HOME_POSITION, 0.0, self._send_home_position))
        streams = {}
        for msg_id, rate_hz, send in rates:
            interval = 1.0 / rate_hz if rate_hz > 0 else None
            streams[msg_id] = _Stream(msg_id, interval, send, interval)
        return streams

    def _first_due(self, interval_s: float, now: float) -> float:
        """The next time on the grid boot + k interval at or after ``now``."""
        k = math.ceil((now - self._boot_s) / interval_s - 1e-9)
        return self._boot_s + max(k, 0) * interval_s

    def _next_due_s(self) -> float:
        return min((s.next_due_s for s in self._streams.values()), default=math.inf)

    def _send_due(self, due: float, now: float) -> None:
        """Send the streams due at ``due``, stamped with the physics time (``due`` itself when the
        interval is a multiple of the physics step; CAMERA_TRIGGER always carries ``due``, the
        capture time). Sends more than MAX_BACKLOG_S behind ``now`` are skipped, not burst."""
        for stream in self._streams.values():
            if stream.interval_s is None or stream.next_due_s > due + 1e-9:
                continue
            is_camera = stream.msg_id == mavlink.MAVLINK_MSG_ID_CAMERA_TRIGGER
            stream.send(stream.next_due_s if is_camera else self._t)
            k = round((stream.next_due_s - self._boot_s) / stream.interval_s) + 1
            stream.next_due_s = self._boot_s + k * stream.interval_s
            if stream.next_due_s < now - MAX_BACKLOG_S:
                stream.next_due_s = self._first_due(stream.interval_s, now - MAX_BACKLOG_S)

    def _boot_ms(self, t: float) -> int:
        return max(0, int(round((t - self._boot_s) * 1000.0))) & 0xFFFFFFFF

    def _boot_us(self, t: float) -> int:
        return max(0, int(round((t - self._boot_s) * 1e6)))

    def _noisy(self, values: list, sigma: float) -> list:
        if sigma <= 0.0:
            return list(values)
        noise = self._rng.normal(0.0, sigma, 3)
        return [float(v + n) for v, n in zip(values, noise)]

    def _attitude(self):
        d = self._dyn
        return attitude_of(d.a, d.yaw, d.jerk, d.yaw_rate, self.config.tilt)

    def _landed_state(self) -> int:
        if self._dyn.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self._takeoff is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self._armed and self._persona.kind(self._mode) == KIND_LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _send_heartbeat(self, t: float) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if self._armed else mavlink.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, self._persona.autopilot, base,
                                     self._persona.custom_mode(self._mode), status)

    def _local_frame_offset(self, t: float) -> np.ndarray:
        """Reported local frame - true frame (m, NED): non-zero after the simulated EKF reset."""
        return np.asarray(self.config.position_reset_ned, dtype=float) if t >= self.config.position_reset_at_s \
            else np.zeros(3)

    def _send_local_position(self, t: float) -> None:
        p = self._noisy(self._dyn.p + self._local_frame_offset(t), self.config.position_noise_m)
        v = self._noisy(self._dyn.v, self.config.velocity_noise_m_s)
        self.conn.mav.local_position_ned_send(self._boot_ms(t), *p, *v)

    def _send_attitude_quaternion(self, t: float) -> None:
        q, rates = self._attitude()
        self.conn.mav.attitude_quaternion_send(self._boot_ms(t), *q, *rates)

    def _send_attitude(self, t: float) -> None:
        (w, x, y, z), rates = self._attitude()
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self.conn.mav.attitude_send(self._boot_ms(t), roll, pitch, yaw, *rates)

    def _send_odometry(self, t: float) -> None:
        """PX4's ODOMETRY: frame_id MAV_FRAME_LOCAL_NED, child_frame_id MAV_FRAME_BODY_FRD, so the
        position is NED but the velocity is in the body FRD frame (rotated by the attitude), as
        PX4 sends it; the covariances' diagonals carry the noise variances."""
        q, rates = self._attitude()
        p = self._noisy(self._dyn.p + self._local_frame_offset(t), self.config.position_noise_m)
        v_ned = np.array(self._noisy(self._dyn.v, self.config.velocity_noise_m_s))
        w, x, y, z = q
        rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                             [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                             [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        v_body = rotation.T @ v_ned
        pose_cov = [0.0] * 21
        vel_cov = [0.0] * 21
        for k, index in enumerate((0, 6, 11, 15, 18, 20)):
            pose_cov[index] = self.config.position_noise_m ** 2 if k < 3 else 1e-6
            vel_cov[index] = self.config.velocity_noise_m_s ** 2 if k < 3 else 1e-6
        self.conn.mav.odometry_send(self._boot_us(t), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                                    *p, list(q), *(float(c) for c in v_body), *rates, pose_cov, vel_cov, 0,
                                    mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def _send_extended_sys_state(self, t: float) -> None:
        self.conn.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, self._landed_state())

    def _send_home_position(self, t: float) -> None:
        north, east, _ = self.config.start_ned
        self.conn.mav.home_position_send(0, 0, 0, float(north), float(east), float(self.config.home_down_m),
                                         [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._boot_us(t))

    def _send_camera_trigger(self, t: float) -> None:
        """A frame captured at ``t`` (its due time on the capture grid)."""
        frame = CameraFrame(self._camera_seq, t, self._boot_us(t), tuple(self._dyn.p), self._dyn.yaw)
        self._frames.append(frame)
        self.conn.mav.camera_trigger_send(frame.time_usec, frame.seq)
        self._camera_seq += 1

    def _statustext(self, severity: int, text: str) -> None:
        self.conn.mav.statustext_send(severity, text.encode("ascii", "replace")[:50])
