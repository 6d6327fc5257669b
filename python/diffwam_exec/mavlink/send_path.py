"""The tick's setpoint frame made ahead of its send, and the warm-up of a UDP link's send path."""

from __future__ import annotations

import socket
from dataclasses import dataclass


from diffwam_exec.core import MAVLINK_SETPOINT_FRAME_MAX, Reference
from diffwam_exec.mavlink.protocol import AutopilotInfo


@dataclass(frozen=True)
class PreparedSetpoint:
    """A tick's frame made ahead of its send, and what it was made for."""

    reference: Reference
    t_s: float
    time_boot_ms: int
    seq: int
    target: AutopilotInfo
    adjustment: tuple  # (lead_s, offset_ned) the frame was made with
    frame: bytes

    def matches(self, reference: Reference, t_s: float, time_boot_ms: int, seq: int, target: AutopilotInfo,
                adjustment: tuple) -> bool:
        return (self.reference is reference and self.t_s == t_s and self.time_boot_ms == time_boot_ms
                and self.seq == seq and self.target is target and self.adjustment == adjustment)


class SendPathWarmer:
    """Warms a UDP link's send path ahead of a tick: the tick's frame goes from the link's own
    socket to a sink socket of ours on loopback, never to the autopilot's address, and the sink
    is drained (loopback usually delivers within the ``sendto``; what is late is read next time).
    On this virtual machine a ``sendto`` right after a 20 ms sleep costs about 100 us of CPU,
    and about 20 us when another ``sendto`` ran 1 ms before (``tools/bench/bench_cold_send.py``):
    the kernel's UDP send path is what is warm. Failures are ignored: warming must never cost a
    tick."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.sink.setblocking(False)
        self.sink_address = self.sink.getsockname()
        self._buffer = bytearray(MAVLINK_SETPOINT_FRAME_MAX)

    def warm(self, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.sink_address)
            while self.sink.recv_into(self._buffer):
                pass
        except OSError:  # BlockingIOError: drained
            pass

    def close(self) -> None:
        self.sink.close()
