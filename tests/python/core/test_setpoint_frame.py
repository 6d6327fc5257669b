"""The core's setpoint frame (``SetpointFrameEncoder``) against pymavlink's own encoder, byte for
byte, and its refusals."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from diffwam_exec.core import SAMPLE_SIZE, Reference, SetpointFrameEncoder
from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NonFiniteError, OutOfRangeError


class _Sink:
    def write(self, data):
        pass


def pymavlink_frame(sample, time_boot_ms, seq, system_id, component_id, target_system, target_component) -> bytes:
    mav = mavlink.MAVLink(_Sink(), srcSystem=system_id, srcComponent=component_id)
    mav.seq = seq
    message = mav.set_position_target_local_ned_encode(
        time_boot_ms, target_system, target_component, mavlink.MAV_FRAME_LOCAL_NED, 2048, *map(float, sample[0:9]),
        float(sample[12]), 0.0)
    return message.pack(mav)


def random_samples(rng, n):
    """Samples at several scales, with values on float32 rounding ties and exact zeros."""
    for _ in range(n):
        sample = rng.normal(0.0, 10.0 ** rng.uniform(-6, 6), SAMPLE_SIZE)
        sample[rng.random(SAMPLE_SIZE) < 0.15] = 0.0
        tie = float(np.float32(sample[0])) + float(np.spacing(np.float32(sample[0]))) / 2  # halfway: to even
        sample[0] = tie if rng.random() < 0.3 else sample[0]
        yield sample


def test_frames_equal_pymavlink_byte_for_byte():
    rng = np.random.default_rng(0)
    for sample in random_samples(rng, 400):
        seq, system_id, component_id, target_system, target_component = (int(v) for v in rng.integers(0, 256, 5))
        time_boot_ms = int(rng.integers(0, 2**32))
        encoder = SetpointFrameEncoder(system_id, component_id)
        frame = encoder.sample_frame(sample, time_boot_ms, seq, target_system, target_component)
        assert frame == pymavlink_frame(sample, time_boot_ms, seq, system_id, component_id, target_system,
                                        target_component)
        np.testing.assert_array_equal(encoder.sample, sample)


def test_the_reference_frame_is_its_sample_framed():
    t = np.linspace(10.0, 15.0, 6)
    p = np.stack([2.0 * t, np.sin(t), -2.0 - 0.1 * t], axis=1)
    reference = Reference.cubic_spline(t, p, 0.4 * t)
    encoder = SetpointFrameEncoder(1, 191)
    for t_s in (10.0, 11.234, 15.0):
        frame = encoder.reference_frame(reference, t_s, 4242, 17, 1, 1)
        sample = reference.evaluate(t_s)
        np.testing.assert_array_equal(encoder.sample, sample)
        assert frame == pymavlink_frame(sample, 4242, 17, 1, 191, 1, 1)
    before = encoder.sample.copy()
    with pytest.raises(OutOfRangeError):
        encoder.reference_frame(reference, 15.5, 0, 0, 1, 1)
    np.testing.assert_array_equal(encoder.sample, before)  # a refusal leaves the last sample
    # As documented, ``sample`` is the encoder's own buffer: the next call overwrites it in place.
    held = encoder.sample
    encoder.reference_frame(reference, 12.5, 0, 0, 1, 1)
    assert held is encoder.sample
    np.testing.assert_array_equal(held, reference.evaluate(12.5))


@pytest.mark.parametrize("index, value, error", [
    (0, np.nan, NonFiniteError), (5, np.inf, NonFiniteError), (12, -np.inf, NonFiniteError),
    (1, 3.5e38, InvalidArgumentError), (8, -1e300, InvalidArgumentError)])
def test_values_that_cannot_be_sent_are_refused(index, value, error):
    sample = np.zeros(SAMPLE_SIZE)
    sample[index] = value
    with pytest.raises(error):
        SetpointFrameEncoder(1, 191).sample_frame(sample, 0, 0, 1, 1)


def test_jerk_and_yaw_rate_are_not_sent_so_not_checked():
    sample = np.zeros(SAMPLE_SIZE)
    sample[9:12] = np.inf
    sample[13] = np.nan
    assert len(SetpointFrameEncoder(1, 191).sample_frame(sample, 0, 0, 1, 1)) == 65


@pytest.mark.parametrize("arguments", [(0, 256, 1, 1), (0, -1, 1, 1), (0, 0, 2**32 + 1, 1), (0, 0, 1, -1),
                                       (2**32, 0, 1, 1), (-1, 0, 1, 1)])
def test_ids_and_times_out_of_range_are_refused_not_wrapped(arguments):
    time_boot_ms, seq, target_system, target_component = arguments
    with pytest.raises(InvalidArgumentError):
        SetpointFrameEncoder(1, 191).sample_frame(np.zeros(SAMPLE_SIZE), time_boot_ms, seq, target_system,
                                                  target_component)


def test_bad_encoder_ids_and_sample_shapes_are_refused():
    with pytest.raises(InvalidArgumentError, match="system_id"):
        SetpointFrameEncoder(300, 191)
    with pytest.raises(InvalidArgumentError, match="component_id"):
        SetpointFrameEncoder(1, -1)
    with pytest.raises(InvalidSizeError):
        SetpointFrameEncoder(1, 191).sample_frame(np.zeros(13), 0, 0, 1, 1)
