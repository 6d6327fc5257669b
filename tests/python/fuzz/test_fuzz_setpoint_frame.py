"""Fuzz targets of the C ABI: the MAVLink setpoint frame (the contract: fuzz_contract.py)."""

from __future__ import annotations

import math
import os
from ctypes import c_size_t

import numpy as np
from hypothesis import strategies as st

from c_header import STATUS_NAMES
from fuzz_contract import FUZZ_WARNINGS, OK, _frame_buffer, addr, call, fuzz, fuzzes, Handles, MavlinkIds, out, present
from fuzz_strategies import _reference_and_time, any_double, given_, mavlink_id_values, null_or

pytestmark = FUZZ_WARNINGS


FLOAT32_MAX = float(np.finfo(np.float32).max)
SENT_FIELDS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12]  # p, v, a, yaw of a sample; jerk and yaw rate are not sent
frame_capacities = st.sampled_from([65, 65, 65, 66, 2**64 - 1, 0, 1, 64])


def _parsed(frame: bytes):
    """pymavlink's reading of a frame (checksum included): the independent decoder."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    messages = mavlink.MAVLink(None).parse_buffer(frame)
    assert messages and len(messages) == 1, frame.hex()
    return messages[0]


@fuzzes("dwm_mavlink_setpoint_frame", "dwm_reference_setpoint_frame")
@fuzz
@given_(data=st.data(), capacity=frame_capacities, ids=mavlink_id_values(),
        time_boot_ms=st.integers(0, 2**32 - 1))
def test_fuzz_setpoint_frame(data, capacity, ids, time_boot_ms):
    kind = data.draw(st.sampled_from(["valid", "valid", "any"]))
    sample_values = [data.draw(st.floats(-1e4, 1e4) if kind == "valid" else any_double) for _ in range(14)]
    sample = null_or(data.draw, np.array(sample_values))
    mavlink_ids = null_or(data.draw, MavlinkIds(*ids))
    frame = null_or(data.draw, _frame_buffer(capacity))
    length = null_or(data.draw, c_size_t(12345))
    status = call("dwm_mavlink_setpoint_frame", addr(sample), time_boot_ms, addr(mavlink_ids), addr(frame), capacity,
                  addr(length), outputs=present(frame, length))
    valid = (all(x is not None for x in (sample, mavlink_ids, frame, length)) and capacity >= 65 and all(0 <= i <= 255 for i in ids)
             and all(math.isfinite(sample[i]) and abs(sample[i]) <= FLOAT32_MAX for i in SENT_FIELDS))
    assert (status == OK) == valid, STATUS_NAMES[status]
    if status == OK:
        message = _parsed(bytes(frame)[:length.value])
        assert (message.get_seq(), message.get_srcSystem(), message.get_srcComponent()) == tuple(ids[:3])
        assert (message.target_system, message.target_component) == tuple(ids[3:])
        assert (message.time_boot_ms, message.type_mask, message.coordinate_frame) == (time_boot_ms, 2048, 1)
        sent = [message.x, message.y, message.z, message.vx, message.vy, message.vz, message.afx, message.afy,
                message.afz, message.yaw]
        np.testing.assert_array_equal(np.float32(sent), np.float32(sample[SENT_FIELDS]))
        assert message.yaw_rate == 0.0
    with Handles() as handles:
        reference, start, expiry, target, t = _reference_and_time(data, handles)
        reference_sample = null_or(data.draw, out(14))
        frame_2 = null_or(data.draw, _frame_buffer(capacity))
        length_2 = null_or(data.draw, c_size_t(12345))
        status = call("dwm_reference_setpoint_frame", target, t, time_boot_ms, addr(mavlink_ids),
                      addr(reference_sample), addr(frame_2), capacity, addr(length_2),
                      outputs=present(reference_sample, frame_2, length_2))
        if status != OK:
            return
        assert start <= t <= expiry
        expected = out(14)
        assert call("dwm_reference_evaluate", reference, t, addr(expected), outputs=[expected]) == OK
        np.testing.assert_array_equal(reference_sample, expected)
        expected_frame, expected_length = _frame_buffer(capacity), c_size_t()
        assert call("dwm_mavlink_setpoint_frame", addr(expected), time_boot_ms, addr(mavlink_ids),
                    addr(expected_frame), capacity, addr(expected_length),
                    outputs=[expected_frame, expected_length]) == OK
        assert bytes(frame_2)[:length_2.value] == bytes(expected_frame)[:expected_length.value]
