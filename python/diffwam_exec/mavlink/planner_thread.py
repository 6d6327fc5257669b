"""The shell's planner thread: each proposal's handoff planned as soon as its result is ready,
outside the core's lock, so that the control thread samples and sends meanwhile."""

from __future__ import annotations

import threading
import time


from diffwam_exec.mavlink.realtime import raise_helper_thread
from diffwam_exec.record.recorder import LINK
from diffwam_exec.sources.process import ResultWorker


class PlannerThread:
    """``MavlinkExecutor``'s planner thread; it works on the shell's state (``core``, ``_lock``,
    ``stats``) and is only used as that class's base."""

    def _plan_loop(self, worker: ResultWorker) -> None:
        """The planner thread: each result as it becomes ready, until the flight ends."""
        rates = self.config.rates
        self.planner_priority = raise_helper_thread("planner", rates.control_priority, rates.fifo_priority,
                                                    rates.control_nice)
        self.recorder.write(LINK, self.clock.now_s(), {"event": "planner_priority", "priority": self.planner_priority})
        try:
            while not (self._planner_stop.is_set() or self._stop.is_set()):
                for request_id, result in worker.wait_ready(0.05):
                    self._plan_result(request_id, result)
        except BaseException as error:  # noqa: BLE001 - a defect: the control thread raises it
            self._planner_error = error

    def _plan_result(self, request_id: int, result) -> None:
        """One result: checked and recorded under the lock, planned outside it (the control
        thread samples and sends meanwhile), then made pending (or its outcome recorded) under
        the lock. The planning time is the latency's planner stage."""
        with self._lock:
            job = self.core.begin_result(self.clock.now_s(), request_id, result)
        while job is not None:  # planned once more when done too late for its t_h
            t_start, cpu_start = self.clock.now_s(), time.thread_time()
            outcome = job.run()
            self.stats.planning_work_s.append(time.thread_time() - cpu_start)
            with self._lock:
                now = self.clock.now_s()
                job = self.core.finish_result(now, job, outcome, planning_s=now - t_start)

    def _stop_planner(self) -> None:
        """No result is planned after this: the one being planned is finished first (or, if it
        hangs, recorded as unfinished by the summary)."""
        self._planner_stop.set()
        for thread in self._threads:
            if thread.name == "mavlink-planner" and thread is not threading.current_thread():
                thread.join(timeout=2.0)
