"""The interpreter settings of a flight: objects alive before it are out of the garbage
collector's reach during it (a full collection of a large heap stalls every thread for up to
0.55 s), garbage is not frozen, and everything is put back afterwards."""

from __future__ import annotations

import gc
import sys
import weakref

import pytest

from diffwam_exec.clock import MonotonicClock
from diffwam_exec.config import ExecutorConfig, LinkConfig
from diffwam_exec.mavlink_executor import EXIT_NO_HEARTBEAT, MavlinkExecutor
from diffwam_exec.mavlink_link import NoHeartbeatError
from diffwam_exec.realtime import GIL_SWITCH_INTERVAL_S, realtime_interpreter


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
