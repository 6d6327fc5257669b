"""References held by the core: piecewise polynomials in absolute time for north, east, down
and unwrapped yaw; and ``SAMPLE``, the layout of an evaluated sample."""

from __future__ import annotations

import ctypes
from typing import NamedTuple
from ctypes import c_double, c_size_t, c_void_p

import numpy as np

from diffwam_exec.core._abi import (
    COEFFICIENTS,
    REFERENCE_AXES,
    SAMPLE_SIZE,
    dwm_continuity_tolerance,
    dwm_reference_axis_derivatives,
    dwm_reference_axis_derivatives_many,
    dwm_reference_coefficients,
    dwm_reference_concatenate,
    dwm_reference_create,
    dwm_reference_create_cubic_spline,
    dwm_reference_destroy,
    dwm_reference_evaluate,
    dwm_reference_evaluate_many,
    dwm_reference_extrema,
    dwm_reference_retime,
    dwm_reference_segment_count,
    dwm_reference_shift,
    dwm_reference_slice,
    dwm_reference_span,
)
from diffwam_exec.core._arrays import address, as_f64, float64_array, raise_for
from diffwam_exec.errors import InvalidSizeError


class SampleLayout(NamedTuple):
    """Where each quantity sits in an evaluated sample (``SAMPLE_SIZE`` values, as
    ``Reference.evaluate`` returns it); the state s = (p, v, a) of Phi and of a motion state
    uses the same first nine."""

    p: slice = slice(0, 3)             # position (m, NED)
    v: slice = slice(3, 6)             # velocity (m/s)
    a: slice = slice(6, 9)             # acceleration (m/s^2)
    j: slice = slice(9, 12)            # jerk (m/s^3)
    state: slice = slice(0, 9)         # (p, v, a)
    p_horizontal: slice = slice(0, 2)  # north, east (m)
    v_horizontal: slice = slice(3, 5)  # north, east (m/s)
    yaw: int = 12                      # rad, wrapped to (-pi, pi]
    yaw_rate: int = 13                 # rad/s


SAMPLE = SampleLayout()
"""The sample layout: ``sample[SAMPLE.v]``, ``samples[:, SAMPLE.p]``."""


