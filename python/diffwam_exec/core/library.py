"""The core library itself: its ABI and release versions, status names, and the no-op calls that
measure the cost of crossing the boundary (``tools/bench/bench_ctypes.py``)."""

from __future__ import annotations


import numpy as np

from diffwam_exec.core._abi import (
    dwm_abi_version,
    dwm_noop,
    dwm_noop3,
    dwm_status_name,
    dwm_version,
)
from diffwam_exec.core._arrays import address, as_f64, raise_for


def abi_version() -> int:
    return dwm_abi_version()


def version() -> str:
    return dwm_version().decode()


def status_name(status: int) -> str:
    return dwm_status_name(status).decode()


def noop() -> int:
    """The bare foreign call, for benchmarks."""
    return dwm_noop()


def noop3(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """Three pose arrays through the full wrapper path (conversion, shape checks, pointers, status)
    with nothing done in C, for benchmarks of the wrapper's own overhead."""
    a = as_f64(a, (4, 4), "a")
    b = as_f64(b, (4, 4), "b")
    out = as_f64(out, (4, 4), "out")
    status = dwm_noop3(address(a), address(b), address(out))
    if status:
        raise_for(status)
