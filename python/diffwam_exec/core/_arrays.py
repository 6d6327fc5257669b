"""Arrays and statuses at the boundary: C-contiguous float64 conversion with shape checks, the
data pointer read from the array object (verified at import), and a status turned into the typed
exception of ``errors.py`` with the core's message."""

from __future__ import annotations

import ctypes
from ctypes import c_char, c_void_p

import numpy as np

from diffwam_exec.core._abi import dwm_last_error
from diffwam_exec.errors import ERROR_BY_STATUS, CoreError, InvalidArgumentError, InvalidSizeError

FLOAT64 = np.dtype(np.float64)
POSE = (4, 4)
STATE = (9,)
COVARIANCE = (9, 9)
_ndarray = np.ndarray
_ascontiguous = np.ascontiguousarray


def float64_array(value, name: str) -> np.ndarray:
    """``value`` as a C-contiguous float64 array: no copy when it already is one; integer and
    float inputs are converted; anything else (complex, bool, object, text) is an error rather
    than a silent cast."""
    if type(value) is _ndarray and value.dtype is FLOAT64:
        return value if value.flags.c_contiguous else _ascontiguous(value)
    array = np.asarray(value)
    if array.dtype.kind not in "fiu":
        raise InvalidArgumentError(f"{name}: expected real numbers, got an array of dtype {array.dtype}")
    return _ascontiguous(array, dtype=FLOAT64)


def _data_pointer_offset() -> int | None:
    """Offset of the data pointer inside a numpy array object, if reading it there is verified.

    ``numpy.ndarray.ctypes.data`` costs about a microsecond per array (measured in
    docs/BENCHMARKS.md) and ``ctypes.c_char.from_buffer`` works only for writable arrays. numpy's
    C ABI places the data pointer right after the object header (``PyArrayObject_fields.data``,
    what ``PyArray_DATA`` reads); reading it there is several times cheaper, for any array. It is used only if it agrees with
    numpy's own answer on probe arrays here, at import.
    """
    offset = object.__basicsize__
    probes = [np.zeros((4, 4)), np.zeros((39, 4, 4))[3:], np.zeros(5)[::2], np.arange(3.0)]
    probes[-1].setflags(write=False)
    for probe in probes:
        if c_void_p.from_address(id(probe) + offset).value != probe.ctypes.data:
            return None
    return offset


POINTER_OFFSET = _data_pointer_offset()
pointer_at = c_void_p.from_address
object_address = id  # CPython: an object's address; a module global, so hot paths skip the builtins lookup
_addressof = ctypes.addressof
_from_buffer = c_char.from_buffer

if POINTER_OFFSET is not None:

    def address(array: np.ndarray) -> c_void_p:
        """Data pointer of a C-contiguous float64 array (see ``_data_pointer_offset``), as the
        c_void_p ctypes passes without converting it again."""
        return pointer_at(object_address(array) + POINTER_OFFSET)

else:  # pragma: no cover - a numpy whose array layout differs

    def address(array: np.ndarray) -> int:
        """Data pointer of a C-contiguous float64 array."""
        if array.flags.writeable:
            return _addressof(_from_buffer(array))
        return array.ctypes.data


def raise_for(status: int) -> None:
    message = dwm_last_error().decode("utf-8", "replace")
    error_type = ERROR_BY_STATUS.get(status, CoreError)
    raise error_type(message, status)


def as_f64(value, shape: tuple, name: str) -> np.ndarray:
    array = float64_array(value, name)
    if array.shape != shape:
        raise InvalidSizeError(f"{name}: expected shape {shape}, got {array.shape}")
    return array


def as_pose_batch(value, name: str, n: int | None = None) -> np.ndarray:
    array = float64_array(value, name)
    if array.ndim != 3 or array.shape[1:] != (4, 4) or (n is not None and array.shape[0] != n):
        expected = f"({n if n is not None else 'n'}, 4, 4)"
        raise InvalidSizeError(f"{name}: expected shape {expected}, got {array.shape}")
    if array.shape[0] == 0:
        raise InvalidSizeError(f"{name}: no poses")
    return array


def check_byte(value, name: str) -> None:
    if not (isinstance(value, int) and 0 <= value <= 255):
        raise InvalidArgumentError(f"{name} = {value!r} outside 0..255")
