"""The interpreter settings of a flight: objects alive before it are out of the garbage
collector's reach during it (a full collection of a large heap stalls every thread for up to
0.55 s), garbage is not frozen, and everything is put back afterwards."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import threading
import weakref

import pytest

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.config import ExecutorConfig, LinkConfig
from diffwam_exec.mavlink.executor import MavlinkExecutor
from diffwam_exec.mavlink.exit_codes import EXIT_NO_HEARTBEAT
from diffwam_exec.mavlink.protocol import NoHeartbeatError
from diffwam_exec.mavlink.realtime import (GIL_SWITCH_INTERVAL_S, control_thread_priority, lower_this_process, raise_helper_thread,
                                   realtime_interpreter)

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]


class Node:
    def __init__(self) -> None:
        self.other = self  # a reference cycle: only the cyclic collector frees it


@pytest.fixture(autouse=True)
def unfrozen():
    gc.unfreeze()  # a clean start whatever ran before
    yield
    gc.unfreeze()


def test_objects_alive_at_entry_are_not_collected_inside_and_are_after():
    node = Node()
    alive = weakref.ref(node)
    with realtime_interpreter():
        assert gc.get_freeze_count() > 0
        del node  # unreachable now, but frozen: no collection inside the block frees it
        gc.collect()
        assert alive() is not None
    gc.collect()
    assert alive() is None  # back under the collector after the block


def test_garbage_at_entry_is_collected_not_frozen():
    garbage = weakref.ref(Node())  # an unreachable cycle already at entry
    with realtime_interpreter():
        assert garbage() is None


def test_objects_made_inside_are_still_collected_inside():
    with realtime_interpreter():
        made = weakref.ref(Node())
        gc.collect()
        assert made() is None


def test_the_switch_interval_is_short_inside_and_restored_after():
    before = sys.getswitchinterval()
    with realtime_interpreter():
        assert sys.getswitchinterval() == pytest.approx(GIL_SWITCH_INTERVAL_S)
    assert sys.getswitchinterval() == before


def test_restored_after_an_exception():
    before = sys.getswitchinterval()
    with pytest.raises(RuntimeError):
        with realtime_interpreter():
            raise RuntimeError("boom")
    assert gc.get_freeze_count() == 0 and sys.getswitchinterval() == before


def test_someone_elses_frozen_objects_stay_frozen():
    gc.freeze()
    frozen = gc.get_freeze_count()
    with realtime_interpreter():
        pass
    assert gc.get_freeze_count() == frozen


def test_a_disabled_collector_is_left_alone():
    gc.disable()
    try:
        with realtime_interpreter():
            assert gc.get_freeze_count() == 0 and not gc.isenabled()
    finally:
        gc.enable()


class SeenLink:
    """A link whose heartbeat wait records the interpreter's state, then finds no autopilot."""

    url = "test:"

    def __init__(self) -> None:
        self.freeze_count = self.switch_interval = None

    def wait_heartbeat(self, timeout_s):
        self.freeze_count = gc.get_freeze_count()
        self.switch_interval = sys.getswitchinterval()
        raise NoHeartbeatError("no autopilot heartbeat (test)")


def test_the_executor_flies_under_these_settings_and_puts_them_back():
    link = SeenLink()
    out = type("Out", (), {"write": lambda _, text: None, "flush": lambda _: None})()
    executor = MavlinkExecutor(link, ExecutorConfig(link=LinkConfig()), MonotonicClock(), out=out)
    before = sys.getswitchinterval()
    assert executor.run() == EXIT_NO_HEARTBEAT
    assert link.freeze_count > 0 and link.switch_interval == pytest.approx(GIL_SWITCH_INTERVAL_S)
    assert gc.get_freeze_count() == 0 and sys.getswitchinterval() == before


