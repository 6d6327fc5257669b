"""The flight record: an append-only MCAP file with one JSON channel per recorder channel.

MCAP (https://mcap.dev) is what Foxglove and the ROS 2 tooling open. Each recorder channel
(``recorder.CHANNELS``) is an MCAP channel ``/diffwam/<name>`` with message encoding ``json``
and a JSON schema; log times are the executor clock in nanoseconds.

Crash safety: messages are written unchunked, straight to the file, by a writer thread that
flushes after every batch it takes from its queue (at least every ``FLUSH_PERIOD_S``), so a
process killed with SIGKILL leaves a file whose every complete message reads back
(``read_record`` stops at the first incomplete record instead of failing). A record closed
normally also has MCAP's summary and footer. ``write`` never blocks on the disk or on JSON
encoding: the control thread only enqueues; the writer thread converts and writes. A message
that cannot be converted is written as ``{"unrecordable": repr}`` (nothing is dropped).
"""

from __future__ import annotations

import json
import os
import queue
import struct
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

from mcap.exceptions import McapError
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Footer, Message, Metadata
from mcap.writer import CompressionType, Writer

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.record.recorder import CHANNELS, to_json_compatible

TOPIC_PREFIX = "/diffwam/"
FLUSH_PERIOD_S = 0.05
PROFILE = "diffwam-exec"

# What each channel's messages hold (JSON schema, for viewers; the writer does not validate).
_DESCRIPTIONS = {
    "config": "configuration, autopilot and mission stages at start",
    "request": "one request with t_capture_s, t_launch_s, t_ready_s, t_handoff_s, t_expiry_s, budget_s, "
               "L_hat_s, margin_s, reserve_s, outcome, reason, t_activated_s (executor clock, s)",
    "launch": "a request launched: condition and capture pose T_w_c",
    "proposal": "a result: status, latency_s, stage_timings_s; for ok results the 39 poses raw (capture "
                "camera frame RDF) and lifted (world NED body positions p_w_bk, yaw_ned_rad)",
    "plan": "a committed plan: plan_id, why, span, reserve_s, and t_s / p_ned / v_ned / a_ned / yaw_rad samples",
    "fallback": "fallback entered (reason, hold position) or left",
    "stage": "a mission stage completed, or the mission",
    "setpoint": "SET_POSITION_TARGET_LOCAL_NED sent: p_ned (m), v_ned (m/s), a_ned (m/s^2), yaw_rad",
    "estimate": "state estimate: s = p, v, a NED (9,), p_std_m (3,)",
    "telemetry": "LOCAL_POSITION_NED as received: t_autopilot_s (boot time), t_arrival_s (executor clock), "
                 "p_ned, v_ned in the autopilot's local frame",
    "link": "link events: heartbeat, engaged/disengaged, telemetry lost/restored, position/velocity resets, "
            "clock skew, frames missing, landing hand-over, rejected poses",
    "summary": "the executor's flight summary at the end: outcomes, latency P50/P95, waiting fraction, t_start_s, t_end_s",
}


def _schema(channel: str) -> bytes:
    return json.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"diffwam.{channel}",
                       "description": _DESCRIPTIONS[channel], "type": "object"}).encode()


