"""MAVLink input fuzzing (issue 19 item 6): random and mutated MAVLink 2 frames, signed and
unsigned, over real UDP loopback into the link and the executor's receive thread.

The frames are built here by an encoder of our own, written from the MAVLink 2 wire format (the
X.25 CRC with each message's CRC extra, the v2 header, the signature block), independent of
pymavlink's. Each datagram the fake autopilot sends is either a good LOCAL_POSITION_NED on a
known trajectory, or bad in one definite way; every bad one that carries a position carries a
poison position far from the trajectory. Checked: no exception escapes the receive thread (it
is alive and still takes the last good frame), every good frame reaches the estimate however
much garbage came before it (a UDP datagram holds whole frames), the counters say why each bad
frame was dropped, and the estimate never takes a value from a rejected frame."""

from __future__ import annotations

import hashlib
import io
import os
import socket
import struct
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
import pytest

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.config import ExecutorConfig
from diffwam_exec.mavlink.executor import MavlinkExecutor
from diffwam_exec.mavlink.link import AutopilotLink
from diffwam_exec.record.recorder import TELEMETRY, MemoryRecorder
from diffwam_exec.mavlink.ports import free_port

pytestmark = [pytest.mark.e2e]

# -- an encoder of our own -------------------------------------------------------------------------

HEARTBEAT, LOCAL_POSITION_NED = 0, 32
CRC_EXTRA = {HEARTBEAT: 50, LOCAL_POSITION_NED: 185}  # common.xml
UNKNOWN_MESSAGE_ID = 0xABCDE  # no dialect defines it
MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR = 12, 2
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, MAVLink 2 signing's time origin (10 us units)