class Reference:
    """A reference trajectory held by the core: piecewise polynomials in absolute time (s,
    executor clock) for north, east, down (m, NED) and unwrapped yaw (rad), defined on
    [``start_s``, ``expiry_s``] only. Immutable; methods that change it return a new one.
    """

    __slots__ = ("_handle", "start_s", "expiry_s", "__weakref__")

    def __init__(self, *_args, **_kwargs) -> None:
        # A public constructor taking a handle let two References own one, which the second
        # destructor then freed again. Only _adopt takes a handle, one the core just made.
        raise TypeError("Reference is made by Reference.cubic_spline, Reference.from_polynomials or the "
                        "methods that return a new one, not constructed directly")

    @classmethod
    def _adopt(cls, handle: c_void_p) -> Reference:
        """Takes ownership of ``handle``, which the core has just created and nothing else holds."""
        self = object.__new__(cls)
        self._handle = handle  # owned from here: freed by __del__ even if the span query fails
        start, expiry = c_double(), c_double()
        status = dwm_reference_span(handle, ctypes.byref(start), ctypes.byref(expiry))
        if status:
            raise_for(status)
        self.start_s = start.value
        self.expiry_s = expiry.value
        return self

    @classmethod
    def _made_by(cls, create, *args) -> Reference:
        handle = c_void_p()
        status = create(*args, ctypes.byref(handle))
        if status:
            raise_for(status)
        return cls._adopt(handle)

    def __copy__(self) -> Reference:
        return self  # immutable: a copy may share it; a second owner of the handle may not exist

    def __deepcopy__(self, memo) -> Reference:
        return self

    def __reduce__(self):
        raise TypeError("a Reference holds a core handle and cannot be pickled; send reference.polynomials() "
                        "and rebuild it with Reference.from_polynomials")

    @classmethod
    def cubic_spline(cls, t_s, p_ned, yaw_rad) -> Reference:
        """C2 cubic spline with not-a-knot ends through ``t_s`` (n,) strictly increasing,
        ``p_ned`` (n, 3) metres and ``yaw_rad`` (n,) (unwrapped across +-pi by the core)."""
        times = float64_array(t_s, "t_s")
        if times.ndim != 1 or times.shape[0] < 2:
            raise InvalidSizeError(f"t_s: expected shape (n,) with n >= 2, got {times.shape}")
        n = times.shape[0]
        positions = as_f64(p_ned, (n, 3), "p_ned")
        yaw = as_f64(yaw_rad, (n,), "yaw_rad")
        return cls._made_by(dwm_reference_create_cubic_spline, address(times), address(positions), address(yaw), n)

    @classmethod
    def from_polynomials(cls, knots_s, coefficients) -> Reference:
        """``knots_s`` (m + 1,) strictly increasing; ``coefficients`` (m, 4, k) with k <= 8
        ascending powers of (t - knots_s[i]) for north, east, down, yaw."""
        knots = float64_array(knots_s, "knots_s")
        values = float64_array(coefficients, "coefficients")
        if knots.ndim != 1 or knots.shape[0] < 2:
            raise InvalidSizeError(f"knots_s: expected shape (m + 1,) with m >= 1, got {knots.shape}")
        m = knots.shape[0] - 1
        if values.ndim != 3 or values.shape[:2] != (m, REFERENCE_AXES) or not 1 <= values.shape[2] <= COEFFICIENTS:
            raise InvalidSizeError(
                f"coefficients: expected shape ({m}, {REFERENCE_AXES}, k <= {COEFFICIENTS}), got {values.shape}"
            )
        padded = np.zeros((m, REFERENCE_AXES, COEFFICIENTS))
        padded[:, :, : values.shape[2]] = values
        return cls._made_by(dwm_reference_create, address(knots), m, address(padded))

    def close(self) -> None:
        """Free the core's object now rather than when garbage-collected. A reference is shared
        freely (it is immutable), so close only one nothing else holds: any later call on it
        raises ``NullPointerError`` (the core refuses the emptied handle), never a crash."""
        handle = getattr(self, "_handle", None)
        if handle:
            self._handle = c_void_p()
            dwm_reference_destroy(handle)

    __del__ = close

    def __enter__(self) -> Reference:
        return self

    def __exit__(self, *_exception) -> None:
        self.close()

    @property
    def segment_count(self) -> int:
        n = c_size_t()
        status = dwm_reference_segment_count(self._handle, ctypes.byref(n))
        if status:
            raise_for(status)
        return n.value

    def polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """(knots_s (m + 1,), coefficients (m, 4, 8)) as ``from_polynomials`` takes them."""
        m = self.segment_count
        knots = np.empty(m + 1)
        coefficients = np.empty((m, REFERENCE_AXES, COEFFICIENTS))
        status = dwm_reference_coefficients(self._handle, address(knots), m + 1, address(coefficients), coefficients.size)
        if status:
            raise_for(status)
        return knots, coefficients

    def evaluate(self, t_s: float) -> np.ndarray:
        """One sample (14,) at ``t_s``: see ``SAMPLE_SIZE`` for the layout."""
        sample = np.empty(SAMPLE_SIZE)
        status = dwm_reference_evaluate(self._handle, t_s, address(sample))
        if status:
            raise_for(status)
        return sample

    def evaluate_many(self, t_s) -> np.ndarray:
        """Samples (n, 14) at the times ``t_s`` (n,); all checked before any is computed."""
        times = float64_array(t_s, "t_s")
        if times.ndim != 1:
            raise InvalidSizeError(f"t_s: expected shape (n,), got {times.shape}")
        samples = np.empty((times.shape[0], SAMPLE_SIZE))
        status = dwm_reference_evaluate_many(self._handle, address(times), times.shape[0], address(samples))
        if status:
            raise_for(status)
        return samples

    def shifted(self, dt_s: float) -> Reference:
        """The same motion ``dt_s`` seconds later."""
        return Reference._made_by(dwm_reference_shift, self._handle, dt_s)

    def sliced(self, from_s: float, to_s: float) -> Reference:
        """The part on [``from_s``, ``to_s``] as a reference of its own."""
        return Reference._made_by(dwm_reference_slice, self._handle, from_s, to_s)

    def axis_derivatives(self, t_s: float, axis: int) -> np.ndarray:
        """(4,): value (yaw unwrapped), first, second and third derivative of axis 0..3 at t_s."""
        out = np.empty(4)
        status = dwm_reference_axis_derivatives(self._handle, t_s, axis, address(out))
        if status:
            raise_for(status)
        return out

    def axis_derivatives_many(self, t_s, axis: int) -> np.ndarray:
        """(n, 4): ``axis_derivatives`` at each of the times ``t_s`` (n,)."""
        times = float64_array(t_s, "t_s")
        if times.ndim != 1:
            raise InvalidSizeError(f"t_s: expected shape (n,), got {times.shape}")
        out = np.empty((times.shape[0], 4))
        status = dwm_reference_axis_derivatives_many(self._handle, address(times), times.shape[0], axis, address(out))
        if status:
            raise_for(status)
        return out

    def extrema(self) -> tuple[np.ndarray, float, float]:
        """Exact extremes over the span: peaks (3, 4), the largest |v|, |a|, |j| (rows) of north,
        east, down and yaw (columns), found at each polynomial piece's ends and the real roots of
        the next derivative; and the smallest and largest NED down (m)."""
        peaks = np.empty(12)
        down = np.empty(2)
        status = dwm_reference_extrema(self._handle, address(peaks), address(down))
        if status:
            raise_for(status)
        return peaks.reshape(3, 4), float(down[0]), float(down[1])

    def retimed(self, speed_factor: float) -> Reference:
        """The same path ``speed_factor`` times faster (> 0), from the same start time."""
        return Reference._made_by(dwm_reference_retime, self._handle, speed_factor)

    @staticmethod
    def concatenate(first: Reference, second: Reference, position_m: float, velocity_m_s: float,
                    acceleration_m_s2: float, yaw_rad: float, yaw_rate_rad_s: float) -> Reference:
        """``first`` then ``second``; a jump at the join beyond the tolerances raises
        ``DiscontinuityError`` naming the derivative and its size."""
        tolerance = dwm_continuity_tolerance(position_m, velocity_m_s, acceleration_m_s2, yaw_rad, yaw_rate_rad_s)
        return Reference._made_by(dwm_reference_concatenate, first._handle, second._handle, ctypes.byref(tolerance))
