"""Camera frames for the executor: where each frame's capture time t_n comes from.

A request starts from a frame. Its capture time is the instant the executor lifts the proposal
at (paper eq:world_transform), so it must be the moment the image was exposed, on the executor
clock. ``[camera] frames`` picks the source:

* ``clock`` (``ClockFrames``): a frame every ``frame_s`` with capture time = now. The default for
  the scripted and recorded sources, which ignore the image: it needs nothing from the
  autopilot (ArduCopter never sends CAMERA_TRIGGER).
* ``mavlink`` (``mavlink_capture_time``): CAMERA_TRIGGER or CAMERA_IMAGE_CAPTURED from the
  autopilot or a MAVLink camera, its boot-time stamp mapped through the link's time mapping.
* ``device`` (``DeviceFrames``): a V4L2 / OpenCV camera on the companion computer, read on a
  thread of its own; the capture time is the driver's buffer timestamp (CLOCK_MONOTONIC for
  V4L2) mapped to the executor clock, or the read time where the driver gives none.

Every frame carries its ``source`` ("clock", "mavlink", "device", or "device-read" where the
driver had no timestamp), and the flight record keeps it with the request. ``FrameWatchdog``
makes a silence of the frame source loud instead of an executor that quietly stops asking.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from diffwam_exec.errors import InvalidArgumentError

CLOCK = "clock"
MAVLINK = "mavlink"
DEVICE = "device"
FRAME_SOURCES = (CLOCK, MAVLINK, DEVICE)

DEVICE_READ = "device-read"
"""The source of a device frame stamped when it was read (the driver gave no timestamp)."""

UNIX_EPOCH_THRESHOLD_US = 1e15
"""CAMERA_TRIGGER.time_usec above this (year 2001 in µs since 1970) is UNIX time, not boot time."""


@dataclass(frozen=True)
class CapturedFrame:
    """One frame: ``t_capture_s`` on the executor clock, the ``source`` that stamped it and the
    ``image`` (pixels from a device, None where the source has none)."""

    t_capture_s: float
    source: str
    image: object = None


class ClockFrames:
    """A frame every ``period_s`` of the executor clock, captured "now" (``poll``)."""

    def __init__(self, period_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise InvalidArgumentError(f"frame period must be finite and > 0, got {period_s!r}")
        self.period_s = float(period_s)
        self._t_next_s: float | None = None

    def poll(self, now_s: float) -> list[CapturedFrame]:
        """The frame due at ``now_s``, if one is (at most one: a late poll does not make a burst)."""
        if self._t_next_s is not None and now_s < self._t_next_s:
            return []
        # Keep the phase while on time; after a stall, restart from now.
        self._t_next_s = now_s + self.period_s if self._t_next_s is None or now_s - self._t_next_s > self.period_s \
            else self._t_next_s + self.period_s
        return [CapturedFrame(now_s, CLOCK)]


def mavlink_capture_time(message, to_executor_s: Callable[[float], float],
                         unix_to_executor_s: Callable[[float], float]) -> float | None:
    """The capture time (executor clock, s) of a CAMERA_TRIGGER or CAMERA_IMAGE_CAPTURED
    message, None for another message or a capture that failed. CAMERA_TRIGGER's ``time_usec``
    is boot time (PX4, the built-in vehicle) or UNIX time (MAVLink allows both; told apart by
    size); CAMERA_IMAGE_CAPTURED's ``time_boot_ms`` is boot time."""
    kind = message.get_type()
    if kind == "CAMERA_TRIGGER":
        t_us = float(message.time_usec)
        if t_us > UNIX_EPOCH_THRESHOLD_US:
            return unix_to_executor_s(t_us * 1e-6)
        return to_executor_s(t_us * 1e-6)
    if kind == "CAMERA_IMAGE_CAPTURED":
        if getattr(message, "capture_result", 1) != 1:
            return None
        return to_executor_s(message.time_boot_ms * 1e-3)
    return None