def x25(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX, as the MAVLink spec writes it (crc_accumulate)."""
    for byte in data:
        tmp = (byte ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def frame(message_id: int, payload: bytes, seq: int, system_id: int = 1, component_id: int = 1,
          crc_extra: int | None = None, signing: tuple[bytes, int] | None = None) -> bytes:
    """A MAVLink 2 frame; ``signing`` = (secret key, timestamp in 10 us since 2015), link id 0."""
    incompat = 0x01 if signing is not None else 0x00
    header = struct.pack("<BBBBBBB", 0xFD, len(payload), incompat, 0, seq & 0xFF, system_id, component_id)
    header += struct.pack("<I", message_id)[:3]
    extra = CRC_EXTRA.get(message_id, 0) if crc_extra is None else crc_extra
    crc = struct.pack("<H", x25(header[1:] + payload + bytes([extra])))
    body = header + payload + crc
    if signing is None:
        return body
    key, timestamp = signing
    block = bytes([0]) + struct.pack("<Q", timestamp)[:6]
    return body + block + hashlib.sha256(key + body + block).digest()[:6]


def is_valid(data: bytes) -> bool:
    """Whether ``data`` is exactly one well-formed unsigned frame of a message we encode (a
    mutation that happens to keep the CRC right is no rejection to test)."""
    if len(data) < 12 or data[0] != 0xFD or data[2] != 0 or len(data) != 12 + data[1]:
        return False
    message_id = int.from_bytes(data[7:10], "little")
    if message_id not in CRC_EXTRA:
        return False
    return x25(data[1:10 + data[1]] + bytes([CRC_EXTRA[message_id]])) == int.from_bytes(data[-2:], "little")


def heartbeat_payload() -> bytes:
    return struct.pack("<IBBBBB", 0, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, 0x81, 4, 3)


def position_payload(t_boot_ms: int, p_ned, v_ned) -> bytes:
    return struct.pack("<Iffffff", t_boot_ms, *p_ned, *v_ned)


BAD_KINDS = ("garbage", "flipped", "wrong_length", "wrong_crc_extra", "unknown_id", "truncated", "other_system",
             "other_address", "non_finite", "unsigned", "wrong_key", "replayed")
POISON_NORTH_M = {kind: 700.0 + i for i, kind in enumerate(BAD_KINDS)}
"""Every bad frame with a position carries one nowhere near the trajectory: (this, -777, 77) m,
a value per kind, so that a leak names its kind."""
SPEED_M_S = 0.5  # the trajectory: north at this speed, 2 m up


class FuzzingAutopilot:
    """Sends from one UDP address (the autopilot's): a heartbeat, then good positions with bad
    datagrams between them. Keeps the tally of what it sent."""

    def __init__(self, port: int, rng: np.random.Generator, key: bytes | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # another address
        self.intruder.bind(("127.0.0.1", 0))
        self.address = ("127.0.0.1", port)
        self.rng, self.key = rng, key
        self.boot_s = time.monotonic() - 100.0
        self.seq = 0
        self.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)
        self.sent: dict[str, int] = {}
        self.good = 0
        self.poison_north_m = 0.0
        self.t_boot_ms = 0

    def _signing(self, key: bytes | None = None, timestamp: int | None = None):
        if self.key is None and key is None:
            return None
        if timestamp is None:
            self.timestamp += 1
            timestamp = self.timestamp
        return (self.key if key is None else key, timestamp)

    def send(self, kind: str, data: bytes, sock: socket.socket | None = None) -> None:
        (self.sock if sock is None else sock).sendto(data, self.address)
        self.sent[kind] = self.sent.get(kind, 0) + 1
        self.seq += 1

    def heartbeat(self) -> None:
        self.send("heartbeat", frame(HEARTBEAT, heartbeat_payload(), self.seq, signing=self._signing()))

    def position(self, p_ned=None, v_ned=(SPEED_M_S, 0.0, 0.0), **frame_options) -> bytes:
        # Boot time in whole ms, strictly increasing (the estimate refuses a repeated stamp).
        self.t_boot_ms = max(self.t_boot_ms + 1, int((time.monotonic() - self.boot_s) * 1000))
        p = (SPEED_M_S * (self.t_boot_ms * 1e-3 - 100.0), 0.0, -2.0) if p_ned is None else p_ned
        options = {"signing": self._signing(), **frame_options}
        return frame(LOCAL_POSITION_NED, position_payload(self.t_boot_ms, p, v_ned), self.seq, **options)

    def good_position(self, seq_jump: bool = False) -> None:
        if seq_jump:
            self.seq += int(self.rng.integers(2, 250))
        self.send("good", self.position())
        self.good += 1

    def poison(self, **frame_options) -> bytes:
        return self.position((self.poison_north_m, -777.0, 77.0), (0.0, 0.0, 0.0), **frame_options)

    def bad(self) -> str:
        """One bad datagram of a random kind; returns its kind."""
        rng = self.rng
        kinds = BAD_KINDS if self.key is not None else BAD_KINDS[:-3]
        kind = kinds[int(rng.integers(len(kinds)))]
        self.poison_north_m = POISON_NORTH_M[kind]
        if kind == "garbage":
            data = rng.bytes(int(rng.integers(1, 280)))
            data = (b"\xfd" + data[1:]) if rng.random() < 0.5 else data
        elif kind in ("flipped", "wrong_length"):
            data = bytearray(self.poison(signing=None))
            while True:
                mutated = bytearray(data)
                if kind == "flipped":
                    for index in rng.integers(1, len(data), size=int(rng.integers(1, 4))):
                        mutated[index] ^= int(rng.integers(1, 256))
                else:
                    mutated[1] = int(rng.choice([n for n in range(256) if n != data[1]]))
                if not is_valid(bytes(mutated)):
                    break
            data = bytes(mutated)
        elif kind == "wrong_crc_extra":
            data = self.poison(crc_extra=(CRC_EXTRA[LOCAL_POSITION_NED] + int(rng.integers(1, 256))) % 256)
        elif kind == "unknown_id":
            data = frame(UNKNOWN_MESSAGE_ID, rng.bytes(int(rng.integers(1, 200))), self.seq, signing=self._signing())
        elif kind == "truncated":
            whole = self.poison()
            data = whole[:int(rng.integers(1, len(whole)))]
        elif kind == "other_system":
            data = self.poison(system_id=42)
        elif kind == "other_address":  # the autopilot's ids from an address that is not its own
            self.send(kind, self.poison(), self.intruder)
            return kind
        elif kind == "non_finite":  # well formed, from the autopilot: the estimate must refuse it
            value = float(rng.choice([np.nan, np.inf, -np.inf]))
            data = self.position((value, 0.0, -2.0))
        elif kind == "unsigned":
            data = self.poison(signing=None)
        elif kind == "wrong_key":
            data = self.poison(signing=self._signing(key=bytes(32)))
        else:  # replayed: a timestamp this stream has already passed
            data = self.poison(signing=self._signing(timestamp=self.timestamp - int(rng.integers(1, 1000))))
        self.send(kind, data)
        return kind

    def close(self) -> None:
        self.sock.close()
        self.intruder.close()


def _wait_for(condition, what: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.0005)


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_fuzzed_frames_never_reach_the_estimate_and_never_cost_a_good_one(signed):
    key = bytes(range(32)) if signed else None
    port = free_port()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", MonotonicClock(), signing_key=key, require_signing=signed)
    recorder = MemoryRecorder()
    executor = MavlinkExecutor(link, ExecutorConfig(), MonotonicClock(), recorder=recorder, out=io.StringIO())
    escaped = []
    previous_hook = threading.excepthook
    threading.excepthook = lambda args: escaped.append(args)
    autopilot = FuzzingAutopilot(port, np.random.default_rng(20261218 + signed), key)
    try:
        executor._start_thread(executor._receive_loop, "mavlink-receive")
        receiver = executor._threads[-1]
        autopilot.heartbeat()
        _wait_for(lambda: link.autopilot is not None, "the autopilot's heartbeat")
        telemetry = lambda: len(recorder.on(TELEMETRY))  # noqa: E731
        for group in range(400):
            for _ in range(int(autopilot.rng.integers(1, 6))):
                autopilot.bad()
            autopilot.good_position(seq_jump=group % 7 == 3)
            # Each good frame is taken before the next group goes: the socket never overflows.
            _wait_for(lambda: telemetry() >= autopilot.good + autopilot.sent.get("non_finite", 0),
                      f"good frame {autopilot.good} (sent so far: {autopilot.sent}, rejected: {dict(link.rejected)})")
        assert receiver.is_alive() and not escaped, escaped
    finally:
        executor._stop.set()
        for thread in executor._threads:
            thread.join(2.0)
        threading.excepthook = previous_hook
        autopilot.close()
        link.close()

    sent = autopilot.sent
    tally = f"sent {sent}, link rejected {dict(link.rejected)}, estimate rejected {dict(executor.estimator.rejected)}"
    records = [m for _, m in recorder.on(TELEMETRY)]
    positions = np.array([[float(x) for x in r["p_ned"]] for r in records])  # the record writes NaN as "nan"
    good_and_non_finite = autopilot.good + sent.get("non_finite", 0)
    leaked = sorted({kind for kind, north in POISON_NORTH_M.items() for r in records if r["p_ned"][0] == north})
    assert not leaked, f"frames of these kinds reached the executor: {leaked}"
    assert len(records) == good_and_non_finite, tally  # every good frame arrived, after whatever garbage
    finite = np.all(np.isfinite(positions), axis=1)
    assert np.count_nonzero(~finite) == sent.get("non_finite", 0)
    assert np.all(np.abs(positions[finite, 0]) < 100.0) and np.all(positions[finite, 1] == 0.0)
    # The estimate took every good frame and nothing else.
    assert executor.estimator.rejected["non_finite"] == sent.get("non_finite", 0)
    assert sum(executor.estimator.rejected.values()) == sent.get("non_finite", 0)
    s = executor.estimator.estimate().s
    # On the trajectory's line, within the good positions (the filter lags the last one a little).
    assert 0.0 <= s[0] <= positions[finite][-1, 0] and abs(s[1]) < 1e-6 and abs(s[2] + 2.0) < 1e-6
    # The link's counters name why each bad frame was dropped.
    rejected = link.rejected
    assert rejected["unexpected_sender"] == sent.get("other_system", 0)
    assert rejected["unpinned_address"] == sent.get("other_address", 0)
    assert rejected["bad_signature_or_unsigned"] == (
        sent.get("unsigned", 0) + sent.get("wrong_key", 0) + sent.get("replayed", 0))
    # A flipped or random message id that no dialect knows parses as unknown (its CRC cannot be
    # checked without the id's CRC extra): those count as unknown too.
    unknown_beyond_sent = rejected["unknown_message"] - sent.get("unknown_id", 0)
    assert unknown_beyond_sent >= 0
    malformed = sum(sent.get(kind, 0) for kind in ("garbage", "flipped", "wrong_length", "wrong_crc_extra", "truncated"))
    assert rejected["malformed"] + rejected["truncated"] + unknown_beyond_sent >= malformed
    assert rejected["truncated"] >= sent.get("truncated", 0)
