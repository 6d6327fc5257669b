"""Interpreter settings for the executor's soft-real-time setpoint stream, set for the length of
a flight and put back afterwards.

* GIL switch interval: Python hands the GIL between threads every 5 ms by default, so a receive
  or source thread busy in Python could hold the control thread that long past its tick;
  ``GIL_SWITCH_INTERVAL_S`` bounds it.
* Garbage collector: a full (generation 2) collection walks every container object of the
  process while holding the GIL. In a process with torch and a large heap that is 0.2-0.55 s on
  the shared 2-core machines (measured with ``gc.callbacks`` in the test process), long enough to
  silence the stream past PX4's offboard-loss timeout (COM_OF_LOSS_T, 1 s at the tests' 2x
  clock). ``gc.freeze`` moves everything alive before the flight into the permanent generation,
  which collections skip; collections during the flight only walk what the flight allocated.
  Reference counting still frees most objects at once; only cycles wait for a collection.
  Measured over the whole pytest suite (``tools/bench/gc_pauses.py``): gen-2 pauses of
  0.39-0.55 s inside the end-to-end flights without the freeze, a longest collection of 4.1 ms
  inside any flight with it (docs/BENCHMARKS.md).
* Scheduling priority (``control_thread_priority``): the control thread above everything else
  on the machine where permitted (SCHED_FIFO, else a lower nice value), so that a model or
  another job sharing the cores delays the setpoints as little as the kernel allows; the
  planner, the receive thread and the flight record's writer just below it, in that order
  (``raise_calling_thread``, ``raise_thread``: a thread preempted while it holds the GIL, or a
  lock, holds the control thread up with it); the proposal source's process can be lowered too (``lower_this_process``, ``[rates] source_nice``). Linux only; elsewhere, or where the
  process may not raise itself (not root, no CAP_SYS_NICE, no RLIMIT_RTPRIO), it is said and
  the thread runs as it was.
"""

from __future__ import annotations

import gc
import os
import sys
import threading
from contextlib import contextmanager
from typing import Iterator

GIL_SWITCH_INTERVAL_S = 0.0005

_lock = threading.Lock()
_flights = 0                          # blocks entered and not yet left, in this process
_saved: tuple[float, bool] = (0.0, False)  # (switch interval before, whether we froze)


@contextmanager
def realtime_interpreter() -> Iterator[None]:
    """For the ``with`` block: the short GIL switch interval, and the objects alive at entry
    frozen out of garbage collection (garbage is collected first, so none is frozen). Both are
    put back at exit. Blocks may overlap (two executors in one process): the first entry sets
    them, the last exit puts them back. Objects are not unfrozen if something else had frozen
    objects before (``gc.unfreeze`` would unfreeze those too)."""
    global _flights, _saved
    entered = False
    try:
        with _lock:
            if _flights == 0:
                freeze = gc.isenabled() and gc.get_freeze_count() == 0
                _saved = (sys.getswitchinterval(), freeze)  # before acting: an interrupt still restores
                _flights, entered = 1, True
                sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
                if freeze:
                    gc.collect()
                    gc.freeze()
            else:
                _flights, entered = _flights + 1, True
        yield
    finally:
        if entered:
            with _lock:
                _flights -= 1
                if _flights == 0:
                    switch_interval, froze = _saved
                    sys.setswitchinterval(switch_interval)
                    if froze:
                        gc.unfreeze()


CONTROL_PRIORITIES = ("auto", "fifo", "nice", "off")
"""``control_thread_priority`` policies: ``auto`` tries SCHED_FIFO, then nice; ``fifo`` and
``nice`` try only that; ``off`` leaves the thread as it is."""