def test_overlapping_flights_keep_the_settings_until_the_last_one_ends():
    before = sys.getswitchinterval()
    first, second = realtime_interpreter(), realtime_interpreter()
    first.__enter__()
    second.__enter__()  # a second executor in the same process
    first.__exit__(None, None, None)  # the first ends while the second flies
    assert gc.get_freeze_count() > 0 and sys.getswitchinterval() == pytest.approx(GIL_SWITCH_INTERVAL_S)
    second.__exit__(None, None, None)
    assert gc.get_freeze_count() == 0 and sys.getswitchinterval() == before


# -- scheduling priority of the control thread -----------------------------------------------------


def _thread_scheduling() -> tuple[int, int, int]:
    """(policy, real-time priority, nice) of the calling thread."""
    return (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
            os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))


def _permitted(policy: int, priority: int) -> bool:
    """Whether this process may set ``policy`` (a child tries, so this thread is untouched)."""
    code = f"import os; os.sched_setscheduler(0, {policy}, os.sched_param({priority}))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


def test_the_control_thread_is_raised_inside_and_put_back_after():
    before = _thread_scheduling()
    with control_thread_priority("auto", 12, -7) as got:
        inside = _thread_scheduling()
    assert _thread_scheduling() == before
    if _permitted(os.SCHED_FIFO, 12):
        assert got == "SCHED_FIFO priority 12" and inside[:2] == (os.SCHED_FIFO, 12)
    elif got.startswith("nice"):
        assert got == "nice -7" and inside[2] == -7
    else:
        assert got.startswith("normal (not permitted: SCHED_FIFO") and inside == before
    with control_thread_priority("nice", 12, -7) as got:
        inside = _thread_scheduling()
    assert _thread_scheduling() == before
    assert (got, inside[2]) == ("nice -7", -7) or got.startswith("normal (not permitted: nice -7")
    with control_thread_priority("off") as got:
        assert got == "normal (off)" and _thread_scheduling() == before


def test_not_permitted_is_said_and_the_thread_runs_as_it_was(monkeypatch):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    before = _thread_scheduling()
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "setpriority", refuse)
    with control_thread_priority("auto") as got:
        assert _thread_scheduling() == before
    assert got == ("normal (not permitted: SCHED_FIFO: Operation not permitted; "
                   "nice -10: Operation not permitted)")
    with control_thread_priority("fifo") as got:
        pass
    assert got == "normal (not permitted: SCHED_FIFO: Operation not permitted)"
    with pytest.raises(ValueError, match="policy"):
        with control_thread_priority("realtime"):
            pass


def test_threads_the_raised_thread_starts_run_unraised():
    """Linux threads inherit their creator's policy and nice: the executor's threads started from
    the control loop (re-engaging, landing) call ``unraised`` first."""
    from diffwam_exec.mavlink.realtime import unraised

    before = _thread_scheduling()
    seen = {}

    def child(name: str, reset: bool) -> None:
        if reset:
            unraised()
        seen[name] = _thread_scheduling()

    with control_thread_priority("auto", 12, -7) as got:
        for name, reset in (("inheriting", False), ("unraised", True)):
            thread = threading.Thread(target=child, args=(name, reset))
            thread.start()
            thread.join()
    assert seen["unraised"] == before
    if not got.startswith("normal"):
        assert seen["inheriting"] != before  # what unraised is there for


