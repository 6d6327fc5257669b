"""Running the proposal source off the control loop: on threads (``SourceWorker``), in a
process of its own (``ProcessSourceWorker``, what the command line uses), or in a pool of such
processes for requests in flight at once (``ProcessSourcePool``).

Both give each result to the shell (``take_ready``, or ``wait_ready`` to block until one is)
no earlier than launch + the latency the result reports, so a scripted source's simulated
latency is real on the clock and a real one's is what it took.

Why a process: the executor's control loop is a Python thread. A source that computes in Python holds
the GIL between the interpreter's switch points, and even at a 0.5 ms switch interval it makes
setpoints late by milliseconds (docs/BENCHMARKS.md, "Control tick over MAVLink"); in its own
process it cannot. A process can also be killed: a source that hangs is restarted, where a hung
thread can only be abandoned.

Both are ``ResultWorker``s (``submit``, ``take_ready``, ``wait_ready``, ``running``, ``stop``).
The source is built in the child by ``make_source`` (a picklable
callable, e.g. ``functools.partial(mission.builtin.proposal_source, config)``), requests go one at a
time in launch order over a pipe, and each answer comes back no earlier than launch + its
reported latency. A request unanswered after ``timeout_s`` kills the child, starts a new one and
fails ("source hung: restarted"); a child that dies is restarted the same way.
"""

from __future__ import annotations

import multiprocessing
import queue
import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from diffwam_exec.checks import count
from diffwam_exec.mavlink.clock import Clock
from diffwam_exec.scheduling.executor import ProposalRequest, ask_source
from diffwam_exec.sources.proposal import Proposal
from diffwam_exec.mavlink.realtime import lower_this_process
from diffwam_exec.sources import STATUS_FAILED, Condition, ProposalResult, ProposalSource


READY = "ready"
BOOT_TIMEOUT_S = 60.0
"""Wall seconds a new child may take to import and build its source before it counts as dead."""


def _encode_condition(condition: Condition) -> tuple:
    return condition.maneuver, dict(condition.params), condition.mission_id, condition.stage_index


def _encode_result(result: ProposalResult) -> tuple:
    proposal = result.proposal
    return (result.status, None if proposal is None else (np.asarray(proposal.poses_cn_ck), np.asarray(proposal.delta_s)),
            result.t_capture_s, result.latency_s, dict(result.stage_timings_s), result.error)


def _decode_result(encoded: tuple) -> ProposalResult:
    status, proposal, t_capture_s, latency_s, timings, error = encoded
    return ProposalResult(status, None if proposal is None else Proposal(*proposal), t_capture_s, latency_s, timings,
                          error)


def _serve(make_source: Callable[[], ProposalSource], connection, nice_increment: int = 0) -> None:
    """The child: build the source, answer requests until told to stop (None) or the pipe closes;
    ``nice_increment`` nicer than the executor (below its control thread)."""
    lower_this_process(nice_increment)
    source = make_source()
    connection.send(READY)
    while True:
        try:
            message = connection.recv()
        except EOFError:
            return
        if message is None:
            return
        request_id, image, t_capture_s, condition = message
        request = ProposalRequest(request_id, image, t_capture_s, Condition(*condition))
        result = ask_source(source, request, lambda: 0.0)
        connection.send((request_id, _encode_result(result)))


class ReadyResults:
    """Results waiting for the shell, thread-safe: ``add_when_due`` holds a result back until
    launch + its latency on ``clock`` (or until ``stop`` is set); ``take`` returns what is
    ready, ``wait`` the same once something is (or after a timeout)."""

    def __init__(self, clock: Clock, stop: threading.Event) -> None:
        self.clock = clock
        self._stop = stop
        self._ready = threading.Condition(threading.Lock())
        self._results: deque[tuple[int, ProposalResult]] = deque()

    def add(self, request_id: int, result: ProposalResult) -> None:
        with self._ready:
            self._results.append((request_id, result))
            self._ready.notify_all()

    def add_when_due(self, t_launch_s: float, request_id: int, result: ProposalResult) -> None:
        deliver_at = t_launch_s + result.latency_s
        speedup = float(getattr(self.clock, "speedup", 1.0))
        # Asleep until due (in wall seconds at the clock's speed), not polling: this thread
        # takes the GIL each time it wakes, and every wake can delay the control thread.
        while not self._stop.is_set() and (remaining_s := deliver_at - self.clock.now_s()) > 0.0:
            self._stop.wait(min(remaining_s / speedup, 0.05) + 1e-4)
        self.add(request_id, result)

    def take(self) -> list[tuple[int, ProposalResult]]:
        """The results ready now, in the order they became ready (maybe [])."""
        return self.wait(0.0)

    def wait(self, timeout_s: float) -> list[tuple[int, ProposalResult]]:
        """``take`` once a result is ready, or after ``timeout_s`` wall seconds (then maybe [])."""
        with self._ready:
            self._ready.wait_for(lambda: self._results, timeout_s)
            ready = list(self._results)
            self._results.clear()
        return ready


