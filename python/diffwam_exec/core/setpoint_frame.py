"""MAVLink setpoint frames made by the core: SET_POSITION_TARGET_LOCAL_NED for the control tick."""

from __future__ import annotations

import ctypes
from ctypes import c_size_t, c_ubyte

import numpy as np

from diffwam_exec.core._abi import (
    MAVLINK_SETPOINT_FRAME_MAX,
    SAMPLE_SIZE,
    dwm_mavlink_ids,
    dwm_mavlink_setpoint_frame,
    dwm_reference_setpoint_frame,
)
from diffwam_exec.core._arrays import address, as_f64, check_byte, raise_for
from diffwam_exec.core.reference import Reference
from diffwam_exec.errors import InvalidArgumentError


class SetpointFrameEncoder:
    """Unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED frames (#84: position, velocity,
    acceleration and yaw, type_mask 2048, MAV_FRAME_LOCAL_NED) from ``system_id`` /
    ``component_id``, made by the core into buffers allocated once: the control tick's encoder.

    ``sample`` (``SAMPLE_SIZE``,) holds the last sample encoded and is overwritten by the next
    call: copy what you keep. Values are rounded to float32 as pymavlink does; a value outside
    float32 range is ``InvalidArgumentError``, a NaN ``NonFiniteError``.
    """

    __slots__ = ("sample", "_ids", "_ids_ref", "_sample_address", "_frame", "_frame_address", "_length",
                 "_length_ref")

    def __init__(self, system_id: int, component_id: int) -> None:
        check_byte(system_id, "system_id")
        check_byte(component_id, "component_id")
        self._ids = dwm_mavlink_ids(0, system_id, component_id, 0, 0)
        self._ids_ref = ctypes.byref(self._ids)
        self.sample = np.zeros(SAMPLE_SIZE)
        self._sample_address = address(self.sample)
        self._frame = (c_ubyte * MAVLINK_SETPOINT_FRAME_MAX)()
        self._frame_address = ctypes.addressof(self._frame)
        self._length = c_size_t()
        self._length_ref = ctypes.byref(self._length)

    def reference_frame(self, reference: Reference, t_s: float, time_boot_ms: int, seq: int, target_system: int,
                        target_component: int) -> bytes:
        """The frame of ``reference`` sampled at ``t_s`` (inside its span), stamped
        ``time_boot_ms`` (autopilot boot time, 0 .. 2^32 - 1): one core call; the sample is left in
        ``sample``."""
        self._set_ids(time_boot_ms, seq, target_system, target_component)
        status = dwm_reference_setpoint_frame(reference._handle, t_s, time_boot_ms, self._ids_ref,
                                           self._sample_address, self._frame_address, MAVLINK_SETPOINT_FRAME_MAX,
                                           self._length_ref)
        if status:
            raise_for(status)
        return ctypes.string_at(self._frame_address, self._length.value)

    def sample_frame(self, sample, time_boot_ms: int, seq: int, target_system: int, target_component: int) -> bytes:
        """The frame of a sample (``SAMPLE_SIZE``,) laid out as ``Reference.evaluate`` returns it."""
        values = as_f64(sample, (SAMPLE_SIZE,), "sample")
        self._set_ids(time_boot_ms, seq, target_system, target_component)
        status = dwm_mavlink_setpoint_frame(address(values), time_boot_ms, self._ids_ref, self._frame_address,
                                         MAVLINK_SETPOINT_FRAME_MAX, self._length_ref)
        if status:
            raise_for(status)
        self.sample[:] = values
        return ctypes.string_at(self._frame_address, self._length.value)

    def _set_ids(self, time_boot_ms: int, seq: int, target_system: int, target_component: int) -> None:
        # ctypes would wrap a too-large int silently; one test for the common case, names on failure.
        if (seq | target_system | target_component) >> 8 or time_boot_ms >> 32 or time_boot_ms < 0:
            check_byte(seq, "seq")
            check_byte(target_system, "target_system")
            check_byte(target_component, "target_component")
            raise InvalidArgumentError(f"time_boot_ms = {time_boot_ms} outside 0 .. 2^32 - 1")
        ids = self._ids
        ids.seq = seq
        ids.target_system = target_system
        ids.target_component = target_component
