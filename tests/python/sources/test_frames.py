"""Frame sources ([camera] frames): the clock's frames, MAVLink capture stamps, a camera device's
timestamps, and the watchdog that makes a silent frame source loud; end to end, the executor
flies with clock frames on a vehicle that sends no CAMERA_TRIGGER (as ArduCopter does not), and
says so when the configured MAVLink frames never come."""

from __future__ import annotations

import os
from dataclasses import replace

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil

from diffwam_exec.config import CameraConfig, ConfigError, parse_config
from diffwam_exec.sources.frames import (CLOCK, DEVICE, DEVICE_READ, ClockFrames, DeviceFrames, FrameWatchdog,
                                 mavlink_capture_time)
from diffwam_exec.mavlink.exit_codes import EXIT_INCOMPLETE, EXIT_OK
from diffwam_exec.record.recorder import LAUNCH, LINK
from mavlink_harness import Flight, config

mavlink = mavutil.mavlink
_mav = mavlink.MAVLink(None)


def test_clock_frames_come_every_period_captured_now_and_a_stall_makes_no_burst():
    frames = ClockFrames(0.1)
    times = [0.0, 0.05, 0.1, 0.12, 0.2, 0.31, 0.35, 0.4]
    got = [f.t_capture_s for t in times for f in frames.poll(t)]
    assert got == [0.0, 0.1, 0.2, 0.31, 0.4]  # on the 0.1 s grid, a late poll stamped when polled
    assert all(f.source == CLOCK for f in frames.poll(0.5))
    assert [f.t_capture_s for f in frames.poll(3.0)] == [3.0]  # after a 2.5 s stall: one frame, not 25
    assert frames.poll(3.05) == [] and len(frames.poll(3.1)) == 1  # and the grid restarts there
    with pytest.raises(ValueError, match="frame period"):
        ClockFrames(0.0)


def test_mavlink_capture_times_are_boot_time_or_unix_time_and_failed_captures_are_none():
    boot = lambda t: t + 100.0  # noqa: E731 - the link's boot-time mapping
    unix = lambda t: t - 1.7e9  # noqa: E731
    trigger = _mav.camera_trigger_encode(12_345_678, 7)
    assert mavlink_capture_time(trigger, boot, unix) == pytest.approx(112.345678)
    utc_trigger = _mav.camera_trigger_encode(1_700_000_005_250_000, 8)
    assert mavlink_capture_time(utc_trigger, boot, unix) == pytest.approx(5.25)
    captured = _mav.camera_image_captured_encode(42_000, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 3, 1, b"")
    assert mavlink_capture_time(captured, boot, unix) == pytest.approx(142.0)
    failed = _mav.camera_image_captured_encode(42_000, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 4, 0, b"")
    assert mavlink_capture_time(failed, boot, unix) is None
    assert mavlink_capture_time(_mav.heartbeat_encode(0, 0, 0, 0, 0), boot, unix) is None


class FakeCapture:
    """``cv2.VideoCapture``'s read/get, with the timestamps a driver would give."""

    def __init__(self, stamps_ms):
        self.stamps_ms = list(stamps_ms)
        self.current = 0.0
        self.released = False

    def read(self):
        if not self.stamps_ms:
            return False, None
        self.current = self.stamps_ms.pop(0)
        return True, f"image at {self.current}"

    def get(self, prop):
        assert prop == 0  # CAP_PROP_POS_MSEC
        return self.current

    def release(self):
        self.released = True


def test_device_frames_use_the_driver_timestamp_and_fall_back_to_the_read_time():
    now = [1000.0]  # monotonic seconds at each read
    capture = FakeCapture([999_960.0, 0.0, 33.0])  # 40 ms old; none; a file position (not monotonic)
    device = DeviceFrames(capture, lambda t: t - 990.0, monotonic=lambda: now[0])
    first = device.read_one()
    assert first.source == DEVICE and first.t_capture_s == pytest.approx(9.96) and first.image == "image at 999960.0"
    now[0] = 1000.1
    assert device.read_one().source == DEVICE_READ and device.frames()[-1].t_capture_s == pytest.approx(10.1)
    assert device.read_one().source == DEVICE_READ
    assert device.read_one() is None and device.read_failures == 1
    assert [f.source for f in device.frames()] == [DEVICE_READ]  # the third, not taken yet
    assert device.frames() == []  # taken once
    device.stop()
    assert capture.released


def test_the_watchdog_warns_once_per_silence_and_only_while_a_mission_needs_frames():
    watchdog = FrameWatchdog(2.0)
    assert watchdog.check(0.0, active=False) is None
    assert watchdog.check(10.0, active=True) is None  # the silence counts from when frames are needed
    assert watchdog.check(12.5, active=True) == pytest.approx(2.5)
    assert watchdog.check(13.0, active=True) is None  # said once
    watchdog.frame(13.5)
    assert watchdog.check(15.0, active=True) is None
    assert watchdog.check(16.0, active=True) == pytest.approx(2.5) and watchdog.silences == 2


def test_camera_configuration_is_checked():
    camera = parse_config('[camera]\nframes = "mavlink"\nframe_s = 0.2\nmount = "stabilised"').camera
    assert (camera.frames, camera.frame_s, camera.mount) == ("mavlink", 0.2, "stabilised")
    assert parse_config("").camera == CameraConfig() and CameraConfig().frames == "clock"
    with pytest.raises(ConfigError, match="camera.frames must be one of"):
        parse_config('[camera]\nframes = "usb"')
    with pytest.raises(ConfigError, match="needs camera.device"):
        parse_config('[camera]\nframes = "device"')
    with pytest.raises(ConfigError, match="camera.frame_s must be > 0"):
        parse_config("[camera]\nframe_s = 0")