@contextmanager
def control_thread_priority(policy: str = "auto", fifo_priority: int = 10, nice: int = -10) -> Iterator[str]:
    """For the ``with`` block, the calling thread (Linux schedules threads, not processes) at
    real-time priority ``fifo_priority`` (SCHED_FIFO, 1-99) or at nice value ``nice`` (-20-19),
    as ``policy`` says and as permitted; yields what it got, in words ("SCHED_FIFO priority 10",
    "nice -10", "normal (...why...)"). Put back at exit: the thread may be a caller's main thread.

    SCHED_FIFO is safe for this thread: it sleeps between ticks and spins at most 0.5 ms before
    one (the kernel's real-time throttling keeps 5 % of each second for the rest regardless)."""
    if policy not in CONTROL_PRIORITIES:
        raise ValueError(f"policy must be one of {CONTROL_PRIORITIES}, got {policy!r}")
    if policy == "off" or not hasattr(os, "sched_setscheduler"):
        yield "normal (off)" if policy == "off" else "normal (no thread priorities on this system)"
        return
    global _unraised
    saved = _unraised = (os.sched_getscheduler(0), os.sched_getparam(0),
                         os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
    try:
        yield raise_calling_thread(policy, fifo_priority, nice)
    finally:
        _unraised = None
        _schedule_calling_thread(saved)


def raise_calling_thread(policy: str = "auto", fifo_priority: int = 10, nice: int = -10) -> str:
    """The calling thread raised as ``control_thread_priority`` raises it, for good (a thread
    that ends with the flight: the planner, ``mavlink.executor``); returns what it got, in words.
    A thread that holds the GIL the control thread waits for must not be preempted by the rest
    of the machine meanwhile, so the planner runs just below the control thread, not at normal
    priority."""
    return raise_thread(0, policy, fifo_priority, nice)


def raise_thread(native_id: int, policy: str = "auto", fifo_priority: int = 10, nice: int = -10) -> str:
    """As ``raise_calling_thread``, for the thread of this process whose ``threading``
    ``native_id`` is given (0: the calling thread): one that another object started, such as a
    recorder's writer, which holds the GIL while it serialises."""
    if policy not in CONTROL_PRIORITIES:
        raise ValueError(f"policy must be one of {CONTROL_PRIORITIES}, got {policy!r}")
    if policy == "off" or not hasattr(os, "sched_setscheduler"):
        return "normal (off)" if policy == "off" else "normal (no thread priorities on this system)"
    got, refused = "", []
    if policy in ("auto", "fifo"):
        try:
            os.sched_setscheduler(native_id, os.SCHED_FIFO, os.sched_param(fifo_priority))
            got = f"SCHED_FIFO priority {fifo_priority}"
        except OSError as error:
            refused.append(f"SCHED_FIFO: {error.strerror or error}")
    if not got and policy in ("auto", "nice"):
        try:
            os.setpriority(os.PRIO_PROCESS, native_id or threading.get_native_id(), nice)
            got = f"nice {nice}"
        except OSError as error:
            refused.append(f"nice {nice}: {error.strerror or error}")
    return got or f"normal (not permitted: {'; '.join(refused)})"


LEVELS_BELOW_CONTROL = {"planner": 1, "receive": 2, "relay": 2, "recorder": 3}
"""How many SCHED_FIFO levels below the control thread each helper thread runs. Each holds the
GIL (the receive thread also the lock) that the control thread waits for, so a busy process
must not preempt it meanwhile; the planner nearest, as its work is the next plan; the record's
writer lowest, as its queue absorbs a late batch."""


def raise_helper_thread(role: str, policy: str = "auto", fifo_priority: int = 10, nice: int = -10,
                        native_id: int = 0) -> str:
    """The helper thread ``role`` (a key of ``LEVELS_BELOW_CONTROL``) raised just below a control
    thread at ``fifo_priority`` (never below SCHED_FIFO 1), or at ``nice`` where SCHED_FIFO is
    refused, as ``raise_thread``; ``native_id`` 0 is the calling thread. Returns what it got."""
    if role not in LEVELS_BELOW_CONTROL:
        raise ValueError(f"role must be one of {sorted(LEVELS_BELOW_CONTROL)}, got {role!r}")
    return raise_thread(native_id, policy, max(1, fifo_priority - LEVELS_BELOW_CONTROL[role]), nice)


_unraised: tuple | None = None  # (policy, param, nice) of the raised thread before it was raised


def _schedule_calling_thread(scheduling: tuple) -> None:
    """The calling thread at ``scheduling`` = (policy, param, nice); lowering is always
    permitted, so there is nothing to do if it fails."""
    policy, param, nice = scheduling
    try:
        os.sched_setscheduler(0, policy, param)
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except OSError:
        pass


def unraised() -> None:
    """At the start of a thread that the raised control thread starts (Linux threads inherit
    their creator's policy and nice): run as the control thread did before it was raised."""
    saved = _unraised
    if saved is not None:
        _schedule_calling_thread(saved)


def lower_this_process(nice_increment: int) -> None:
    """This process ``nice_increment`` (>= 0) nicer: the proposal source's child, below the
    control thread (a higher nice value is always permitted)."""
    if nice_increment > 0 and hasattr(os, "nice"):
        os.nice(nice_increment)


def host_steal_s() -> float:
    """CPU time (s, all CPUs) the hypervisor gave to others since boot (/proc/stat's steal
    column): over a flight, what tells a stolen machine's stalls from the executor's own. NaN
    where the kernel does not say."""
    try:
        with open("/proc/stat") as stat:
            fields = stat.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK") if fields[0] == "cpu" and len(fields) > 8 else float("nan")
    except (OSError, ValueError):
        return float("nan")
