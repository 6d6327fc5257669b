"""Free loopback ports, for a vehicle and an executor on one machine (the ``--sim`` flight, the
tests and the benchmarks)."""

from __future__ import annotations

import socket


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that is free for ``kind`` (UDP by default) when called: the system
    picks it, and may hand it out again once the probe socket is closed."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]