class ResultWorker:
    """What the executor's shell asks of a source worker: ``submit`` a request, take the
    results as they become ready, count the calls ``running``, ``stop``. ``SourceWorker`` runs
    the source on threads of this process, ``ProcessSourceWorker`` in a child process."""

    _ready: ReadyResults

    def submit(self, t_launch_s: float, request: ProposalRequest) -> None:
        raise NotImplementedError

    def take_ready(self) -> list[tuple[int, ProposalResult]]:
        return self._ready.take()

    def wait_ready(self, timeout_s: float) -> list[tuple[int, ProposalResult]]:
        """``take_ready`` once a result is ready, or after ``timeout_s`` wall seconds."""
        return self._ready.wait(timeout_s)

    @property
    def running(self) -> int:
        """Calls that have not returned (a hanging source shows here)."""
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError


class SourceWorker(ResultWorker):
    """Runs ``source.request`` off the control thread, each request on a thread of its own, so
    that a source hanging on one request does not block the next (the scheduler times the hung
    one out). At most ``max_calls`` calls run at once; a request beyond that fails at once
    ("source busy"). A source that raises gives a failed result."""

    def __init__(self, source: ProposalSource, clock: Clock, max_calls: int = 4) -> None:
        self.source = source
        self.clock = clock
        self.max_calls = max_calls
        self._lock = threading.Lock()
        self._running = 0
        self._stop = threading.Event()
        self._ready = ReadyResults(clock, self._stop)

    def submit(self, t_launch_s: float, request: ProposalRequest) -> None:
        with self._lock:
            busy = self._running >= self.max_calls
            if not busy:
                self._running += 1
        if busy:
            self._ready.add(request.request_id, ProposalResult(
                STATUS_FAILED, None, request.t_capture_s, 0.0,
                error=f"source busy: {self.max_calls} earlier calls have not returned"))
            return
        threading.Thread(target=self._call, args=(t_launch_s, request), name=f"proposal-{request.request_id}",
                         daemon=True).start()

    @property
    def running(self) -> int:
        with self._lock:
            return self._running

    def stop(self) -> None:
        """Stop delivering; calls still inside the source are abandoned (daemon threads)."""
        self._stop.set()

    def _call(self, t_launch_s: float, request: ProposalRequest) -> None:
        result = ask_source(self.source, request, lambda: self.clock.now_s() - t_launch_s)
        with self._lock:
            self._running -= 1
        self._ready.add_when_due(t_launch_s, request.request_id, result)


