"""A pytest plugin: how long the garbage collector held the GIL inside MAVLink flights.

    PYTHONPATH=tools/bench .venv/bin/python -m pytest -q -p gc_pauses tests/python

Times every automatic collection (``gc.callbacks``; explicit ``gc.collect()`` calls are left
out) while a ``MavlinkExecutor`` control loop runs, and prints per test the collections by
generation and the longest one, wall and CPU. With ``DIFFWAM_GC_FREEZE=0`` in the environment
the flights run without ``realtime``'s freeze, for the comparison (leave out
``tests/python/mavlink/test_realtime.py`` then: it tests the freeze).
"""

from __future__ import annotations

import gc
import os
import sys
import time

import diffwam_exec.mavlink.executor as mavlink_executor

_pauses: list[tuple[float, float, int]] = []  # (wall s, CPU s, generation)
_state = {"in_flight": False, "explicit": False, "start": (0.0, 0.0)}
_collect = gc.collect


def _explicit_collect(*args, **kwargs):
    _state["explicit"] = True
    try:
        return _collect(*args, **kwargs)
    finally:
        _state["explicit"] = False


def _on_collection(phase: str, info: dict) -> None:
    if phase == "start":
        _state["start"] = (time.perf_counter(), time.thread_time())
    elif _state["in_flight"] and not _state["explicit"]:
        wall0, cpu0 = _state["start"]
        _pauses.append((time.perf_counter() - wall0, time.thread_time() - cpu0, info["generation"]))


_control_loop = mavlink_executor.MavlinkExecutor._control_loop


def _timed_control_loop(self, *args):
    _state["in_flight"] = True
    try:
        return _control_loop(self, *args)
    finally:
        _state["in_flight"] = False


def pytest_configure(config) -> None:
    gc.collect = _explicit_collect
    gc.callbacks.append(_on_collection)
    mavlink_executor.MavlinkExecutor._control_loop = _timed_control_loop
    if os.environ.get("DIFFWAM_GC_FREEZE") == "0":
        # realtime_interpreter leaves the collector alone where something else froze objects
        gc.get_freeze_count = lambda: 1


def pytest_runtest_logreport(report) -> None:
    if report.when != "call" or not _pauses:
        return
    wall = max(p[0] for p in _pauses)
    cpu = max(p[1] for p in _pauses)
    by_generation = [sum(1 for p in _pauses if p[2] == g) for g in range(3)]
    sys.stderr.write(f"\ngc in flight {report.nodeid}: {len(_pauses)} collections (gen 0/1/2: "
                     f"{'/'.join(map(str, by_generation))}), longest {1e3 * wall:.1f} ms wall, "
                     f"{1e3 * cpu:.1f} ms CPU\n")
    _pauses.clear()
