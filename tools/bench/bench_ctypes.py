#!/usr/bin/env python3
"""Per-call cost of the ctypes boundary and of lifting one 39-pose proposal, core vs numpy.

Everything is measured side by side in one run: each case is timed in `--repeats` rounds of
`--number` calls, and the median (and minimum) per-call time is reported. With `--write`, the
results replace the bench_ctypes section of docs/BENCHMARKS.md.

    .venv/bin/python tools/bench/bench_ctypes.py --write
"""

from __future__ import annotations

import argparse
import ctypes
import platform
import statistics
import sys
import timeit

import numpy as np
from numpy.ctypeslib import ndpointer

from diffwam_exec import core
from diffwam_exec.core import _abi

from _report import write_section  # this folder's helper (the script's directory is on sys.path)



def numpy_lift(T_w_b: np.ndarray, T_b_c: np.ndarray, T_cn_ck: np.ndarray):
    """Vectorised numpy reference of eq:world_transform / eq:body_transform (no input checks)."""
    R, p = T_b_c[:3, :3], T_b_c[:3, 3]
    T_c_b = np.eye(4)
    T_c_b[:3, :3] = R.T
    T_c_b[:3, 3] = -R.T @ p
    T_w_ck = (T_w_b @ T_b_c) @ T_cn_ck
    T_w_bk = T_w_ck @ T_c_b
    return T_w_ck, T_w_bk, np.arctan2(T_w_bk[:, 1, 0], T_w_bk[:, 0, 0])


def numpy_check_poses(T: np.ndarray, tolerance: float = core.ROTATION_TOLERANCE) -> None:
    """The core's input checks in numpy: finite, max|R^T R - I| <= tol, det > 0, bottom row
    (0, 0, 0, 1), translations within MAX_TRANSLATION_M."""
    if not np.isfinite(T).all():
        raise ValueError("non-finite")
    R = T[:, :3, :3]
    if np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max() > tolerance or (np.linalg.det(R) < 0).any():
        raise ValueError("not a rotation")
    if np.abs(T[:, 3] - (0.0, 0.0, 0.0, 1.0)).max() > tolerance or np.abs(T[:, :3, 3]).max() > core.MAX_TRANSLATION_M:
        raise ValueError("bad pose")


def numpy_lift_checked(T_w_b: np.ndarray, T_b_c: np.ndarray, T_cn_ck: np.ndarray):
    """The numpy reference doing the same work as the core: every input checked first."""
    numpy_check_poses(T_w_b[np.newaxis])
    numpy_check_poses(T_b_c[np.newaxis])
    numpy_check_poses(T_cn_ck)
    if np.abs(T_cn_ck[0] - np.eye(4)).max() > core.ROTATION_TOLERANCE:
        raise ValueError("first pose is not the identity")
    return numpy_lift(T_w_b, T_b_c, T_cn_ck)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    T = np.eye(4)
    T[:3, :3] = core.so3_from_quaternion(q)
    T[:3, 3] = rng.uniform(-20, 20, 3)
    return T


