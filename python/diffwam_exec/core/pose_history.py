"""The core's pose history ``W_T_B(t)``, interpolated between its samples."""

from __future__ import annotations

import ctypes
from ctypes import c_double, c_size_t, c_void_p

import numpy as np

from diffwam_exec.core._abi import (
    dwm_pose_history_at,
    dwm_pose_history_clear,
    dwm_pose_history_create,
    dwm_pose_history_destroy,
    dwm_pose_history_push,
    dwm_pose_history_size,
    dwm_pose_history_span,
)
from diffwam_exec.core._arrays import address, as_f64, as_pose_batch, float64_array, raise_for
from diffwam_exec.errors import CoreError, InvalidSizeError


class PoseHistory:
    """Timestamped world-frame body poses ``W_T_B(t)``; ``at(t)`` interpolates between the
    bracketing samples (slerp + linear).

    ``capacity``: samples kept, the oldest dropped when full (default 4096: 80 s at 50 Hz).
    ``tolerance_s``: how far a query may lie outside [oldest, newest] and still be answered, with
    the end sample (never an extrapolation); farther is an ``OutOfRangeError``.
    Not thread-safe: use one history from one thread at a time.
    """

    def __init__(self, capacity: int = 4096, tolerance_s: float = 0.02) -> None:
        self._handle = c_void_p()
        if not isinstance(capacity, (int, np.integer)) or capacity < 0:
            raise InvalidSizeError(f"pose history capacity must be a non-negative int, got {capacity!r}")
        status = dwm_pose_history_create(capacity, tolerance_s, ctypes.byref(self._handle))
        if status:
            raise_for(status)
        self.capacity = int(capacity)
        self.tolerance_s = float(tolerance_s)

    def __del__(self) -> None:
        self.close()

    def close(self) -> None:
        """Free the core's object now (also done when garbage-collected)."""
        handle = getattr(self, "_handle", None)
        if handle:
            dwm_pose_history_destroy(handle)
            self._handle = c_void_p()

    def __enter__(self) -> PoseHistory:
        return self

    def __exit__(self, *_exception) -> None:
        self.close()

    def _live_handle(self) -> c_void_p:
        if not self._handle:
            raise CoreError("pose history is closed")
        return self._handle

    def push(self, t_s: float, T_w_b) -> None:
        """Append one sample; ``t_s`` must be later than the newest sample."""
        pose = as_f64(T_w_b, (4, 4), "T_w_b")
        self.push_many(np.array([t_s], dtype=np.float64), pose[np.newaxis])

    def push_many(self, t_s, T_w_b) -> None:
        """Append n samples at once: ``t_s`` (n,) strictly increasing, ``T_w_b`` (n, 4, 4).
        All or nothing: on any error the history is unchanged."""
        times = float64_array(t_s, "t_s")
        if times.ndim != 1 or times.shape[0] == 0:
            raise InvalidSizeError(f"t_s: expected shape (n,) with n >= 1, got {times.shape}")
        poses = as_pose_batch(T_w_b, "T_w_b", times.shape[0])
        status = dwm_pose_history_push(self._live_handle(), address(times), address(poses), times.shape[0])
        if status:
            raise_for(status)

    def at(self, t_s: float) -> np.ndarray:
        """``W_T_B(t_s)`` as a (4, 4) array."""
        out = np.empty((4, 4))
        status = dwm_pose_history_at(self._live_handle(), t_s, address(out))
        if status:
            raise_for(status)
        return out

    def __len__(self) -> int:
        n = c_size_t()
        status = dwm_pose_history_size(self._live_handle(), ctypes.byref(n))
        if status:
            raise_for(status)
        return n.value

    def span(self) -> tuple[float, float]:
        """(oldest, newest) sample times in seconds; ``EmptyError`` when empty."""
        oldest, newest = c_double(), c_double()
        status = dwm_pose_history_span(self._live_handle(), ctypes.byref(oldest), ctypes.byref(newest))
        if status:
            raise_for(status)
        return oldest.value, newest.value

    def clear(self) -> None:
        status = dwm_pose_history_clear(self._live_handle())
        if status:
            raise_for(status)