def test_a_child_lowers_itself_by_the_increment():
    code = ("import os; from diffwam_exec.mavlink.realtime import lower_this_process; "
            "before = os.getpriority(os.PRIO_PROCESS, 0); lower_this_process(7); "
            "print(os.getpriority(os.PRIO_PROCESS, 0) - before)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ))
    assert done.returncode == 0, done.stderr
    assert int(done.stdout) == min(7, 19 - os.getpriority(os.PRIO_PROCESS, 0))
    lower_this_process(0)  # no change, in this process


def test_a_thread_raised_for_good_stays_raised_and_leaves_the_control_threads_bookkeeping_alone():
    """The planner thread raises itself with ``raise_calling_thread`` (no block to leave: it ends
    with the flight) while the control thread is raised: the threads the control thread starts
    afterwards must still be put back to where it was before it was raised."""
    from diffwam_exec.mavlink.realtime import raise_calling_thread, unraised

    before = _thread_scheduling()
    seen = {}

    def planner() -> None:
        unraised()
        seen["got"] = raise_calling_thread("auto", 11, -6)
        seen["planner"] = _thread_scheduling()

    def started_later() -> None:
        unraised()
        seen["later"] = _thread_scheduling()

    with control_thread_priority("auto", 12, -7):
        for target in (planner, started_later):
            thread = threading.Thread(target=target)
            thread.start()
            thread.join()
    assert seen["later"] == before and _thread_scheduling() == before
    if _permitted(os.SCHED_FIFO, 11):
        assert seen["got"] == "SCHED_FIFO priority 11" and seen["planner"][:2] == (os.SCHED_FIFO, 11)
    elif seen["got"].startswith("nice"):
        assert seen["got"] == "nice -6" and seen["planner"][2] == -6
    else:
        assert seen["got"].startswith("normal (not permitted") and seen["planner"] == before
    assert raise_calling_thread("off") == "normal (off)"
    with pytest.raises(ValueError, match="policy"):
        raise_calling_thread("realtime")


@pytest.mark.parametrize("role, control, expected", [("planner", 10, 9), ("receive", 10, 8), ("relay", 10, 8),
                                                     ("recorder", 10, 7), ("recorder", 2, 1)])
def test_a_helper_thread_runs_its_roles_levels_below_the_control_thread_never_below_1(role, control, expected):
    seen = {}

    def helper() -> None:
        seen["got"] = raise_helper_thread(role, "fifo", control, -5)
        seen["scheduling"] = _thread_scheduling()

    thread = threading.Thread(target=helper)  # its own thread: raised for good, it ends here
    thread.start()
    thread.join()
    if _permitted(os.SCHED_FIFO, expected):
        assert seen["got"] == f"SCHED_FIFO priority {expected}" and seen["scheduling"][:2] == (os.SCHED_FIFO, expected)
    else:
        assert seen["got"].startswith("normal (not permitted: SCHED_FIFO")


def test_a_helper_thread_raised_by_its_native_id_from_another_thread():
    started, release, seen = threading.Event(), threading.Event(), {}

    def writer() -> None:
        started.set()
        release.wait(5.0)
        seen["scheduling"] = _thread_scheduling()

    thread = threading.Thread(target=writer)
    thread.start()
    started.wait(5.0)
    caller_before = _thread_scheduling()
    got = raise_helper_thread("recorder", "fifo", 12, -5, native_id=thread.native_id)
    caller_after = _thread_scheduling()
    release.set()
    thread.join()
    if _permitted(os.SCHED_FIFO, 9):
        assert got == "SCHED_FIFO priority 9" and seen["scheduling"][:2] == (os.SCHED_FIFO, 9)
    assert caller_after == caller_before  # the named thread raised, not the caller


def test_an_unknown_helper_role_is_refused():
    with pytest.raises(ValueError, match="role must be one of"):
        raise_helper_thread("logger")


def test_the_hosts_steal_is_read_from_proc_stat_and_never_decreases(monkeypatch):
    from diffwam_exec.mavlink import realtime

    if not os.path.exists("/proc/stat"):
        pytest.skip("no /proc/stat on this platform")
    with open("/proc/stat") as stat:
        fields = stat.readline().split()
    first = realtime.host_steal_s()
    assert first >= int(fields[8]) / os.sysconf("SC_CLK_TCK") and first == first  # finite, not NaN
    assert realtime.host_steal_s() >= first

    def unreadable(*_args, **_kwargs):
        raise PermissionError("no /proc here")

    monkeypatch.setattr("builtins.open", unreadable)
    assert realtime.host_steal_s() != realtime.host_steal_s()  # NaN: not known, never a made-up 0
