"""What the autopilot answered to a command or a parameter request, handed from the receive
thread to the thread that asked: COMMAND_ACK by command, PARAM_VALUE by name, each with its
executor arrival time, so that an answer to an earlier request is never taken for this one."""

from __future__ import annotations

import threading

from pymavlink import mavutil

from diffwam_exec.mavlink.clock import Clock

MAV_RESULT_IN_PROGRESS = mavutil.mavlink.MAV_RESULT_IN_PROGRESS


class Answers:
    """Filed by the receive thread (``file_ack``, ``file_param``), awaited by the asking thread
    until a deadline on ``clock``."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._acks: dict[int, tuple[int, float]] = {}      # command -> (result, t)
        self._params: dict[str, tuple[float, float]] = {}  # name -> (value, t)
        self._filed = threading.Condition()

    def file_ack(self, command: int, result: int, t_s: float) -> None:
        with self._filed:
            self._acks[command] = (result, t_s)
            self._filed.notify_all()

    def file_param(self, name: str, value: float, t_s: float) -> None:
        with self._filed:
            self._params[name] = (value, t_s)
            self._filed.notify_all()

    def ack_after(self, command: int, t_sent_s: float, deadline_s: float) -> int | None:
        """The MAV_RESULT acknowledging ``command`` that arrived after ``t_sent_s``; None if none
        came by ``deadline_s``."""
        return self._await(self._acks, command, t_sent_s, deadline_s)

    def param_after(self, name: str, t_sent_s: float, deadline_s: float) -> float | None:
        """The value of parameter ``name`` that arrived after ``t_sent_s``; None if none came by
        ``deadline_s``."""
        return self._await(self._params, name, t_sent_s, deadline_s)

    def final_ack(self, command: int, deadline_s: float) -> int:
        """The result that follows an IN_PROGRESS acknowledgement of ``command`` (accepted and
        running: not a reason to send it again), waiting until ``deadline_s``; IN_PROGRESS if
        nothing else came by then."""
        with self._filed:
            while True:
                result = self._acks[command][0]
                remaining = deadline_s - self.clock.now_s()
                if result != MAV_RESULT_IN_PROGRESS or remaining <= 0:
                    return result
                self._filed.wait(min(remaining, 0.05))

    def _await(self, answers: dict, key, t_sent_s: float, deadline_s: float):
        with self._filed:
            while True:
                answer = answers.get(key)
                if answer is not None and answer[1] >= t_sent_s:
                    return answer[0]
                remaining = deadline_s - self.clock.now_s()
                if remaining <= 0:
                    return None
                self._filed.wait(min(remaining, 0.05))
