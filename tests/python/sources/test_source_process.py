"""The proposal source in its own process: answers, a crash, a hang (the child is killed and
restarted), a child that dies, and the delivery time (launch + the reported latency)."""

from __future__ import annotations

import os
import time

import pytest

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.scheduling.executor import ProposalRequest
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.sources.process import ProcessSourceWorker
from diffwam_exec.sources import STATUS_FAILED, STATUS_OK, Condition, ScriptedSource

pytestmark = [pytest.mark.e2e]


class Behaving:
    """Module level (picklable): raises on "crash", sleeps on "hang", exits on "die"."""

    def __init__(self):
        self.inner = ScriptedStageSource(ScriptedSource(0))

    def request(self, image, t_capture_s, condition):
        if image == "crash":
            raise RuntimeError("boom")
        if image == "hang":
            time.sleep(60.0)
        if image == "die":
            os._exit(3)
        return self.inner.request(image, t_capture_s, condition)


def wait_for(worker, count, timeout_s=20.0):
    results = []
    deadline = time.monotonic() + timeout_s
    while len(results) < count and time.monotonic() < deadline:
        results += worker.take_ready()
        time.sleep(0.01)
    return dict(results)


@pytest.fixture(scope="module")
def worker():
    clock = MonotonicClock(speedup=4.0)
    w = ProcessSourceWorker(Behaving, clock, timeout_s=4.0)
    yield w, clock
    w.stop()


def request(i, image=None):
    return ProposalRequest(i, image, 0.0, Condition("forward", {"speed_m_s": 1.0}))


def test_answers_come_back_no_earlier_than_launch_plus_latency(worker):
    w, clock = worker
    t_launch = clock.now_s()
    w.submit(t_launch, request(1))
    results = wait_for(w, 1)
    assert results[1].status == STATUS_OK and len(results[1].proposal) == 39
    assert clock.now_s() >= t_launch + results[1].latency_s


def test_a_crash_hang_and_death_are_failed_requests_and_the_child_is_restarted(worker):
    w, clock = worker
    restarts = w.restarts
    now = clock.now_s()
    for i, image in ((2, "crash"), (3, "hang"), (4, None), (5, "die"), (6, None)):
        w.submit(now, request(i, image))
    results = wait_for(w, 5, timeout_s=30.0)
    assert results[2].status == STATUS_FAILED and "boom" in results[2].error
    assert results[3].status == STATUS_FAILED and "hung" in results[3].error
    assert results[4].status == STATUS_OK  # answered by the restarted child
    assert results[5].status == STATUS_FAILED and "died" in results[5].error
    assert results[6].status == STATUS_OK
    assert w.restarts == restarts + 2


def test_the_child_runs_below_the_executor_and_so_does_its_restart():
    """``nice_increment``: the source's process is that much nicer than the executor (the control
    thread above it, a model below it); a restarted child is too."""
    base = os.getpriority(os.PRIO_PROCESS, 0)
    w = ProcessSourceWorker(Behaving, MonotonicClock(speedup=4.0), timeout_s=4.0, nice_increment=6)
    try:
        assert os.getpriority(os.PRIO_PROCESS, w._child.pid) == min(19, base + 6)
        w.submit(0.0, request(1, "die"))
        assert wait_for(w, 1)[1].status == STATUS_FAILED and w.restarts == 1
        assert os.getpriority(os.PRIO_PROCESS, w._child.pid) == min(19, base + 6)
    finally:
        w.stop()


def test_a_pool_answers_a_request_while_another_worker_is_stuck_on_a_hung_one():
    """Several requests in flight (max_in_flight > 1) each get a process: a hung request holds
    its own worker only; with one worker the next request would wait behind it until the restart."""
    from diffwam_exec.sources.process import ProcessSourcePool

    clock = MonotonicClock(speedup=4.0)
    pool = ProcessSourcePool(Behaving, clock, workers=2, timeout_s=4.0)
    try:
        pool.submit(clock.now_s(), request(1, "hang"))
        deadline = time.monotonic() + 10.0
        while pool.running < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        pool.submit(clock.now_s(), request(2))
        first = []
        while not first and time.monotonic() < deadline + 10.0:
            first = pool.take_ready()
            time.sleep(0.01)
        assert [request_id for request_id, _ in first] == [2] and first[0][1].status == STATUS_OK
        later = wait_for(pool, 1)
        assert later[1].status == STATUS_FAILED and "hung" in later[1].error
        assert pool.restarts == 1
    finally:
        pool.stop()