class FrameWatchdog:
    """How long since the last frame; ``check`` says (once per silence) when that exceeded
    ``silence_s`` while a mission is active."""

    def __init__(self, silence_s: float = 2.0) -> None:
        self.silence_s = float(silence_s)
        self.t_last_frame_s: float | None = None
        self._t_watch_start_s: float | None = None
        self._warned = False
        self.silences = 0

    def frame(self, t_s: float) -> None:
        self.t_last_frame_s = t_s
        self._warned = False

    def silent_for(self, now_s: float) -> float:
        """Seconds without a frame (since the watch began, if no frame ever came)."""
        if self._t_watch_start_s is None:
            self._t_watch_start_s = now_s
        since = self._t_watch_start_s if self.t_last_frame_s is None else max(self.t_last_frame_s,
                                                                            self._t_watch_start_s)
        return max(0.0, now_s - since)

    def check(self, now_s: float, active: bool) -> float | None:
        """The silence (s) the first time it exceeds ``silence_s`` while ``active``, else None."""
        if not active:
            self._t_watch_start_s = None  # the silence counts from when a mission needs frames
            return None
        silent = self.silent_for(now_s)
        if silent > self.silence_s and not self._warned:
            self._warned = True
            self.silences += 1
            return silent
        return None


def open_video_device(device: str):
    """An OpenCV capture of ``device`` (a path such as /dev/video0, or an index) with the V4L2
    backend where there is one; needs ``opencv-python-headless`` (``pip install
    "diffwam-exec[camera]"``)."""
    try:
        import cv2
    except ImportError:
        raise InvalidArgumentError("[camera] frames = \"device\" needs OpenCV: pip install "
                                   "\"diffwam-exec[camera]\" (opencv-python-headless)") from None
    target = int(device) if device.isdigit() else device
    capture = cv2.VideoCapture(target, getattr(cv2, "CAP_V4L2", 0)) if isinstance(target, int) or \
        target.startswith("/dev/") else cv2.VideoCapture(target)
    if not capture.isOpened():
        raise InvalidArgumentError(f"[camera] device {device!r} cannot be opened")
    return capture


CAP_PROP_POS_MSEC = 0  # cv2.CAP_PROP_POS_MSEC: the V4L2 backend reports the buffer timestamp there


class DeviceFrames:
    """Frames from a camera on the companion computer, read by a thread of their own.

    ``capture`` is an OpenCV ``VideoCapture`` (or anything with ``read() -> (ok, image)`` and
    ``get(CAP_PROP_POS_MSEC)``). The V4L2 backend reports the buffer's CLOCK_MONOTONIC timestamp
    (ms) there; ``monotonic_to_executor_s`` maps it to the executor clock. A timestamp that is
    missing or not within ``max_age_s`` before the read (a file's position, a driver's other
    clock) is replaced by the read time, and the frame says so (source ``device-read``).
    ``frames()`` hands the frames read so far to the executor, oldest first."""

    def __init__(self, capture, monotonic_to_executor_s: Callable[[float], float], max_age_s: float = 0.5,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.capture = capture
        self._to_executor_s = monotonic_to_executor_s
        self._monotonic = monotonic
        self.max_age_s = float(max_age_s)
        self._ready: deque[CapturedFrame] = deque(maxlen=8)  # the executor wants the newest, not a backlog
        self.read_failures = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def read_one(self) -> CapturedFrame | None:
        """Read and stamp one frame (what the thread does in a loop)."""
        ok, image = self.capture.read()
        t_read = self._monotonic()
        if not ok:
            self.read_failures += 1
            return None
        stamp_ms = float(self.capture.get(CAP_PROP_POS_MSEC) or 0.0)
        t_stamp = stamp_ms * 1e-3
        if math.isfinite(t_stamp) and 0.0 < t_stamp and t_read - self.max_age_s <= t_stamp <= t_read:
            frame = CapturedFrame(self._to_executor_s(t_stamp), DEVICE, image)
        else:
            frame = CapturedFrame(self._to_executor_s(t_read), DEVICE_READ, image)
        self._ready.append(frame)
        return frame

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="camera-device", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            if self.read_one() is None:
                self._stop.wait(0.05)  # a camera that fails keeps failing fast: do not spin

    def frames(self) -> list[CapturedFrame]:
        taken = []
        while self._ready:
            taken.append(self._ready.popleft())
        return taken

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        release = getattr(self.capture, "release", None)
        if release is not None:
            release()