@pytest.mark.e2e
def test_clock_frames_fly_a_vehicle_that_sends_no_camera_trigger():
    flight = Flight("ardupilot", config(), vehicle_args=("--camera-rate", "0"))
    code = flight.run()
    launches = [m for _, m in flight.recorder.on(LAUNCH)]
    assert code == EXIT_OK, flight.output()
    assert launches and {m["frame_source"] for m in launches} == {CLOCK}
    assert "no camera frame" not in flight.output()


@pytest.mark.e2e
def test_configured_mavlink_frames_that_never_come_are_said_not_silence():
    cfg = config()
    cfg = replace(cfg, camera=replace(cfg.camera, frames="mavlink"), rates=replace(cfg.rates, progress_s=1.0))
    flight = Flight("px4", cfg, max_duration_s=8.0, vehicle_args=("--camera-rate", "0"))
    code = flight.run()
    out = flight.output()
    assert code == EXIT_INCOMPLETE
    assert "warning: no camera frame for" in out and "NO FRAMES for" in out
    assert [m for _, m in flight.recorder.on(LINK) if m["event"] == "no_frames"]
    assert not list(flight.recorder.on(LAUNCH))


@pytest.mark.e2e
def test_mavlink_frames_carry_their_source_into_the_record():
    cfg = config()
    flight = Flight("px4", replace(cfg, camera=replace(cfg.camera, frames="mavlink")))
    code = flight.run()
    assert code == EXIT_OK, flight.output()
    assert {m["frame_source"] for _, m in flight.recorder.on(LAUNCH)} == {"mavlink"}


def _write_video(path, frames: int = 30, size=(64, 48)) -> None:
    """An MJPEG .avi whose frame k is a flat grey of brightness 8 k mod 256 (decodes to within a few levels)."""
    cv2 = pytest.importorskip("cv2")
    import numpy as np

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, size)
    assert writer.isOpened()
    for k in range(frames):
        writer.write(np.full((size[1], size[0], 3), 8 * k % 256, dtype=np.uint8))
    writer.release()


def test_a_real_opencv_capture_is_read_in_order_decoded_and_stamped_by_its_read_time(tmp_path):
    """OpenCV's own decoder behind DeviceFrames (no camera exists on a test machine: a video file
    through the same VideoCapture): every frame arrives, in order, as an image; a file's
    timestamps are positions, not CLOCK_MONOTONIC, so each frame is stamped by its read time."""
    from diffwam_exec.errors import InvalidArgumentError
    from diffwam_exec.sources.frames import open_video_device

    path = tmp_path / "camera.avi"
    _write_video(path)
    reads = iter(range(1000))
    device = DeviceFrames(open_video_device(str(path)), lambda t: t, monotonic=lambda: 100.0 + 0.1 * next(reads))
    got = []
    while (frame := device.read_one()) is not None:
        got.append(frame)
    device.stop()
    assert len(got) == 30 and device.read_failures == 1
    assert {f.source for f in got} == {DEVICE_READ}
    assert [f.t_capture_s for f in got] == pytest.approx([100.0 + 0.1 * k for k in range(30)])
    assert all(f.image.shape == (48, 64, 3) for f in got)
    brightness = [float(f.image.mean()) for f in got]
    assert all(abs(b - 8 * k) < 3.0 for k, b in enumerate(brightness)), brightness
    with pytest.raises(InvalidArgumentError, match="cannot be opened"):
        open_video_device(str(tmp_path / "no-such-camera.avi"))


class PacedCapture:
    """A camera's pace for a video file: each read waits for the next frame period, as a camera's
    driver blocks until its next buffer; the decoding is OpenCV's."""

    def __init__(self, capture, fps: float) -> None:
        import time

        self.capture, self.period_s, self._clock = capture, 1.0 / fps, time.monotonic
        self._next = self._clock()

    def read(self):
        import time

        time.sleep(max(0.0, self._next - self._clock()))
        self._next += self.period_s
        return self.capture.read()

    def get(self, prop):
        return self.capture.get(prop)

    def release(self):
        self.capture.release()


@pytest.mark.e2e
def test_device_frames_fly_the_executor_and_a_camera_that_stops_is_said(tmp_path, monkeypatch):
    """The executor with [camera] frames = "device" on OpenCV (a 10 Hz file for a camera): its
    requests carry the device's frames, stamped by their read time; when the camera stops (the
    file ends), the silence is reported and no request is made without a frame."""
    import diffwam_exec.mavlink.executor as mavlink_executor
    from diffwam_exec.sources.frames import open_video_device

    path = tmp_path / "camera.avi"
    _write_video(path, frames=25)  # 2.5 s of a 10 Hz camera: 5 s of the harness clock at its 2x
    opened = []
    monkeypatch.setattr(mavlink_executor, "open_video_device",
                        lambda device: opened.append(device) or PacedCapture(open_video_device(device), 10.0))
    cfg = config()
    cfg = replace(cfg, camera=replace(cfg.camera, frames="device", device=str(path)),
                  rates=replace(cfg.rates, progress_s=1.0))
    flight = Flight("px4", cfg, max_duration_s=9.0, vehicle_args=("--camera-rate", "0"))
    flight.run()
    out = flight.output()
    launches = [(t, m) for t, m in flight.recorder.on(LAUNCH)]
    assert opened == [str(path)]
    assert launches and {m["frame_source"] for _, m in launches} == {DEVICE_READ}, out
    assert "NO FRAMES for" in out, out
    silence = [t for t, m in flight.recorder.on(LINK) if m["event"] == "no_frames"]
    assert silence and all(t < silence[0] for t, _ in launches)  # nothing launched on a stale frame