def measure_interleaved(calls, number: int, repeats: int) -> list[tuple[float, float]]:
    """(median, min) seconds per call of each case; every round runs all cases in turn, so a
    slow phase of a shared machine touches them alike."""
    timers = [timeit.Timer(call) for call in calls]
    rounds = [[] for _ in calls]
    for _ in range(repeats):
        for timer, times in zip(timers, rounds):
            times.append(timer.timeit(number) / number)
    return [(statistics.median(times), min(times)) for times in rounds]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--number", type=int, default=20000, help="calls per round (default 20000)")
    parser.add_argument("--repeats", type=int, default=25, help="rounds per case (default 25)")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    a, b, out = random_pose(rng), random_pose(rng), np.empty((4, 4))
    T_w_b, T_b_c = random_pose(rng), random_pose(rng)
    proposal = np.stack([np.eye(4)] + [random_pose(rng) for _ in range(38)])

    # A second handle on the same library, so the ndpointer signature does not replace ours.
    ndp_lib = ctypes.CDLL(core._lib._name)
    ndp_noop3 = ndp_lib.dwm_noop3
    pose_ptr = ndpointer(dtype=np.float64, shape=(4, 4), flags="C_CONTIGUOUS")
    ndp_noop3.argtypes = [pose_ptr, pose_ptr, pose_ptr]
    ndp_noop3.restype = ctypes.c_int
    raw_noop3 = _abi.dwm_noop3
    outputs = [np.empty((39, 4, 4)), np.empty((39, 4, 4)), np.empty(39)]
    lift_pointers = [ctypes.c_void_p(x.ctypes.data) for x in (T_w_b, T_b_c, proposal)]
    out_pointers = [ctypes.c_void_p(x.ctypes.data) for x in outputs]
    bare_lift = _abi.dwm_lift_proposal
    lifter = core.ProposalLifter(T_b_c)

    cases = [
        ("bare ctypes call, no arguments (`dwm_noop`)", lambda: _abi.dwm_noop()),
        ("3 arrays, `ndpointer` argtypes (`dwm_noop3`)", lambda: ndp_noop3(a, b, out)),
        ("3 arrays, `arr.ctypes.data` pointers (`dwm_noop3`)", lambda: raw_noop3(a.ctypes.data, b.ctypes.data, out.ctypes.data)),
        ("3 arrays, our wrapper: conversion, shape checks, pointers, status (`core.noop3`)", lambda: core.noop3(a, b, out)),
        ("`core.se3_compose` (wrapper + validation of both poses + product + new output)", lambda: core.se3_compose(a, b)),
        ("lift 39 poses: bare `dwm_lift_proposal` call, pointers prepared beforehand", lambda: bare_lift(*lift_pointers, 39, *out_pointers)),
        ("lift 39 poses: `core.lift_proposal_arrays` (validates all 41 input poses)", lambda: core.lift_proposal_arrays(T_w_b, T_b_c, proposal)),
        ("lift 39 poses: `ProposalLifter.lift_block` (extrinsic validated once; validates 40 poses)", lambda: lifter.lift_block(T_w_b, proposal)),
        ("lift 39 poses: vectorised numpy reference (no validation)", lambda: numpy_lift(T_w_b, T_b_c, proposal)),
        ("lift 39 poses: vectorised numpy reference with the core's input checks", lambda: numpy_lift_checked(T_w_b, T_b_c, proposal)),
    ]
    np.testing.assert_allclose(core.lift_proposal_arrays(T_w_b, T_b_c, proposal)[1], numpy_lift(T_w_b, T_b_c, proposal)[1], atol=1e-12)

    results = []
    for (name, _), (median, best) in zip(cases, measure_interleaved([c for _, c in cases], args.number, args.repeats)):
        results.append((name, median, best))
        print(f"{median * 1e6:9.3f} us median  {best * 1e6:9.3f} us min   {name}", flush=True)

    by_name = {name: median for name, median, _ in results}
    wrapper = by_name[cases[3][0]]
    bare, lift_core, lift_block, lift_numpy, lift_checked = (by_name[cases[i][0]] for i in (5, 6, 7, 8, 9))
    # What passing one array costs each way: the three-array call less the bare call, per array.
    per_array_ndpointer, per_array_ctypes_data = ((by_name[cases[i][0]] - by_name[cases[0][0]]) / 3 for i in (1, 2))
    ratio, ratio_checked, ratio_block = lift_numpy / lift_core, lift_checked / lift_core, lift_numpy / lift_block
    print(f"wrapper overhead, three-array call: {wrapper * 1e6:.3f} us (target < 2 us)")
    print(f"lifting: the lifter is {ratio_block:.1f}x faster than numpy without checks (target >= 3x); "
          f"per-call lifting {ratio:.1f}x; {ratio_checked:.1f}x against numpy doing the same checks")

    if args.write:
        rows = "\n".join(f"| {name} | {median * 1e6:.3f} | {best * 1e6:.3f} |" for name, median, best in results)
        body = f"""## ctypes boundary and lifting (`tools/bench/bench_ctypes.py`)

Command: `.venv/bin/python tools/bench/bench_ctypes.py --write` ({args.repeats} rounds of
{args.number} calls per case, one process; each round runs every case in turn).
Machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()},
numpy {np.__version__}, {platform.platform()}.

| case | median µs/call | min µs/call |
|---|---:|---:|
{rows}

- Wrapper overhead of a three-array call (checks included): **{wrapper * 1e6:.2f} µs** median
  (target < 2 µs).
- Lifting one 39-pose proposal through the core with a `ProposalLifter` (the executor's path: the
  extrinsic is a calibration, validated and inverted once; one output block): **{lift_block * 1e6:.2f} µs**
  against **{lift_numpy * 1e6:.2f} µs** for the vectorised numpy reference without any input checks:
  **{ratio_block:.1f}x** (target ≥ 3x), while the core still checks the 40 poses of every call.
  The per-call form `lift_proposal_arrays` (extrinsic passed, three output arrays):
  **{lift_core * 1e6:.2f} µs**, {ratio:.1f}x; numpy doing the same checks takes
  **{lift_checked * 1e6:.2f} µs** ({ratio_checked:.1f}x).
- Where the lifting time goes: the bare C call with its seven arguments ready takes
  {bare * 1e6:.2f} µs (validation, 78 pose products, 39 `atan2`); the rest, about
  {(lift_core - bare) * 1e6:.1f} µs, is Python: converting and shape-checking three inputs, allocating
  three outputs and taking six data pointers (each about 0.15 µs, read from the array object at the
  offset verified at import).
- Passing one array costs {per_array_ndpointer * 1e6:.2f} µs through `numpy.ctypeslib.ndpointer`
  argtypes and {per_array_ctypes_data * 1e6:.2f} µs through `arr.ctypes.data` (the three-array
  calls less the bare call, per array): why the wrappers read the data pointer themselves."""
        path = write_section("bench_ctypes", body)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