class McapRecorder:
    """A ``recorder.Recorder`` writing ``path`` (created or truncated). ``close()`` (or the
    context manager) drains the queue and writes the summary. ``metadata``: strings stored as
    MCAP metadata "diffwam" (versions, start time)."""

    def __init__(self, path: str | os.PathLike, metadata: Mapping[str, str] | None = None) -> None:
        self.path = os.fspath(path)
        directory = os.path.dirname(self.path)
        if directory:
            os.makedirs(directory, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, use_chunking=False, compression=CompressionType.NONE,
                              use_summary_offsets=True)
        self._writer.start(profile=PROFILE, library="diffwam-exec")
        self._channels: dict[str, int] = {}
        for channel in CHANNELS:
            schema_id = self._writer.register_schema(f"diffwam.{channel}", "jsonschema", _schema(channel))
            self._channels[channel] = self._writer.register_channel(TOPIC_PREFIX + channel, "json", schema_id)
        meta = {"started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **(metadata or {})}
        self._writer.add_metadata("diffwam", {str(k): str(v) for k, v in meta.items()})
        self._file.flush()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._sequence = 0
        self._closed = False
        self._error: BaseException | None = None
        self.written = 0
        self._thread = threading.Thread(target=self._drain, name="flight-record", daemon=True)
        self._thread.start()

    @property
    def writer_native_id(self) -> int | None:
        """The writer thread's kernel id (``threading.Thread.native_id``): a real-time caller
        raises it above a busy machine (``realtime.raise_helper_thread``)."""
        return self._thread.native_id

    def write(self, channel: str, t_s: float, message: Mapping[str, object]) -> None:
        if channel not in self._channels:
            raise InvalidArgumentError(f"unknown record channel {channel!r}; known: {CHANNELS}")
        if self._closed:
            raise InvalidArgumentError(f"the record {self.path} is closed")
        # Converted on the writer thread, off the control loop: callers hand over fresh messages
        # and do not change them afterwards (every call site in the package builds a new one).
        self._queue.put((channel, float(t_s), message))

    def close(self) -> None:
        """Writes everything queued, the summary and the footer; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        self._writer.finish()
        self._file.close()
        if self._error is not None:
            raise self._error

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def _drain(self) -> None:
        done = False
        while not done:
            batch = [self._queue.get()]
            deadline = time.monotonic() + FLUSH_PERIOD_S
            while time.monotonic() < deadline:
                try:
                    batch.append(self._queue.get(timeout=max(0.0, deadline - time.monotonic())))
                except queue.Empty:
                    break
                if batch[-1] is None:
                    break
            try:
                for item in batch:
                    if item is None:
                        done = True
                        break
                    channel, t_s, message = item
                    try:
                        data = json.dumps(to_json_compatible(message)).encode()
                    except (InvalidArgumentError, TypeError, ValueError) as error:
                        data = json.dumps({"unrecordable": repr(message)[:2000], "error": str(error)}).encode()
                    t_ns = max(0, int(round(t_s * 1e9)))
                    self._writer.add_message(self._channels[channel], t_ns, data, t_ns, self._sequence)
                    self._sequence += 1
                    self.written += 1
                self._file.flush()
            except BaseException as error:  # keep the first failure for close() to raise
                self._error = self._error or error
                done = True


@dataclass
class FlightRecord:
    """A record read back: ``events`` in file order as (channel, t_s, message); ``metadata``;
    ``complete``: whether the file ended with MCAP's footer (False for a record cut off, e.g. by
    SIGKILL: everything before the cut is in ``events``)."""

    events: list[tuple[str, float, dict]] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)
    complete: bool = False

    def on(self, channel: str) -> list[tuple[float, dict]]:
        return [(t_s, message) for name, t_s, message in self.events if name == channel]

    def first(self, channel: str) -> dict | None:
        found = self.on(channel)
        return found[0][1] if found else None


def _records(path: str) -> Iterator[object]:
    with open(path, "rb") as handle:
        reader = StreamReader(handle, skip_magic=False)
        try:
            yield from reader.records
        except (McapError, EOFError, ValueError, struct.error):
            return  # a record cut off mid-way: stop at the last complete one


def read_record(path: str | os.PathLike) -> FlightRecord:
    """Every complete message of the MCAP file at ``path``; see ``FlightRecord``."""
    path = os.fspath(path)
    record = FlightRecord()
    channels: dict[int, str] = {}
    for item in _records(path):
        if isinstance(item, Channel):
            if item.topic.startswith(TOPIC_PREFIX):
                channels[item.id] = item.topic[len(TOPIC_PREFIX):]
        elif isinstance(item, Message):
            name = channels.get(item.channel_id)
            if name is not None:
                try:
                    record.events.append((name, item.log_time * 1e-9, json.loads(item.data)))
                except ValueError:
                    break  # a torn message body: the cut
        elif isinstance(item, Metadata) and item.name == "diffwam":
            record.metadata.update(item.metadata)
        elif isinstance(item, Footer):
            record.complete = True
    return record