class ProcessSourceWorker(ResultWorker):
    """See the module docstring."""

    def __init__(self, make_source: Callable[[], ProposalSource], clock: Clock, timeout_s: float = 5.0,
                 nice_increment: int = 0, ready: ReadyResults | None = None,
                 stop: threading.Event | None = None) -> None:
        """``ready`` and ``stop``: shared with the other workers of a ``ProcessSourcePool``."""
        self.make_source = make_source
        self.nice_increment = int(nice_increment)
        self.clock = clock
        self.timeout_s = timeout_s
        self.restarts = 0
        self._context = multiprocessing.get_context("spawn")  # safe with the executor's threads
        self._requests: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._busy = False
        self._stop = threading.Event() if stop is None else stop
        self._ready = ReadyResults(clock, self._stop) if ready is None else ready
        self._start_child()
        self._thread = threading.Thread(target=self._run, name="proposal-source-process", daemon=True)
        self._thread.start()

    def submit(self, t_launch_s: float, request: ProposalRequest) -> None:
        self._requests.put((t_launch_s, request))

    @property
    def running(self) -> int:
        with self._lock:
            return int(self._busy) + self._requests.qsize()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            self._parent.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._child.join(timeout=2.0)
        if self._child.is_alive():
            self._child.kill()
            self._child.join()

    # -- internals --------------------------------------------------------------------------------

    def _start_child(self) -> None:
        """Start a child and wait until it has built its source (requests would otherwise time out
        while it imports); ``RuntimeError`` if it dies or takes longer than ``BOOT_TIMEOUT_S``."""
        self._parent, child_end = self._context.Pipe()
        self._child = self._context.Process(target=_serve, args=(self.make_source, child_end, self.nice_increment), name="proposal-source",
                                            daemon=True)
        self._child.start()
        child_end.close()
        try:
            ready = self._parent.poll(BOOT_TIMEOUT_S) and self._parent.recv() == READY
        except (EOFError, OSError):
            ready = False
        if not ready:
            self._child.kill()
            raise RuntimeError(f"the proposal source process did not start (exit code {self._child.exitcode})")

    def _restart_child(self) -> None:
        self.restarts += 1
        self._child.kill()
        self._child.join()
        self._parent.close()
        self._start_child()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                t_launch, request = self._requests.get(timeout=0.05)
            except queue.Empty:
                continue
            with self._lock:
                self._busy = True
            result = self._ask(t_launch, request)
            with self._lock:
                self._busy = False
            self._ready.add_when_due(t_launch, request.request_id, result)

    def _ask(self, t_launch: float, request: ProposalRequest) -> ProposalResult:
        def failed(why: str) -> ProposalResult:
            return ProposalResult(STATUS_FAILED, None, request.t_capture_s, max(0.0, self.clock.now_s() - t_launch),
                                  error=why)

        try:
            self._parent.send((request.request_id, request.image, request.t_capture_s,
                               _encode_condition(request.condition)))
        except (OSError, BrokenPipeError):
            self._restart_child()
            return failed("source process died: restarted")
        deadline = self.clock.now_s() + self.timeout_s  # from the send: it may have queued behind a hung one
        while not self._stop.is_set():
            remaining_wall = max(0.0, min(0.05, deadline - self.clock.now_s()))
            try:
                if self._parent.poll(remaining_wall):
                    request_id, encoded = self._parent.recv()
                    if request_id == request.request_id:
                        try:
                            return _decode_result(encoded)
                        except Exception as error:  # noqa: BLE001 - a bad answer is a failed request
                            return failed(f"source answer unusable: {type(error).__name__}: {error}")
                    continue  # a late answer to a request given up on before
            except (EOFError, OSError):
                self._restart_child()
                return failed("source process died: restarted")
            if not self._child.is_alive():
                self._restart_child()
                return failed("source process died: restarted")
            if self.clock.now_s() >= deadline:
                self._restart_child()
                return failed(f"source hung for {self.timeout_s:g} s: restarted")
        return failed("executor stopping")


class ProcessSourcePool(ResultWorker):
    """``workers`` ``ProcessSourceWorker``s, each with a child process of its own, sharing one
    queue of ready results: requests in flight at once run concurrently, each sent to the least
    busy worker (the scheduler's ``max_in_flight`` > 1)."""

    def __init__(self, make_source: Callable[[], ProposalSource], clock: Clock, workers: int, timeout_s: float = 5.0,
                 nice_increment: int = 0) -> None:
        workers = count("workers", workers, 1)
        self._stop = threading.Event()
        self._ready = ReadyResults(clock, self._stop)
        self.workers: list[ProcessSourceWorker] = []
        try:
            for _ in range(workers):
                self.workers.append(ProcessSourceWorker(make_source, clock, timeout_s, nice_increment,
                                                        ready=self._ready, stop=self._stop))
        except BaseException:
            self.stop()
            raise

    @property
    def restarts(self) -> int:
        return sum(worker.restarts for worker in self.workers)

    def submit(self, t_launch_s: float, request: ProposalRequest) -> None:
        min(self.workers, key=lambda worker: worker.running).submit(t_launch_s, request)

    @property
    def running(self) -> int:
        return sum(worker.running for worker in self.workers)

    def stop(self) -> None:
        self._stop.set()
        for worker in self.workers:
            worker.stop()


def process_worker(make_source: Callable[[], ProposalSource], clock: Clock, workers: int, timeout_s: float = 5.0,
                   nice_increment: int = 0) -> ResultWorker:
    """The source in a process of its own, or in a pool of ``workers`` processes (one per request
    that may be in flight at once)."""
    if workers == 1:
        return ProcessSourceWorker(make_source, clock, timeout_s, nice_increment)
    return ProcessSourcePool(make_source, clock, workers, timeout_s, nice_increment)
