"""Typed exceptions: one class per status of ``include/diffwam/c_api.h``.

The same classes are raised for input the Python wrapper rejects before calling the core (wrong
shape, say), so a caller handles one kind of error whichever side found it.
"""

from __future__ import annotations


class CoreError(Exception):
    """A failed call into the core. ``status`` is the C status value, ``message`` the core's text."""

    status: int = 0
    status_name: str = "DWM_E_UNKNOWN"

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        if status is not None:
            self.status = status


class NullPointerError(CoreError):
    status, status_name = -1, "DWM_E_NULL_POINTER"


class InvalidSizeError(CoreError, ValueError):
    status, status_name = -2, "DWM_E_INVALID_SIZE"


class NonFiniteError(CoreError, ValueError):
    status, status_name = -3, "DWM_E_NON_FINITE"


class NotRotationError(CoreError, ValueError):
    status, status_name = -4, "DWM_E_NOT_ROTATION"


class NotIncreasingError(CoreError, ValueError):
    status, status_name = -5, "DWM_E_NOT_INCREASING"


class OutOfRangeError(CoreError, ValueError):
    status, status_name = -6, "DWM_E_OUT_OF_RANGE"


class InvalidArgumentError(CoreError, ValueError):
    status, status_name = -7, "DWM_E_INVALID_ARGUMENT"


class EmptyError(CoreError, LookupError):
    status, status_name = -8, "DWM_E_EMPTY"


class DiscontinuityError(CoreError, ValueError):
    status, status_name = -9, "DWM_E_DISCONTINUOUS"


class InfeasibleError(CoreError, ValueError):
    """A QP (a transition) whose constraints cannot all hold; ``info`` holds the residuals."""

    status, status_name = -10, "DWM_E_INFEASIBLE"


class NotConvergedError(CoreError, RuntimeError):
    status, status_name = -11, "DWM_E_NOT_CONVERGED"


class NotConvexError(CoreError, ValueError):
    status, status_name = -12, "DWM_E_NOT_CONVEX"


class ResultOverflowError(CoreError, ArithmeticError):
    """Finite inputs whose result does not fit a float64 (magnitudes near 1e308 or 1e-308)."""

    status, status_name = -13, "DWM_E_OVERFLOW"


class InternalError(CoreError, RuntimeError):
    status, status_name = -100, "DWM_E_INTERNAL"


ERROR_BY_STATUS: dict[int, type[CoreError]] = {
    cls.status: cls
    for cls in (
        NullPointerError,
        InvalidSizeError,
        NonFiniteError,
        NotRotationError,
        NotIncreasingError,
        OutOfRangeError,
        InvalidArgumentError,
        EmptyError,
        DiscontinuityError,
        InfeasibleError,
        NotConvergedError,
        NotConvexError,
        ResultOverflowError,
        InternalError,
    )
}


class CoreLibraryNotFoundError(ImportError):
    """The shared library ``diffwam_core`` could not be found or loaded."""
